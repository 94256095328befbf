"""Nothing lost, whatever happens to a distillation run or an experts folder (issue 27), as for ``train``
(tests/rl/test_stop_and_lock.py): one writer per folder, refused at once naming the holder's process; SIGTERM ends
the current epoch (iteration) with a checkpoint and a message saying how to resume; a folder holding another kind
of run is named by its kind."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hyperpolicy.cli import main
from hyperpolicy.runs import RunDir

REPO = Path(__file__).resolve().parents[2]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO / "src"), env.get("PYTHONPATH")) if p)
    env["OMP_NUM_THREADS"] = "1"
    return env


def _distill_argv(data, out, *extra) -> list[str]:
    return ["distill", "--data", str(data), "--student", "multi_robot_mlp", "--epochs", "1000000", "--batch-size",
            "32", "--student-config", '{"hidden": [16]}', "--checkpoint-every", "500000", "--progress", "off",
            "--out", str(out), *extra]


def _start(argv: list[str], log: Path) -> subprocess.Popen:
    # stdout (a line per epoch) to a file: a full pipe would stall the run
    with open(log, "w") as f:
        return subprocess.Popen([sys.executable, "-m", "hyperpolicy", *argv], env=_env(), stdout=f,
                                stderr=subprocess.PIPE, text=True)


def _wait_rows(metrics: Path, n: int, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    t0 = time.time()
    while time.time() - t0 < timeout:
        if metrics.exists() and len(metrics.read_text().splitlines()) >= n:
            return
        if proc.poll() is not None:
            pytest.fail(f"the run ended early: {proc.communicate()}")
        time.sleep(0.1)
    pytest.fail(f"no {n} metrics rows in {metrics} after {timeout} s")


def _stop(proc: subprocess.Popen) -> str:
    try:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return err


def _refused(argv: list[str], pid: int, capsys) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"is in use by process {pid}" in err and "Traceback" not in err, err
    return err


def _epochs(out: Path) -> list[int]:
    return [r["epoch"] for r in RunDir(out).read_metrics()]


def _check_stopped(proc: subprocess.Popen, err: str, out: Path) -> int:
    """The run stopped on SIGTERM: exit 143, the resume command, the stop epoch checkpointed once."""
    assert proc.returncode == 143, err
    assert "stopped by SIGTERM after epoch" in err and f"distill --out {out} --resume" in err, err
    assert "Traceback" not in err
    rd = RunDir(out)
    epoch = rd.last_state()["epoch"]
    assert rd.last_checkpoint().name == f"epoch_{epoch:05d}"  # the stop epoch (not epoch 500000)
    assert _epochs(out) == list(range(1, epoch + 1))  # ... logged once
    return epoch


def test_a_second_distill_writer_is_refused_and_sigterm_checkpoints_the_epoch(data_dir, tmp_path, capsys):
    out = tmp_path / "ST"
    first = _start(_distill_argv(data_dir, out), tmp_path / "first.log")
    try:
        _wait_rows(out / "metrics.jsonl", 3, first)
        _refused(_distill_argv(data_dir, out), first.pid, capsys)  # a new run into it
    finally:
        err = _stop(first)
    stopped = _check_stopped(first, err, out)
    # the resume continues from the stop epoch (the lock died with the stopped process) and is itself the writer
    second = _start(["distill", "--out", str(out), "--resume", "--progress", "off"], tmp_path / "second.log")
    try:
        _wait_rows(out / "metrics.jsonl", stopped + 3, second)
        _refused(["distill", "--out", str(out), "--resume", "--progress", "off"], second.pid, capsys)
        _refused(_distill_argv(data_dir, out), second.pid, capsys)
    finally:
        err = _stop(second)
    assert _check_stopped(second, err, out) > stopped


@pytest.fixture(scope="module")
def ppo_run(tmp_path_factory) -> Path:
    """A folder that holds a (checkpointed) PPO run, as its config.json records it."""
    ppo = tmp_path_factory.mktemp("held") / "ppo"
    (ppo / "checkpoints" / "iter_000001").mkdir(parents=True)
    (ppo / "checkpoints" / "last").write_text("iter_000001\n")
    RunDir(ppo).write_config("ppo", {"policy": "mlp"})
    return ppo


def _files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and not p.name.startswith(".lock")}


def test_a_folder_holding_another_kind_of_run_is_named_by_its_kind(data_dir, student_dir, ppo_run, tmp_path,
                                                                   capsys):
    """``distill --out`` holding a PPO run names what it holds (kind 'ppo'), not 'a run'; its own kind points to
    --resume. Both the lock holder's check and the trainer's own (every rank's) say so."""
    from hyperpolicy.distill.config import DistillConfig
    from hyperpolicy.distill.train import _distill, distill

    before = _files(ppo_run)
    assert main(_distill_argv(data_dir, ppo_run)) == 2
    err = capsys.readouterr().err
    assert f"{ppo_run} already holds a PPO run (kind 'ppo' in {ppo_run / 'config.json'}), not a distillation run" \
        in err and "--resume" not in err and "Traceback" not in err, err
    cfg = DistillConfig(data=str(data_dir), student="multi_robot_mlp", epochs=1, batch_size=32,
                        student_overrides={"hidden": (16,)})
    for fn in (lambda: distill(cfg, ppo_run, log=lambda s: None),
               lambda: _distill(cfg, ppo_run, False, lambda s: None, None, False)):  # a rank > 0 checks it itself
        with pytest.raises(FileExistsError, match=r"already holds a PPO run \(kind 'ppo' .*not a distillation run"):
            fn()
    assert _files(ppo_run) == before
    own = shutil.copytree(student_dir, tmp_path / "own", ignore=shutil.ignore_patterns(".lock*"))
    with pytest.raises(FileExistsError, match="already holds a distillation run; pass --resume to continue it"):
        _distill(cfg, own, False, lambda s: None, None, False)


# ------------------------------------------------------------------------------------------ experts train
def _experts_argv(robot: str, out: Path) -> list[str]:
    return ["experts", "train", "--robots", robot, "--out", str(out), "--steps-per-robot", "20000000",
            "--checkpoint-every", "100000", "--episodes", "1"]


def test_a_second_experts_writer_is_refused_and_sigterm_checkpoints_the_iteration(robot_files, tmp_path, capsys):
    robot = robot_files[0]
    out = tmp_path / "E"
    run = out / "runs" / Path(robot).stem
    first = _start(_experts_argv(robot, out), tmp_path / "experts.log")
    try:
        _wait_rows(run / "metrics.jsonl", 1, first)
        err = _refused(_experts_argv(robot, out), first.pid, capsys)
        assert "another writer of this experts folder" in err
    finally:
        err = _stop(first)
    assert first.returncode == 143, err
    assert "stopped by SIGTERM after iteration" in err and f"--out {run} --resume" in err, err
    assert "Traceback" not in err
    rd = RunDir(run)
    it = rd.last_state()["iteration"]
    assert rd.last_checkpoint().name == f"iter_{it:06d}"  # the stop iteration (not iteration 100000)
    assert [r["iteration"] for r in rd.read_metrics()] == list(range(1, it + 1))
    assert not (out / "results").exists()  # a stopped expert is no result: the next `experts train` resumes it
