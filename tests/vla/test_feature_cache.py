"""``cache_features``: a frozen encoder's features computed once give every policy exactly the outputs and the
training that the live encoder gives, and a config that cannot be cached is refused before the run folder exists."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hyperpolicy import keys
from hyperpolicy.vla.features import AUG_OFF, check_cacheable, compute_features
from hyperpolicy.vla.policies import make_policy, policy_class
from hyperpolicy.vla.train import VLATrainConfig, load_vla_run, open_dataset, train

from .test_pretrain_vision import encoder_dir, write_state_dataset  # noqa: F401  (fixture)
from .vla_data import CAM, TINY

FROZEN = {**AUG_OFF, "freeze_vision": True}


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return write_state_dataset(tmp_path_factory.mktemp("fc") / "train", episodes_per_task=2)


def policy_on(name, data, tiny_text, **over):
    ds = open_dataset(data, 4, CAM, paraphrase=False)
    torch.manual_seed(0)
    policy = make_policy(name, preset="cpu", text=tiny_text if name != "base" else None,
                         **{**TINY[name], **policy_class(name).data_config_fields(ds.tasks), "state_dim": 4,
                            "action_dim": 4,
                            "image_key": CAM, **FROZEN, **over})
    policy.set_stats(ds.stats)
    return ds, policy


@pytest.mark.parametrize("name", sorted(TINY))
def test_cached_features_give_the_live_encoder_outputs_and_loss(name, data, tiny_text, encoder_dir):  # noqa: F811
    over = {"vision_dir": str(encoder_dir)} | ({"hn_frozen_vision": True} if name == "hypervla" else {})
    ds, policy = policy_on(name, data, tiny_text, **over)
    feats = compute_features(policy.vision, ds, CAM)
    idx = np.arange(0, len(ds), 3)
    live = ds.get_batch(idx)
    cached = feats.attach(ds.get_batch(idx, images=False))
    assert CAM not in cached and keys.context_key(CAM) not in cached  # no frame is read
    policy.eval()
    with torch.no_grad():
        a, b = policy.predict_normalized(live), policy.predict_normalized(cached)
    torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    policy.train()
    torch.manual_seed(1)
    la, _ = policy(live)
    torch.manual_seed(1)
    lb, _ = policy(cached)
    torch.testing.assert_close(la, lb, rtol=1e-5, atol=1e-6)


def test_a_config_that_cannot_be_cached_is_named(data, tiny_text):
    _, policy = policy_on("monolithic", data, tiny_text, freeze_vision=False, aug_shift=4)
    with pytest.raises(ValueError, match=r"cache_features.*freeze_vision is off.*aug_shift=4"):
        check_cacheable(policy)
    _, policy = policy_on("hypervla", data, tiny_text, hn_image_grad=True)
    with pytest.raises(ValueError, match="hn_image_grad"):
        check_cacheable(policy)
    _, policy = policy_on("base", data, tiny_text)
    check_cacheable(policy)  # frozen and unaugmented: fine


def test_training_on_cached_features_equals_training_live(data, tiny_text_dir, encoder_dir, tmp_path):  # noqa: F811
    over = {**TINY["hypervla"], "text_encoder": str(tiny_text_dir), "vision_dir": str(encoder_dir), **FROZEN,
            "hn_frozen_vision": True}
    runs = {}
    for cache in (False, True):
        cfg = VLATrainConfig.from_dict(dict(data=str(data), policy="hypervla", policy_overrides=over, steps=3,
                                            batch_size=4, warmup_steps=1, log_every=1, checkpoint_every=3,
                                            progress=False, cache_features=cache))
        train(cfg, tmp_path / f"run_{cache}", log=lambda s: None)
        runs[cache] = load_vla_run(tmp_path / f"run_{cache}").policy.state_dict()
    for k, v in runs[False].items():
        torch.testing.assert_close(v, runs[True][k], rtol=1e-4, atol=1e-6, msg=k)


def test_cache_features_on_an_augmenting_config_leaves_no_run(data, tiny_text_dir, tmp_path, capsys):
    from hyperpolicy.cli import main

    rc = main(["vla", "train", "--data", str(data), "--policy", "base", "--text-encoder", str(tiny_text_dir),
               "--image-size", "16", "--cnn-channels", "8", "16", "--freeze-vision", "on", "--steps", "2",
               "--batch-size", "4", "--cache-features", "on", "--out", str(tmp_path / "run"), "--progress", "off"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "cache_features" in err and "aug_shift=4" in err and "Traceback" not in err
    assert not (tmp_path / "run").exists()
