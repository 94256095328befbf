"""Nothing lost, whatever happens to a VLA run (issue 27), as for ``train`` (tests/rl/test_stop_and_lock.py): SIGTERM
ends the current step with a checkpoint and a message saying how to resume, under torchrun on every rank at the
same step; a resume that fails writes nothing, ``config.json`` included."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hyperpolicy.cli import main
from hyperpolicy.runs import CheckpointError, RunDir
from hyperpolicy.vla.train import saved_config, train

from .vla_data import TINY, write_dataset

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("vla_stop") / "demos")


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO / "src"), env.get("PYTHONPATH")) if p)
    env["OMP_NUM_THREADS"] = "1"
    return env


def _argv(data, out, *extra) -> list[str]:
    return ["vla", "train", "--policy", "task_cnn", "--data", str(data), "--out", str(out), "--batch-size", "4",
            "--progress", "off", "--policy-config", json.dumps(TINY["task_cnn"]), *extra]


def _start(data, out, *extra, nproc: int = 1) -> subprocess.Popen:
    launcher = (["-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={nproc}"] if nproc > 1 else [])
    cmd = [sys.executable, *launcher, "-m", "hyperpolicy", *_argv(data, out, "--steps", "100000", "--log-every", "1",
                                                                 "--checkpoint-every", "50000", *extra)]
    return subprocess.Popen(cmd, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_rows(out: Path, n: int, proc: subprocess.Popen, timeout: float = 180.0) -> None:
    t0 = time.time()
    while time.time() - t0 < timeout:
        path = out / "metrics.jsonl"
        if path.exists() and len(path.read_text().splitlines()) >= n:
            return
        if proc.poll() is not None:
            pytest.fail(f"the run ended early: {proc.communicate()}")
        time.sleep(0.2)
    pytest.fail(f"no {n} metrics rows after {timeout} s")


def _steps(out: Path) -> list[int]:
    return [r["step"] for r in RunDir(out).read_metrics()]


def test_a_second_writer_is_refused_and_sigterm_checkpoints_the_step(data, tmp_path):
    out = tmp_path / "VT"
    first = _start(data, out)
    try:
        _wait_rows(out, 3, first)
        second = subprocess.run([sys.executable, "-m", "hyperpolicy", "vla", "train", "--out", str(out), "--resume"],
                                env=_env(), capture_output=True, text=True, timeout=120)
        assert second.returncode == 2
        assert f"is in use by process {first.pid}" in second.stderr and "Traceback" not in second.stderr
        first.send_signal(signal.SIGTERM)
        _, err = first.communicate(timeout=120)
    finally:
        if first.poll() is None:
            first.kill()
    assert first.returncode == 143, err
    assert "stopped by SIGTERM after step" in err and f"vla train --out {out} --resume" in err, err
    assert "Traceback" not in err
    rd = RunDir(out)
    step = rd.last_state()["step"]
    assert rd.last_checkpoint().name == f"step_{step:07d}"  # the stop step is checkpointed (not step 50000)
    assert _steps(out) == list(range(1, step + 1))  # ... once
    # the resume continues from there (the lock died with the stopped process)
    res = subprocess.run([sys.executable, "-m", "hyperpolicy", "vla", "train", "--out", str(out), "--resume",
                          "--steps", str(step + 2)], env=_env(), capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert _steps(out) == list(range(1, step + 3)) and rd.is_complete()


def _children(pid: int) -> list[int]:
    path = Path(f"/proc/{pid}/task/{pid}/children")
    return [int(c) for c in path.read_text().split()] if path.exists() else []


def _rank_pid(launcher: int, rank: int, timeout: float = 60.0) -> int:
    t0 = time.time()
    while time.time() - t0 < timeout:
        for child in _children(launcher):
            try:
                env = Path(f"/proc/{child}/environ").read_bytes().split(b"\0")
            except OSError:
                continue
            if f"RANK={rank}".encode() in env:
                return child
        time.sleep(0.2)
    pytest.fail(f"no rank {rank} worker under torchrun {launcher}")


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="finds torchrun's workers in /proc")
def test_sigterm_to_one_torchrun_rank_stops_every_rank_at_one_step(data, tmp_path):
    out = tmp_path / "ddp"
    proc = _start(data, out, nproc=2)
    try:
        _wait_rows(out, 3, proc)
        os.kill(_rank_pid(proc.pid, 1), signal.SIGTERM)  # rank 1 alone: the ranks agree to stop (rank 0 writes)
        _, err = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode != 0, err  # torchrun reports its workers' exit 143
    assert "stopped by SIGTERM after step" in err, err[-3000:]
    rd = RunDir(out)
    state = rd.last_state()
    assert state["world_size"] == 2 and _steps(out) == list(range(1, state["step"] + 1))
    assert rd.last_checkpoint().name == f"step_{state['step']:07d}"


@pytest.fixture(scope="module")
def run(data, tmp_path_factory):
    out = tmp_path_factory.mktemp("vla_stop_run") / "run"
    assert main(_argv(data, out, "--steps", "6", "--checkpoint-every", "3")) == 0
    return out


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and not p.name.startswith(".lock")}


def test_a_resume_that_fails_to_load_writes_nothing(run, tmp_path, capsys):
    bad = shutil.copytree(run, tmp_path / "copy")
    raw = json.loads(RunDir(bad).config_path.read_text())
    raw["policy_config"]["hidden"] *= 2  # a changed architecture: the weights no longer fit
    RunDir(bad).config_path.write_text(json.dumps(raw))
    before = _snapshot(bad)
    assert main(["vla", "train", "--out", str(bad), "--resume", "--steps", "8", "--log-every", "2"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and "hidden" in err, err
    assert _snapshot(bad) == before  # was: "steps" 6 -> 8 in config.json, written before the checkpoint loaded
    # the library: the changes reach config.json only once the resume has loaded
    with pytest.raises(CheckpointError):
        train(saved_config(RunDir(bad)), bad, resume=True, log=lambda s: None, resume_changes={"steps": 8})
    assert _snapshot(bad) == before
    with pytest.raises(ValueError, match=r"\['lr'\] cannot change on resume"):
        train(saved_config(RunDir(bad)), bad, resume=True, log=lambda s: None, resume_changes={"lr": 1e-3})


def test_a_resume_that_loads_records_its_changes(run, tmp_path):
    good = shutil.copytree(run, tmp_path / "copy")
    assert main(["vla", "train", "--out", str(good), "--resume", "--steps", "8", "--log-every", "2"]) == 0
    cfg = RunDir(good).read_config()
    assert (cfg["steps"], cfg["log_every"], RunDir(good).last_state()["step"]) == (8, 2, 8)
