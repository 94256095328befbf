"""A real ``hyperpolicy train`` process killed with SIGKILL after a checkpoint, then resumed, gives the run an
uninterrupted process gives: the same weights and the same ``metrics.jsonl``, row for row."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import torch
from safetensors.torch import load_file

from hyperpolicy.runs import RunDir
from hyperpolicy.runs.checkpoint import load_checkpoint

SRC = Path(__file__).resolve().parents[2] / "src"
ITERATIONS = 80
TIMING = ("steps_per_s", "rollout_steps_per_s")  # wall-clock figures: the only fields allowed to differ


def command(robot: str, out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "hyperpolicy", "train", "--out", str(out), "--policy", "mlp", "--robots", robot,
            "--total-steps", str(ITERATIONS * 2 * 16), "--num-envs", "2", "--rollout-steps", "16", "--epochs", "1",
            "--minibatch-size", "16", "--num-workers", "0", "--checkpoint-every", "3", "--warmup-iters", "1",
            "--balance-warmup-iters", "2", "--target-kl", "none", "--hidden", "16", "--episode-length", "20", *extra]


def env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": f"{SRC}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}


def logged_rows(rd: RunDir) -> int:
    """Complete rows in ``metrics.jsonl`` (the writer may be half-way through one)."""
    return rd.metrics_path.read_text().count("\n") if rd.metrics_path.is_file() else 0


def test_sigkill_then_resume_equals_an_uninterrupted_run(robot_files, tmp_path):
    robot = robot_files[0]
    straight = tmp_path / "straight"
    subprocess.run(command(robot, straight), env=env(), check=True, capture_output=True, timeout=300)

    run = tmp_path / "run"
    proc = subprocess.Popen(command(robot, run), env=env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        rd = RunDir(run)
        deadline = time.monotonic() + 240
        # kill once the first checkpoint (iteration 3) exists and the row of iteration 4 is logged: the
        # interrupted iteration's row is in metrics.jsonl, but not in the checkpoint
        while rd.last_checkpoint() is None or logged_rows(rd) <= 3:
            assert proc.poll() is None, "the training process ended before it could be killed"
            assert time.monotonic() < deadline, "no checkpoint within 240 s"
            time.sleep(0.002)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    killed_at = load_checkpoint(run)["state"]["iteration"]
    assert logged_rows(rd) > killed_at, "no row was logged after the checkpoint: the kill came too late"
    assert not rd.is_complete() and killed_at < ITERATIONS, "killed too late to test a resume"

    subprocess.run(command(robot, run, "--resume"), env=env(), check=True, capture_output=True, timeout=300)

    a = load_file(str(load_checkpoint(straight)["path"] / "model.safetensors"))
    b = load_file(str(load_checkpoint(run)["path"] / "model.safetensors"))
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), f"{k} differs after the kill and resume"
    rows_a, rows_b = RunDir(straight).read_metrics(), RunDir(run).read_metrics()
    assert [r["iteration"] for r in rows_b] == list(range(1, ITERATIONS + 1))
    assert any(r["episodes"] for r in rows_a[killed_at:]), "episodes end after the checkpoint (mean_return moves)"
    for ra, rb in zip(rows_a, rows_b, strict=True):  # as JSON text: NaN (no episode yet) equals NaN
        same = [json.dumps({k: v for k, v in r.items() if k not in TIMING}, sort_keys=True) for r in (ra, rb)]
        assert same[0] == same[1], f"iteration {ra['iteration']}: {same[0]} != {same[1]}"
