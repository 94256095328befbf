"""Per-limb features: layout, exact maths, masks, absolute positions, context bounds."""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest

from conftest import gym_asset
from hyperpolicy.morphology import MorphologyError, from_mjcf, to_mjcf
from hyperpolicy.morphology.features import (
    ContextBounds,
    FeatureExtractor,
    absolute_positions,
    check_padding,
    context_dim,
    context_feature_names,
    limb_context,
    masks,
    state_dim,
    state_feature_names,
)


def test_reference_widths():
    assert state_dim(2) == 17 and context_dim(2) == 35  # 52 per MetaMorph token
    assert len(state_feature_names(2)) == 17 and len(context_feature_names(2)) == 35
    assert len(state_feature_names(3)) == state_dim(3)


def _sim(morph):
    model = mujoco.MjModel.from_xml_string(to_mjcf(morph, floor=True))
    return model, mujoco.MjData(model)


def test_state_matches_finite_differences(robot_files):
    morph = from_mjcf(robot_files[3])
    model, data = _sim(morph)
    fe = FeatureExtractor(morph, model)
    rng = np.random.default_rng(1)
    data.qvel[:] = rng.normal(size=model.nv)
    mujoco.mj_forward(model, data)
    s = fe.state(data)
    assert s.shape == (12, 17) and s.dtype == np.float32
    # velocities: numerical derivative of body positions along qvel
    eps = 1e-6
    q = data.qpos.copy()
    mujoco.mj_integratePos(model, q, data.qvel, eps)
    d2 = mujoco.MjData(model)
    d2.qpos[:] = q
    mujoco.mj_kinematics(model, d2)
    ids = fe.body_ids
    np.testing.assert_allclose(s[: morph.num_limbs, 3:6], (d2.xpos[ids] - data.xpos[ids]) / eps, atol=2e-4)
    # angular velocity is the world-frame one
    w = np.zeros(6)
    mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY, int(ids[2]), w, 0)
    np.testing.assert_allclose(s[2, 6:9], w[:3], atol=1e-5)
    # positions: x, y relative to the torso, z absolute; quaternions from MuJoCo
    np.testing.assert_allclose(s[: morph.num_limbs, 2], data.xpos[ids, 2], atol=1e-6)
    np.testing.assert_allclose(s[1, :2], data.xpos[ids[1], :2] - data.xpos[ids[0], :2], atol=1e-6)
    np.testing.assert_allclose(s[: morph.num_limbs, 9:13], data.xquat[ids], atol=1e-6)
    assert not s[morph.num_limbs:].any(), "padded limbs must be zero"


def test_qpos_is_normalised_by_range(robot_files):
    morph = from_mjcf(robot_files[0])
    model, data = _sim(morph)
    fe = FeatureExtractor(morph, model)
    for where, expected in (("lo", -1.0), ("hi", 1.0)):
        for limb in morph.limbs:
            for j in limb.joints:
                jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j.name)
                data.qpos[model.jnt_qposadr[jid]] = j.range[0] if where == "lo" else j.range[1]
        mujoco.mj_forward(model, data)
        s = fe.state(data)
        for i, limb in enumerate(morph.limbs):
            for k in range(len(limb.joints)):
                assert s[i, 13 + 2 * k] == pytest.approx(expected, abs=1e-6)
            for k in range(len(limb.joints), 2):
                assert s[i, 13 + 2 * k] == 0.0


def test_context_layout_and_masks(robot_files):
    morph = from_mjcf(robot_files[0])
    ctx = limb_context(morph)
    mk = masks(morph)
    assert ctx.shape == (12, 35)
    assert mk.limb.sum() == morph.num_limbs and mk.action.sum() == morph.num_actuators
    assert not ctx[~mk.context].any(), "masked context entries must be zero"
    leg = morph.limbs[1]
    np.testing.assert_allclose(ctx[1, 0:3], leg.pos)
    assert ctx[1, 14] == pytest.approx(leg.mass) and ctx[1, 15] == pytest.approx(0.05)
    j = leg.joints[0]
    np.testing.assert_allclose(ctx[1, 17:26], [*j.pos, *j.range, *j.axis, j.gear])
    assert not ctx[0, 0:3].any(), "the torso's own placement is not morphology"


def test_absolute_positions_separate_symmetric_limbs(unimal_dir, unimal_files):
    """Thesis B.1: relative positions repeat across a mirror pair's children; absolute ones differ."""
    found = False
    for f in unimal_files:
        morph = from_mjcf(f)
        meta = json.loads((unimal_dir / "metadata" / f"{f.stem}.json").read_text())
        rel = limb_context(morph)
        ab = limb_context(morph, absolute_pos=True)
        for a, b in meta["symmetric_limbs"]:
            ia, ib = morph.limb_index(f"limb/{a}"), morph.limb_index(f"limb/{b}")
            if np.allclose(rel[ia], rel[ib]):
                found = True
                assert not np.allclose(ab[ia], ab[ib])
    assert found, "some UNIMAL mirror pair has identical relative context"


def test_absolute_positions_compose_frames():
    xml = """<mujoco><worldbody><body name="t" pos="0 0 1"><freejoint/><geom type="sphere" size="0.1"/>
      <body name="a" pos="1 0 0" quat="0.70710678 0 0 0.70710678"><geom type="sphere" size="0.1"/>
        <body name="b" pos="1 0 0"><joint name="j" axis="0 1 0"/><geom type="sphere" size="0.1"/></body></body></body>
      </worldbody><actuator><motor joint="j" gear="1"/></actuator></mujoco>"""
    pos = absolute_positions(from_mjcf(xml))
    np.testing.assert_allclose(pos, [[0, 0, 0], [1, 0, 0], [1, 1, 0]], atol=1e-7)


def test_too_many_limbs_for_padding_names_the_file(robot_files):
    big = max((from_mjcf(f) for f in robot_files), key=lambda m: m.num_limbs)
    with pytest.raises(MorphologyError, match="too many limbs") as info:
        check_padding(big, max_limbs=big.num_limbs - 1, max_joints=2)
    assert big.metadata["source"] in str(info.value)
    with pytest.raises(MorphologyError, match="max_joints=2"):
        limb_context(from_mjcf(gym_asset("humanoid")), max_limbs=16)


def test_context_bounds_fit_scale_save_load(robot_files, tmp_path):
    robots = [from_mjcf(f) for f in robot_files]
    cb = ContextBounds.fit(robots)
    for m in robots:
        scaled = cb.scale(limb_context(m), masks(m).context)
        assert scaled.min() >= -1 and scaled.max() <= 1
    # the extreme robot attains the bounds exactly: mass bounds
    masses = [limb.mass for m in robots for limb in m.limbs]
    assert cb.lo[14] == pytest.approx(min(masses)) and cb.hi[14] == pytest.approx(max(masses))
    path = tmp_path / "context_bounds.json"
    cb.save(path)
    again = ContextBounds.load(path)
    np.testing.assert_array_equal(again.lo, cb.lo)
    np.testing.assert_array_equal(again.hi, cb.hi)
    path.write_text(path.read_text()[:50])
    with pytest.raises(ValueError, match="context_bounds.json"):
        ContextBounds.load(path)
