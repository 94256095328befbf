"""Adaptation in the one VLA training loop: ``vla train --policy hyperlora|mt-lora|st-lora --pretrained RUN``.

A tiny monolithic VLA is trained for a few steps; the three LoRA policies adapt it on the same tiny dataset.
Tested: at step 0 the adapted policy acts exactly as the pretrained one, the frozen base gets no gradient and is
not in the checkpoints, save/load and a bit-identical resume, evaluation (one HN call per episode), and bad
``--pretrained`` runs named in one line with no run directory left behind."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from hyperpolicy import keys
from hyperpolicy.cli import main
from hyperpolicy.data.dataset import DemoDataset
from hyperpolicy.runs import RunDir
from hyperpolicy.vla.train import TIMING_KEYS, VLATrainConfig, load_vla_run, prepare, train

from .vla_data import TINY, gl_unavailable_reason, write_dataset

NO_AUG = {"aug_shift": 0, "aug_brightness": 0.0, "aug_contrast": 0.0, "aug_saturation": 0.0}
LORA = {"hyperlora": {"hn_dim": 16, "hn_layers": 1, "hn_heads": 2, "hn_mlp": 32},
        "mt-lora": {"rank": 3}, "st-lora": {}}
NAMES = sorted(LORA)


def quiet(_line: str) -> None:
    pass


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("adapt_data") / "demos")


@pytest.fixture(scope="module")
def runs(data, tiny_text_dir, tmp_path_factory):
    """A tiny pretrained monolithic run (2 blocks) and a tiny HyperVLA run (not adaptable)."""
    root = tmp_path_factory.mktemp("adapt_runs")
    out = {}
    for policy, extra in (("monolithic", {"layers": 2}), ("hypervla", {})):
        cfg = VLATrainConfig(data=str(data), policy=policy, steps=4, batch_size=8, warmup_steps=1, log_every=2,
                             ema_decay=0.5, progress=False,
                             policy_overrides={**TINY[policy], **NO_AUG, **extra, "text_encoder": str(tiny_text_dir)})
        out[policy] = train(cfg, root / policy, log=quiet)
    return out


def adapt_cfg(data, runs, name, **fields):
    base = dict(data=str(data), policy=name, pretrained=str(runs["monolithic"]), steps=6, batch_size=8,
                warmup_steps=2, log_every=2, checkpoint_every=3, lr=3e-3, progress=False,
                policy_overrides={**LORA[name], **NO_AUG, **fields.pop("policy_overrides", {})})
    return VLATrainConfig.from_dict({**base, **fields})


def full_batch(data):
    ds = DemoDataset(data, chunk_size=4, image_keys=(keys.image_key("corner"),))
    return ds.get_batch(np.arange(0, len(ds), 3))


@pytest.mark.parametrize("name", NAMES)
def test_at_init_the_adapted_policy_acts_as_the_pretrained_one(name, data, runs, tiny_text):
    pretrained = load_vla_run(runs["monolithic"], text=tiny_text).policy
    _, policy, _ = prepare(adapt_cfg(data, runs, name), tiny_text)
    assert policy.config.base == str(RunDir(runs["monolithic"]).pretrained_path("step_0000004"))
    batch = full_batch(data)
    policy.eval()
    # the adaptation data is the pretraining data here, so the action statistics agree as well
    assert torch.equal(policy.predict_action_chunk(batch), pretrained.predict_action_chunk(batch))
    policy.train()
    assert torch.equal(policy(batch)[0], pretrained(batch)[0])
    if name == "st-lora":  # one adapter per task of the dataset
        assert policy.config.tasks == tuple(DemoDataset(data, chunk_size=4).tasks)


@pytest.mark.parametrize("name", NAMES)
def test_the_base_gets_no_gradient_and_is_not_in_the_checkpoints(name, data, runs, tiny_text, tmp_path):
    cfg = adapt_cfg(data, runs, name)
    _, policy, _ = prepare(cfg, tiny_text)
    policy.train()
    policy(full_batch(data))[0].backward()
    assert all(p.grad is None and not p.requires_grad for p in policy.base.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in policy.parameters())

    out = train(cfg, tmp_path / name, log=quiet, text=tiny_text)
    ckpt = RunDir(out).last_checkpoint()
    model = load_file(str(ckpt / "model.safetensors"))
    ema = load_file(str(ckpt / "extra.safetensors"))
    assert model and not any(k.startswith(("base.", "vision.")) for k in model)
    assert set(model) == {k[len("ema/"):] for k in ema if k != "ema/n_averaged"}
    run = load_vla_run(out, text=tiny_text)
    assert run.step == 6 and run.policy.name == name and not run.policy.training
    pretrained = load_vla_run(runs["monolithic"], text=tiny_text).policy
    theirs = pretrained.state_dict()
    for k, v in run.policy.base.state_dict().items():  # the base is the pretrained EMA policy, untouched
        assert torch.equal(v, theirs[k]), k
    trained = run.policy.saved_state_dict()
    fresh = policy.saved_state_dict()
    assert any(not torch.equal(trained[k], fresh[k]) for k in trained if trained[k].is_floating_point())
    raw = json.loads((out / "config.json").read_text())
    assert raw["pretrained"] == str(runs["monolithic"]) and raw["policy_config"]["base_sha256"]


def _weights(out):
    ckpt = RunDir(out).last_checkpoint()
    return {**load_file(str(ckpt / "model.safetensors")), **load_file(str(ckpt / "extra.safetensors"))}


@pytest.mark.parametrize("name", ["hyperlora", "st-lora"])
def test_an_adapted_run_resumes_bit_identically(name, data, runs, tiny_text, tmp_path):
    cfg = adapt_cfg(data, runs, name, ema_decay=0.5, steps=7, log_every=3,
                    policy_overrides={"aug_crop_scale": 0.8})
    straight = train(cfg, tmp_path / "straight", log=quiet, text=tiny_text)
    half = train(cfg, tmp_path / "half", log=quiet, max_steps=4, text=tiny_text)
    resumed = train(cfg, half, resume=True, log=quiet, text=tiny_text)
    a, b = _weights(straight), _weights(resumed)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)

    def rows(out):
        return [{k: v for k, v in r.items() if k not in TIMING_KEYS} for r in RunDir(out).read_metrics()]

    assert rows(straight) == rows(resumed) and [r["step"] for r in rows(resumed)] == [3, 6, 7]
    batch = full_batch(data)
    x, y = (load_vla_run(o, text=tiny_text).policy for o in (straight, resumed))
    assert torch.equal(x.predict_action_chunk(batch), y.predict_action_chunk(batch))


def test_a_resume_keeps_its_base_when_the_pretrained_run_has_moved_on(data, runs, tiny_text, tmp_path):
    source = shutil.copytree(runs["monolithic"], tmp_path / "source")
    shutil.rmtree(source / "pretrained", ignore_errors=True)
    cfg = dataclasses.replace(adapt_cfg(data, runs, "mt-lora", steps=4), pretrained=str(source))
    half = train(cfg, tmp_path / "half", log=quiet, max_steps=2, text=tiny_text)
    base = json.loads((half / "config.json").read_text())["policy_config"]["base"]
    assert base == str(source / "pretrained" / "step_0000004")
    assert main(["vla", "train", "--out", str(source), "--resume", "--steps", "6"]) == 0  # the source trains on
    assert RunDir(source).last_checkpoint().name == "step_0000006"
    train(cfg, half, resume=True, log=quiet, text=tiny_text)
    assert RunDir(half).is_complete() and load_vla_run(half, text=tiny_text).policy.config.base == base
    assert not (source / "pretrained" / "step_0000006").exists()


def test_hyperlora_runs_are_evaluated_with_one_hn_call_per_episode(data, runs, tiny_text, tmp_path):
    reason = gl_unavailable_reason()
    if reason is not None:
        pytest.skip(f"no offscreen OpenGL backend: {reason}")
    from hyperpolicy.envs.manipulation.metaworld_env import MetaWorldEnv
    from hyperpolicy.vla.evaluate import VLAEvalConfig, env_config, evaluate_vla, run_episode

    out = train(adapt_cfg(data, runs, "hyperlora", steps=2), tmp_path / "hl", log=quiet, text=tiny_text)
    run = load_vla_run(out, text=tiny_text)
    calls = []
    run.policy.hn.register_forward_hook(lambda *a: calls.append(1))
    cfg = VLAEvalConfig(tasks="reach-v3", max_episode_steps=5, episodes_per_task=2, workers=1, progress=False)
    with MetaWorldEnv(env_config(run, cfg, "reach-v3")) as env:
        for seed in (1000, 1001):
            assert run_episode(run.policy, env, "Reach the goal position.", seed, "ensemble")["length"] == 5
    assert len(calls) == 2
    res = evaluate_vla(out, cfg, run=run, log=quiet)
    assert res["policy"] == "hyperlora" and res["hn_calls_per_episode"] == 1 and len(calls) == 4
    assert res["tasks"]["reach-v3"]["episodes"] == 2 and res["tasks"]["reach-v3"]["seen"]
    # a cache of envs shared by several evaluations (what bench hyperlora does) changes no episode
    envs: dict = {}
    try:
        shared = [evaluate_vla(out, cfg, run=run, log=quiet, envs=envs) for _ in range(2)]
        assert len(envs) == 1
    finally:
        for env in envs.values():
            env.close()
    for r in shared:
        assert r["tasks"]["reach-v3"]["successes"] == res["tasks"]["reach-v3"]["successes"]
        assert r["tasks"]["reach-v3"]["mean_length"] == res["tasks"]["reach-v3"]["mean_length"]


# ---- bad input ---------------------------------------------------------------------------------------------


def _cli_fails(argv, capsys, out) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert not out.exists(), f"{out} was created"
    return err


def _argv(data, out, policy, *extra):
    return ["vla", "train", "--policy", policy, "--data", str(data), "--out", str(out), "--steps", "2",
            "--batch-size", "4", "--progress", "off", *extra]


def test_a_pretrained_run_that_is_not_a_monolithic_vla_is_named(data, runs, tmp_path, capsys):
    out = tmp_path / "run"
    hl = json.dumps(LORA["hyperlora"])
    err = _cli_fails(_argv(data, out, "hyperlora", "--pretrained", str(runs["hypervla"]), "--policy-config", hl),
                     capsys, out)
    assert f"{runs['hypervla'] / 'config.json'}: policy is 'hypervla'" in err and "'monolithic'" in err
    assert not (runs["hypervla"] / "pretrained").exists()  # nothing written into the other run either
    err = _cli_fails(_argv(data, out, "mt-lora", "--pretrained", str(tmp_path / "nothing")), capsys, out)
    assert "no such run directory" in err
    (tmp_path / "notarun").mkdir()
    err = _cli_fails(_argv(data, out, "mt-lora", "--pretrained", str(tmp_path / "notarun")), capsys, out)
    assert "notarun/config.json: not a run" in err
    err = _cli_fails(_argv(data, out, "mt-lora"), capsys, out)
    assert "VLATrainConfig.pretrained" in err and "--pretrained RUN" in err
    err = _cli_fails(_argv(data, out, "monolithic", "--pretrained", str(runs["monolithic"])), capsys, out)
    assert "trained from scratch" in err
    # a dataset whose widths differ from the base's: the field is named
    err = _cli_fails(_argv(data, out, "mt-lora", "--pretrained", str(runs["monolithic"]), "--chunk-size", "2"),
                     capsys, out)
    assert "chunk_size" in err and "base" in err


def test_cli_adapts_and_resumes(data, runs, tmp_path, capsys):
    out = tmp_path / "cli"
    assert main(_argv(data, out, "mt-lora", "--pretrained", str(runs["monolithic"]), "--rank", "2",
                      "--log-every", "1")) == 0
    assert RunDir(out).is_complete() and load_vla_run(out).policy.config.rank == 2
    assert main(["vla", "train", "--out", str(out), "--resume", "--steps", "3"]) == 0
    assert RunDir(out).last_state()["step"] == 3
    err = _cli_fails(["vla", "train", "--out", str(out), "--resume", "--pretrained", str(runs["hypervla"])], capsys,
                     tmp_path / "unused")
    assert "--pretrained" in err and "conflicts" in err


# ---- full fine-tuning (--init-from) ----------------------------------------------------------------------------


def test_init_from_starts_at_the_pretrained_weights_and_trains_all_of_them(data, runs, tiny_text, tmp_path):
    cfg = VLATrainConfig(data=str(data), policy="monolithic", init_from=str(runs["monolithic"]), steps=3,
                         batch_size=8, warmup_steps=1, log_every=1, lr=3e-3, ema_decay=0.0, progress=False,
                         policy_overrides=dict(NO_AUG))
    pretrained = load_vla_run(runs["monolithic"], text=tiny_text).policy
    _, policy, _ = prepare(cfg, tiny_text)
    theirs = pretrained.state_dict()
    mine = policy.state_dict()
    assert mine.keys() == theirs.keys() and all(torch.equal(mine[k], theirs[k]) for k in mine)  # stats included
    assert policy.config.layers == 2  # the architecture of the run, not of the preset
    assert all(p.requires_grad for p in policy.parameters())
    out = train(cfg, tmp_path / "ft", log=quiet, text=tiny_text)
    tuned = load_vla_run(out, text=tiny_text).policy.state_dict()
    changed = [k for k, v in tuned.items() if v.is_floating_point() and not torch.equal(v, theirs[k])]
    assert any(k.startswith("vision.") or k.startswith("weights.") for k in changed)
    for k in ("state_mean", "state_std", "action_mean", "action_std"):  # the pretrained run's statistics kept
        assert torch.equal(tuned[k], theirs[k]), k


def test_init_from_errors_name_the_field_and_write_nothing(data, runs, tmp_path, capsys):
    out = tmp_path / "ft"
    err = _cli_fails(_argv(data, out, "monolithic", "--init-from", str(runs["hypervla"])), capsys, out)
    assert f"{runs['hypervla'] / 'config.json'}: policy is 'hypervla'" in err and "'monolithic'" in err
    err = _cli_fails(_argv(data, out, "monolithic", "--init-from", str(tmp_path / "nothing")), capsys, out)
    assert "no such run directory" in err
    err = _cli_fails(_argv(data, out, "monolithic", "--init-from", str(runs["monolithic"]), "--chunk-size", "2"),
                     capsys, out)
    assert "policy_config.chunk_size" in err and "--init-from run" in err
    err = _cli_fails(_argv(data, out, "mt-lora", "--pretrained", str(runs["monolithic"]), "--init-from",
                           str(runs["monolithic"])), capsys, out)
    assert "VLATrainConfig.init_from" in err


# ---- K-shot data ------------------------------------------------------------------------------------------------


def test_k_shot_selection_is_the_first_k_episodes_of_every_task_with_their_statistics(tmp_path, tiny_text_dir):
    from hyperpolicy.data.dataset import few_shot_episodes
    from hyperpolicy.data.errors import DatasetError
    from hyperpolicy.data.lerobot import DatasetMeta

    root = write_dataset(tmp_path / "three", lengths=(12, 10, 9), episodes_per_task=3)  # episodes 0-2, 3-5
    assert few_shot_episodes(root, 1) == [0, 3]
    assert few_shot_episodes(root, 2) == [0, 1, 3, 4]
    assert set(few_shot_episodes(root, 1)) < set(few_shot_episodes(root, 2)) < set(few_shot_episodes(root, 3))
    with pytest.raises(DatasetError, match=r"4 episodes per task asked for, but task\(s\) .* have fewer"):
        few_shot_episodes(DatasetMeta.load(root), 4)
    with pytest.raises(ValueError, match="positive integer"):
        few_shot_episodes(root, 0)

    ds = DemoDataset(root, chunk_size=4, episodes=tuple(few_shot_episodes(root, 1)))
    assert len(ds) == 12 + 12  # episodes 0 and 3, the first of each task (length 12 each)
    actions = ds.get_batch(np.arange(len(ds)))[keys.ACTION][:, 0].numpy()  # (N, A) each frame's own action
    np.testing.assert_allclose(ds.stats[keys.ACTION]["mean"].numpy(), actions.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(ds.stats[keys.ACTION]["std"].numpy(), actions.std(0), rtol=1e-4, atol=1e-6)
    full = DemoDataset(root, chunk_size=4)
    assert not torch.allclose(full.stats[keys.ACTION]["mean"], ds.stats[keys.ACTION]["mean"])

    cfg = VLATrainConfig(data=str(root), policy="monolithic", steps=1, batch_size=4, warmup_steps=1, progress=False,
                         episodes_per_task=1,
                         policy_overrides={**TINY["monolithic"], "text_encoder": str(tiny_text_dir)})
    ds_train, policy, _ = prepare(cfg)
    assert ds_train.episodes == [0, 3]
    assert torch.equal(policy.action_mean, ds.stats[keys.ACTION]["mean"])
    with pytest.raises(ValueError, match="episodes_per_task"):
        VLATrainConfig(data=str(root), episodes_per_task=0)


def test_lora_export_takes_an_adapted_run(data, runs, tiny_text, tmp_path, capsys):
    from hyperpolicy.nn.peft_format import ADAPTER_WEIGHTS

    out = train(adapt_cfg(data, runs, "hyperlora", steps=3), tmp_path / "hl", log=quiet, text=tiny_text)
    sentence = "Press the button."
    assert main(["lora", "export", "--run", str(out), "--instruction", sentence, "--out", str(tmp_path / "peft")]) == 0
    saved = load_file(str(tmp_path / "peft" / ADAPTER_WEIGHTS))
    policy = load_vla_run(out, text=tiny_text).policy  # the EMA weights, as evaluation uses them
    for path, (a, b) in policy.task_adapters(sentence).items():
        assert torch.equal(saved[f"base_model.model.{path}.lora_A.weight"], a)
        assert torch.equal(saved[f"base_model.model.{path}.lora_B.weight"], b)
    capsys.readouterr()
    assert main(["lora", "export", "--run", str(runs["monolithic"]), "--instruction", sentence,
                 "--out", str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err
    assert "a 'monolithic' policy has no LoRA adapters" in err and not (tmp_path / "none").exists()


def test_ddp_two_gloo_ranks_adapt_with_identical_parameters(data, runs, tmp_path):
    source = tmp_path / "source"
    shutil.copytree(runs["monolithic"], source)
    shutil.rmtree(source / "pretrained", ignore_errors=True)  # both ranks find no export: rank 0 writes it
    out = tmp_path / "ddp"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", "-m", "hyperpolicy",
           *_argv(data, out, "hyperlora", "--pretrained", str(source), "--steps", "3", "--batch-size", "8",
                  "--log-every", "1", "--policy-config", json.dumps(LORA["hyperlora"]))]
    proc = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"},
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    check = json.loads((out / "ddp_check.json").read_text())
    assert check["world_size"] == 2 and check["checksums"][0] == check["checksums"][1]
    assert [r["step"] for r in RunDir(out).read_metrics()] == [1, 2, 3]
    assert [p.name for p in (source / "pretrained").iterdir()] == ["step_0000004"]
