"""Issue 27 on the VLA paths, as for ``train`` (tests/rl/test_stop_and_lock.py): a second writer of a run (a new
run into it, or ``--resume``) is refused at once naming the process that holds it; ``--checkpoint`` names one of
the run's own checkpoints (another run's path is refused before anything is read or written); a run ``--out`` in a
dataset of either kind (the shared :func:`hyperpolicy.cli.options.check_run_out`) is refused."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from hyperpolicy.cli import main
from hyperpolicy.runs import RunDir

from .vla_data import TINY, write_dataset

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("vla_lock") / "demos")


def _train_argv(data, out, *extra) -> list[str]:
    return ["vla", "train", "--policy", "task_cnn", "--data", str(data), "--out", str(out), "--steps", "2",
            "--batch-size", "4", "--checkpoint-every", "1", "--progress", "off", "--policy-config",
            json.dumps(TINY["task_cnn"]), *extra]


@pytest.fixture(scope="module")
def runs(data, tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("vla_lock_runs")
    for name in ("V1", "V2"):
        assert main(_train_argv(data, root / name)) == 0
    return {name: root / name for name in ("V1", "V2")}


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and not p.name.startswith(".lock")}


def _fails(argv, capsys) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.count("\n") == 1, err
    return err


HOLD = ("import sys, time\nfrom hyperpolicy.runs import run_lock\nwith run_lock(sys.argv[1]):\n"
        "    print('held', flush=True)\n    time.sleep(120)\n")


def test_a_second_vla_writer_is_refused_naming_the_holder(data, runs, capsys):
    """Another process holds the run (as a running ``vla train`` does, via run_lock): a new run into the folder
    and a ``--resume`` of it are both refused at once, naming its process, and the run is left as it was."""
    run = runs["V1"]
    before = _snapshot(run)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (str(REPO / "src"), os.environ.get("PYTHONPATH"))
                                                       if p)}
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(run)], env=env, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        for argv in (_train_argv(data, run), ["vla", "train", "--out", str(run), "--resume", "--steps", "3"]):
            err = _fails(argv, capsys)
            assert f"{run} is in use by process {holder.pid} (another writer of this VLA run)" in err, err
    finally:
        holder.kill()
        holder.wait()
    assert _snapshot(run) == before


@pytest.mark.parametrize("spelling", ["relative", "absolute"])
def test_checkpoint_names_resolve_inside_the_run(runs, tmp_path, capsys, spelling):
    """``vla eval`` (and ``vla export``) ``--checkpoint`` names one of the run's own checkpoints: a checkpoint of
    another run is refused naming the option and the run's names, before anything of the run changes."""
    v1, v2 = RunDir(runs["V1"]), RunDir(runs["V2"])
    other = ("../../V2/checkpoints/step_0000001" if spelling == "relative"
             else str(v2.checkpoints_dir / "step_0000001"))
    assert (v1.checkpoints_dir / other).is_dir()  # it does name a checkpoint: V2's
    before = _snapshot(v1.path)
    for argv in (["vla", "eval", "--run", str(v1.path), "--tasks", "reach-v3", "--episodes-per-task", "1",
                  "--checkpoint", other],
                 ["vla", "export", "--run", str(v1.path), "--instruction", "reach the goal", "--image",
                  str(tmp_path / "x.png"), "--out", str(tmp_path / "s.onnx"), "--checkpoint", other]):
        err = _fails(argv, capsys)
        assert f"--checkpoint {other}: not a checkpoint name of {v1.path}" in err, err
        assert "step_0000001, step_0000002" in err
    assert _snapshot(v1.path) == before and not (tmp_path / "s.onnx").exists()


@pytest.mark.parametrize("inside", [False, True])
def test_vla_train_refuses_an_out_in_a_distillation_dataset(data, tmp_path, capsys, inside):
    """The shared check of a run's --out: a distillation dataset (not only a demonstration dataset) is named."""
    ds = tmp_path / "ds"
    ds.mkdir()
    (ds / "manifest.json").write_text(json.dumps({"format": "hyperpolicy.distill/1"}))
    out = ds / "run" if inside else ds
    err = _fails(_train_argv(data, out), capsys)
    assert f"--out {out}: " in err and ("lies inside" in err) == inside
    assert "a distillation dataset (it holds manifest.json)" in err
    err = _fails(["vla", "pretrain-vision", "--data", str(data), "--out", str(ds / "enc")], capsys)
    assert f"--out {ds / 'enc'}: lies inside {ds}, which is a distillation dataset" in err
    assert sorted(p.name for p in ds.iterdir()) == ["manifest.json"]
