"""Issue 27, bad input and faults of a PPO run: a real full disk (safetensors' own error type), an edited
``config.json`` (a wrong-typed field, a changed architecture field) and an ``--out`` that is a dataset each end in
one error line naming the file and the field, and change nothing of the run."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from safetensors import SafetensorError

from hyperpolicy.cli import main
from hyperpolicy.runs import RunDir

FULL = "Error while serializing: I/O error: No space left on device (os error 28)"
"""The message safetensors' writer gives on a full disk."""


@pytest.fixture(scope="module")
def robot(robot_files) -> str:
    return robot_files[0]


def train_argv(robot, out, *extra) -> list[str]:
    return ["train", "--policy", "mlp", "--hidden", "16", "--robots", str(robot), "--total-steps", "64",
            "--num-envs", "2", "--rollout-steps", "16", "--minibatch-size", "16", "--epochs", "1", "--num-workers",
            "0", "--episode-length", "20", "--checkpoint-every", "1", "--progress", "off", "--out", str(out), *extra]


def fails(argv, capsys) -> str:
    """Run the CLI, which must fail with one error line and no traceback; returns stderr."""
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and f"hyperpolicy {argv[0]}: error: " in err, err
    return err


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and not p.name.startswith(".lock")}


@pytest.fixture(scope="module")
def run(robot, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("bad_run_input") / "run"
    assert main(train_argv(robot, out)) == 0
    return out


def edited_copy(run: Path, tmp_path: Path, edit) -> Path:
    copy = tmp_path / "copy"
    import shutil

    shutil.copytree(run, copy, ignore=shutil.ignore_patterns(".lock*"))
    path = copy / "config.json"
    config = json.loads(path.read_text())
    edit(config)
    path.write_text(json.dumps(config, indent=2))
    return copy


def disk_full_after(monkeypatch, saves: int) -> None:
    """safetensors' ``save_file`` in the checkpoint writer raises its real error type once ``saves`` files are
    written (a disk that fills up)."""
    import hyperpolicy.runs.checkpoint as checkpoint

    real, count = checkpoint.save_file, {"n": 0}

    def save_file(*args, **kw):
        count["n"] += 1
        if count["n"] > saves:
            raise SafetensorError(FULL)
        return real(*args, **kw)

    monkeypatch.setattr(checkpoint, "save_file", save_file)


def test_a_full_disk_at_the_first_checkpoint_names_the_file_and_leaves_nothing(robot, tmp_path, capsys,
                                                                               monkeypatch):
    disk_full_after(monkeypatch, 0)
    out = tmp_path / "run"
    err = fails(train_argv(robot, out), capsys)
    assert "WriteError: " in err and "checkpoints/iter_000001/model.safetensors: cannot write it: the disk is full" \
        in err, err
    assert "no checkpoint of this run was written" in err
    assert not out.exists()


def test_a_full_disk_at_a_later_checkpoint_keeps_the_last_one(robot, tmp_path, capsys, monkeypatch):
    disk_full_after(monkeypatch, 4)  # the first checkpoint's three files, then the second's model
    out = tmp_path / "run"
    err = fails(train_argv(robot, out), capsys)
    assert "iter_000002/optimizer.safetensors: cannot write it: the disk is full" in err, err
    assert "the run's last checkpoint iter_000001 is kept" in err
    rd = RunDir(out)
    assert rd.checkpoint_names() == ["iter_000001"] and rd.last_checkpoint().name == "iter_000001"
    assert not [p for p in rd.checkpoints_dir.iterdir() if p.name.endswith(".tmp")]  # no half-written checkpoint


def test_a_full_disk_in_a_distillation_checkpoint_names_the_file(data_dir_for_full_disk, tmp_path, capsys,
                                                                 monkeypatch):
    disk_full_after(monkeypatch, 0)
    out = tmp_path / "student"
    err = fails(["distill", "--data", str(data_dir_for_full_disk), "--student", "multi_robot_mlp", "--epochs", "1",
                 "--progress", "off", "--out", str(out)], capsys)
    assert "epoch_00001/model.safetensors: cannot write it: the disk is full" in err, err
    assert not out.exists()


@pytest.fixture(scope="module")
def data_dir_for_full_disk(run, robot, tmp_path_factory) -> Path:
    data = tmp_path_factory.mktemp("full_disk_data") / "data"
    assert main(["collect", "--teacher", str(run), "--robots", str(robot), "--transitions-per-robot", "40",
                 "--envs-per-robot", "2", "--no-progress", "--out", str(data)]) == 0
    return data


@pytest.mark.parametrize("edit,expect", [
    (lambda c: c["ppo"].__setitem__("num_envs", "4x"), "config.json: ppo: field 'num_envs' must be an int, got \"4x\""),
    (lambda c: c.__setitem__("seed", "zero"), "config.json: field 'seed' must be an int, got \"zero\""),
    (lambda c: c["task_overrides"].__setitem__("episode_length", "x"), "episode_length must be an int"),
])
def test_a_wrong_typed_field_in_the_runs_config_is_named_and_a_resume_writes_nothing(run, tmp_path, capsys, edit,
                                                                                     expect):
    copy = edited_copy(run, tmp_path, edit)
    before = snapshot(copy)
    err = fails(["train", "--out", str(copy), "--resume", "--total-steps", "8192"], capsys)
    assert expect in err and "invalid literal" not in err, err
    assert snapshot(copy) == before  # total_steps not rewritten, nothing set aside
    err = fails(["eval", "--run", str(copy), "--robots", str(run / "robots"), "--episodes", "1"], capsys)
    assert expect in err, err


def test_a_changed_architecture_field_is_named_by_eval_and_refused_by_resume(run, tmp_path, capsys):
    copy = edited_copy(run, tmp_path, lambda c: c["policy_config"].__setitem__("hidden", [32]))
    before = snapshot(copy)
    err = fails(["eval", "--run", str(copy), "--robots", str(run / "robots"), "--episodes", "1"], capsys)
    assert "config.json (field policy_config)" in err and "hidden = [32]" in err, err
    assert "size mismatch" not in err
    err = fails(["train", "--out", str(copy), "--resume", "--total-steps", "8192"], capsys)
    assert "config.json: policy_config does not match" in err and "hidden = [32] recorded vs [16] built" in err, err
    assert snapshot(copy) == before


def test_a_resume_that_fails_after_the_checkpoint_loaded_writes_nothing(run, tmp_path, capsys, monkeypatch):
    """The budget of ``--total-steps`` is written only once the checkpoint and the env state have loaded."""
    import hyperpolicy.rl.ppo as ppo

    copy = edited_copy(run, tmp_path, lambda c: None)
    before = snapshot(copy)

    def broken(*args, **kw):
        raise ValueError("the env state does not fit")

    monkeypatch.setattr(ppo.BatchedLocomotionEnv, "set_state", broken)
    err = fails(["train", "--out", str(copy), "--resume", "--total-steps", "8192"], capsys)
    assert "the env state does not fit" in err
    assert snapshot(copy) == before


def test_a_resume_with_more_steps_writes_the_new_budget(run, tmp_path):
    copy = edited_copy(run, tmp_path, lambda c: None)
    assert main(["train", "--out", str(copy), "--resume", "--total-steps", "128", "--progress", "off"]) == 0
    assert json.loads((copy / "config.json").read_text())["ppo"]["total_steps"] == 128
    assert RunDir(copy).last_checkpoint().name == "iter_000004"


@pytest.mark.parametrize("kind", ["demonstrations", "distillation"])
@pytest.mark.parametrize("inside", [False, True])
def test_train_refuses_an_out_that_is_or_lies_in_a_dataset(robot, tmp_path, capsys, kind, inside):
    ds = tmp_path / "ds"
    if kind == "demonstrations":
        (ds / "meta").mkdir(parents=True)
        (ds / "meta" / "info.json").write_text("{}")
    else:
        ds.mkdir()
        (ds / "manifest.json").write_text(json.dumps({"format": "hyperpolicy.distill/1"}))
    before = snapshot(ds)
    out = ds / "sub" if inside else ds
    err = fails(train_argv(robot, out), capsys)
    assert f"--out {out}: " in err and ("lies inside" in err) == inside
    assert ("a demonstration dataset" if kind == "demonstrations" else "a distillation dataset") in err
    assert snapshot(ds) == before and not (ds / "sub").exists()
