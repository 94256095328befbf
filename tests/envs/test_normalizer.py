"""Running normaliser: exact statistics over unmasked entries only, clipping, state_dict round trip."""

from __future__ import annotations

import numpy as np
import pytest

from hyperpolicy.envs.normalizer import RunningNormalizer


def test_statistics_ignore_padded_entries_exactly():
    rng = np.random.default_rng(0)
    shape = (4, 3)  # (L, S)
    norm = RunningNormalizer(shape)
    batches, masks = [], []
    for b in (5, 7, 1):
        x = rng.normal(2.0, 3.0, (b,) + shape)
        m = rng.random((b,) + shape) < 0.6
        m[:, 3] = False  # limb slot 3 is padding in every robot
        x[~m] = 1e6  # padded entries hold garbage: they must not matter
        norm.update(x, m)
        batches.append(x)
        masks.append(m)
    x, m = np.concatenate(batches), np.concatenate(masks)
    for idx in np.ndindex(shape):
        vals = x[(slice(None),) + idx][m[(slice(None),) + idx]]
        assert norm.count[idx] == len(vals)
        if len(vals):
            assert norm.mean[idx] == pytest.approx(vals.mean(), rel=1e-12, abs=1e-12)
            assert norm.var[idx] == pytest.approx(vals.var(), rel=1e-10, abs=1e-12)
        else:  # never seen: the prior (mean 0, var 1)
            assert norm.mean[idx] == 0.0 and norm.var[idx] == 1.0
    out = norm.normalize(x, m)
    assert (out[~m] == 0).all()
    i = np.argwhere(m)[0]
    expected = (x[tuple(i)] - norm.mean[tuple(i[1:])]) / np.sqrt(norm.var[tuple(i[1:])] + norm.eps)
    assert out[tuple(i)] == pytest.approx(expected)


def test_mask_broadcasts_and_clip():
    norm = RunningNormalizer(3, clip=2.0)
    norm.update(np.array([[0.0, 1.0, 5.0], [2.0, 1.0, 5.0]]), np.array([True, True, False]))
    np.testing.assert_allclose(norm.mean, [1.0, 1.0, 0.0])
    np.testing.assert_allclose(norm.var, [1.0, 0.0, 1.0])
    out = norm.normalize(np.array([100.0, 1.0, -100.0]))
    np.testing.assert_allclose(out, [2.0, 0.0, -2.0])


def test_state_dict_round_trip():
    rng = np.random.default_rng(1)
    a = RunningNormalizer((2, 5))
    a.update(rng.normal(size=(10, 2, 5)), rng.random((10, 2, 5)) < 0.5)
    sd = a.state_dict()
    assert all(isinstance(v, np.ndarray) for v in sd.values())
    b = RunningNormalizer((2, 5))
    b.load_state_dict(sd)
    x = rng.normal(size=(3, 2, 5))
    np.testing.assert_array_equal(a.normalize(x), b.normalize(x))
    with pytest.raises(ValueError, match="expected shape"):
        RunningNormalizer((2, 4)).load_state_dict(sd)
    with pytest.raises(ValueError, match="missing"):
        b.load_state_dict({"mean": sd["mean"]})


def test_rejects_wrong_shapes_and_nan():
    norm = RunningNormalizer((2, 3))
    with pytest.raises(ValueError, match="expected"):
        norm.update(np.zeros((4, 3, 2)))
    x = np.zeros((1, 2, 3))
    x[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        norm.update(x)
    m = np.ones((1, 2, 3), bool)
    m[0, 0, 0] = False
    x[0].flat[1:] = np.arange(1.0, 6.0)
    norm.update(x, m)  # NaN in a padded entry is ignored
    assert norm.mean[0, 0] == 0 and norm.count[0, 0] == 0  # the padded entry saw no sample
    np.testing.assert_array_equal(norm.mean[m[0]], np.arange(1.0, 6.0))
    np.testing.assert_array_equal(norm.count[m[0]], 1)
