"""The VLA behaviour-cloning loop: schedule, overfitting, exact resume, DDP, the run directory and bad input."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch
from safetensors.torch import load_file

from hyperpolicy import keys
from hyperpolicy.cli import main
from hyperpolicy.data.errors import DatasetError
from hyperpolicy.data.lerobot import DatasetMeta
from hyperpolicy.runs import CheckpointError, RunDir
from hyperpolicy.vla.train import TIMING_KEYS, VLATrainConfig, load_vla_run, lr_factor, train

from .vla_data import TINY, write_dataset

NO_AUG = {"aug_shift": 0, "aug_brightness": 0.0, "aug_contrast": 0.0, "aug_saturation": 0.0}


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("vla_data") / "demos")


def tiny_cfg(data, policy, text_dir, **fields):
    overrides = {**TINY[policy], **fields.pop("policy_overrides", {})}
    if policy != "base":
        overrides["text_encoder"] = str(text_dir)
    base = dict(data=str(data), policy=policy, policy_overrides=overrides, steps=6, batch_size=8, warmup_steps=2,
                log_every=2, checkpoint_every=3, progress=False)
    return VLATrainConfig.from_dict({**base, **fields})


def quiet(_line: str) -> None:
    pass


def test_lr_schedule_is_linear_warmup_then_octo_rsqrt():
    assert [lr_factor(s, 4, 10) for s in range(4)] == [0.25, 0.5, 0.75, 1.0]
    assert lr_factor(4, 4, 10) == 1.0  # the decay starts at 1 right after the warm-up
    assert lr_factor(4 + 30, 4, 10) == pytest.approx(1 / np.sqrt(40 / 10))
    assert lr_factor(0, 0, 10) == 1.0


def test_config_refuses_unknown_keys_and_bad_values(data):
    with pytest.raises(ValueError, match=r"unknown config key\(s\) \['bogus'\]"):
        VLATrainConfig.from_dict({"data": str(data), "bogus": 1})
    with pytest.raises(ValueError, match="unknown policy 'octo'"):
        VLATrainConfig(data=str(data), policy="octo")
    with pytest.raises(ValueError, match="ema_decay"):
        VLATrainConfig(data=str(data), ema_decay=1.0)


def test_hypervla_overfits_two_episodes_per_task_and_the_run_records_what_it_is(data, tiny_text_dir, tmp_path):
    cfg = tiny_cfg(data, "hypervla", tiny_text_dir, steps=80, batch_size=16, lr=2e-3, warmup_steps=10,
                   log_every=10, checkpoint_every=40, ema_decay=0.9, paraphrase=False, policy_overrides=NO_AUG)
    out = train(cfg, tmp_path / "run", log=quiet)
    rows = RunDir(out).read_metrics()
    losses = [r["loss"] for r in rows]
    assert [r["step"] for r in rows] == list(range(10, 81, 10))
    assert all(np.isfinite(losses))
    assert losses[-1] < 0.05 * losses[0], losses  # measured: 1.0 -> 0.012
    raw = json.loads((out / "config.json").read_text())
    assert raw["kind"] == "vla" and raw["policy"] == "hypervla"
    assert raw["policy_config"]["image_key"] == keys.image_key("corner") and raw["policy_config"]["action_dim"] == 4
    assert raw["env"]["camera"] == "corner" and raw["env"]["image_size"] == 16
    assert raw["env"]["env_names"] == ["button-press-topdown-v3", "reach-v3"]
    state = RunDir(out).last_state()
    assert state["done"] and state["step"] == 80
    groups = {g["name"]: g for g in state["optimizer_param_groups"]}
    assert groups["heads"]["weight_decay"] == 0.05 and groups["rest"]["weight_decay"] == 0.0
    assert groups["vision"]["lr"] == pytest.approx(0.1 * groups["rest"]["lr"])

    # the loaded run acts with the EMA weights (not the last ones) and fits the data better than at the start
    run = load_vla_run(out)
    assert run.kind == "vla" and run.step == 80 and not run.policy.training
    ckpt = RunDir(out).last_checkpoint()
    ema = {k[4:]: v for k, v in load_file(str(ckpt / "extra.safetensors")).items() if k.startswith("ema/")}
    last = load_file(str(ckpt / "model.safetensors"))
    sd = run.policy.state_dict()
    assert all(torch.equal(sd[k], ema[k]) for k in sd)
    assert any(not torch.equal(sd[k], last[k]) for k in sd if sd[k].is_floating_point())
    from hyperpolicy.data.dataset import DemoDataset

    ds = DemoDataset(data, chunk_size=4, image_keys=(keys.image_key("corner"),))
    batch = ds.get_batch(np.arange(len(ds)))
    with torch.no_grad():
        assert run.policy(batch)[0].item() < 0.5 * losses[0]


def _weights(out):
    ckpt = RunDir(out).last_checkpoint()
    return {**load_file(str(ckpt / "model.safetensors")), **load_file(str(ckpt / "extra.safetensors"))}


def _rows(out):
    return [{k: v for k, v in r.items() if k not in TIMING_KEYS} for r in RunDir(out).read_metrics()]


@pytest.mark.usefixtures("one_torch_thread")  # with 2 threads + crop augmentation it is 8e-6 off (docs/design.md)
def test_resume_is_bit_identical(data, tiny_text_dir, tmp_path):
    # augmentation and paraphrase sampling on: their random draws must continue exactly after a resume;
    # logging every 3 steps and stopping at 4 leaves a half-filled logging window in the checkpoint
    cfg = tiny_cfg(data, "hypervla", tiny_text_dir, steps=8, log_every=3, checkpoint_every=3, ema_decay=0.5,
                   policy_overrides={"aug_crop_scale": 0.8})
    straight = train(cfg, tmp_path / "straight", log=quiet)
    half = train(cfg, tmp_path / "half", log=quiet, max_steps=4)
    assert RunDir(half).last_state()["step"] == 4 and not RunDir(half).is_complete()
    resumed = train(cfg, half, resume=True, log=quiet)
    a, b = _weights(straight), _weights(resumed)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert _rows(straight) == _rows(resumed) and [r["step"] for r in _rows(resumed)] == [3, 6, 8]
    assert RunDir(resumed).is_complete()


def test_ddp_two_gloo_ranks_keep_identical_parameters(data, tmp_path):
    out = tmp_path / "ddp"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", "-m", "hyperpolicy",
           "vla", "train", "--policy", "base", "--data", str(data), "--out", str(out), "--steps", "3",
           "--batch-size", "8", "--log-every", "1", "--progress", "off", "--policy-config", json.dumps(TINY["base"])]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    check = json.loads((out / "ddp_check.json").read_text())
    assert check["world_size"] == 2 and check["checksums"][0] == check["checksums"][1]
    rows = RunDir(out).read_metrics()
    assert [r["step"] for r in rows] == [1, 2, 3]  # rank 0 alone writes
    assert RunDir(out).last_state()["world_size"] == 2
    # a checkpoint of 2 ranks is not resumed by one process (the batches would be split differently)
    config = (out / "config.json").read_text()
    assert main(["vla", "train", "--out", str(out), "--resume", "--steps", "4"]) == 2
    assert (out / "config.json").read_text() == config  # refused before anything changed


# ---- the command line and bad input --------------------------------------------------------------------


def _cli_fails(argv, capsys, out=None) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    if out is not None:
        assert not out.exists(), f"{out} was created"
    return err


def _train_argv(data, out, *extra):
    return ["vla", "train", "--policy", "base", "--data", str(data), "--out", str(out), "--steps", "2",
            "--batch-size", "4", "--progress", "off", "--policy-config", json.dumps(TINY["base"]), *extra]


def test_cli_trains_and_resume_refuses_a_changed_architecture(data, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(_train_argv(data, out, "--log-every", "1")) == 0
    assert RunDir(out).kind() == "vla" and RunDir(out).is_complete()
    err = _cli_fails(["vla", "train", "--out", str(out), "--resume", "--head-dim", "32"], capsys)
    assert "head_dim" in err and "conflicts with the run's policy config" in err
    err = _cli_fails(["vla", "train", "--out", str(out), "--resume", "--lr", "0.1"], capsys)
    assert "--lr 0.1 conflicts" in err
    assert main(["vla", "train", "--out", str(out), "--resume", "--steps", "3"]) == 0  # extends the run
    assert RunDir(out).last_state()["step"] == 3 and len(RunDir(out).read_metrics()) == 3
    err = _cli_fails(_train_argv(data, tmp_path / "r2", "--hn-dim", "8"), capsys, tmp_path / "r2")
    assert "--hn-dim applies to --policy hypervla" in err  # (and hyperlora, which has an HN too)


def test_dataset_without_images_is_refused_naming_the_field(tmp_path, capsys):
    from hyperpolicy.data.lerobot import DatasetWriter, Feature

    root = tmp_path / "noimg"
    w = DatasetWriter.create(root, {keys.OBS_STATE: Feature("float32", (4,)), keys.ACTION: Feature("float32", (4,))},
                             fps=10, robot_type="test")
    w.add_episode({keys.OBS_STATE: np.zeros((3, 4), np.float32), keys.ACTION: np.zeros((3, 4), np.float32)},
                  "reach the goal")
    w.flush()
    err = _cli_fails(_train_argv(root, tmp_path / "run"), capsys, tmp_path / "run")
    assert "meta/info.json: features: no image feature" in err


def test_mismatched_action_width_is_refused(data, tmp_path, capsys):
    err = _cli_fails(_train_argv(data, tmp_path / "run", "--policy-config", json.dumps({**TINY["base"],
                                                                                      "action_dim": 7})),
                     capsys, tmp_path / "run")
    assert "features.action.shape is [4], but the policy's action_dim is 7" in err


def _copy(data, dst):
    import shutil

    shutil.copytree(data, dst)
    return dst


def _rewrite_data(root, change):
    path = DatasetMeta.load(root).data_files()[0]
    pq.write_table(change(pq.read_table(path)), path)


def test_nan_actions_missing_columns_and_a_wrong_schema_name_the_file_and_field(data, tmp_path, capsys):
    nan = _copy(data, tmp_path / "nan")

    def with_nan(t):
        a = np.stack(t.column(keys.ACTION).to_numpy(zero_copy_only=False)).astype(np.float32)
        a[2, 1] = np.nan
        col = pa.FixedSizeListArray.from_arrays(pa.array(a.reshape(-1)), 4)
        return t.set_column(t.column_names.index(keys.ACTION), keys.ACTION, col)

    _rewrite_data(nan, with_nan)
    err = _cli_fails(_train_argv(nan, tmp_path / "r1"), capsys, tmp_path / "r1")
    assert "data/chunk-000/file-000.parquet: action: 1 frame(s) with NaN/inf" in err

    missing = _copy(data, tmp_path / "missing")
    _rewrite_data(missing, lambda t: t.drop_columns([keys.OBS_STATE]))
    err = _cli_fails(_train_argv(missing, tmp_path / "r2"), capsys, tmp_path / "r2")
    assert "observation.state: column missing" in err

    schema = _copy(data, tmp_path / "schema")
    info_path = schema / "meta/info.json"
    info = json.loads(info_path.read_text())
    info["features"][keys.ACTION]["dtype"] = "float64"
    info_path.write_text(json.dumps(info))
    err = _cli_fails(_train_argv(schema, tmp_path / "r3"), capsys, tmp_path / "r3")
    assert "action: dtype float, expected float64" in err

    with pytest.raises(DatasetError, match="meta/tasks.parquet: missing column 'task_index'"):
        bad = _copy(data, tmp_path / "tasks")
        pq.write_table(pq.read_table(bad / "meta/tasks.parquet").drop_columns(["task_index"]),
                       bad / "meta/tasks.parquet")
        train(tiny_cfg(bad, "base", None), tmp_path / "r4", log=quiet)
    assert not (tmp_path / "r4").exists()


def test_truncated_checkpoint_is_named(data, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(_train_argv(data, out)) == 0
    ckpt = RunDir(out).last_checkpoint()
    path = ckpt / "extra.safetensors"
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(CheckpointError, match="extra.safetensors: content does not match the manifest hash"):
        load_vla_run(out)
    err = _cli_fails(["vla", "eval", "--run", str(out), "--tasks", "reach-v3", "--episodes-per-task", "1"], capsys)
    assert "extra.safetensors: content does not match the manifest hash (truncated or corrupt)" in err
    err = _cli_fails(["vla", "eval", "--run", str(data), "--tasks", "reach-v3"], capsys)
    assert "not a run (no config.json)" in err
