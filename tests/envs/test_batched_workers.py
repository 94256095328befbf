"""A worker process that dies makes the batched env raise, whatever the number of robots; it never hangs."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from hyperpolicy.envs.locomotion.batched import BatchedLocomotionEnv, WorkerError
from hyperpolicy.morphology.design import generate_robots, write_robot_set


@pytest.fixture(scope="module")
def robot_set(tmp_path_factory):
    return write_robot_set(tmp_path_factory.mktemp("workers") / "set", generate_robots(20, seed=5))


def test_a_killed_worker_is_reported_by_the_next_step(robot_set):
    robots = sorted((robot_set / "xml").glob("*.xml"))[:4]
    env = BatchedLocomotionEnv(robots, num_envs=4, num_workers=2, episode_length=50)
    try:
        env.reset(seed=0)
        env.step(np.zeros((4, env.action_dim)))
        victim = env._procs[1]
        os.kill(victim.pid, signal.SIGKILL)
        with pytest.raises(WorkerError, match=rf"worker 1 \(pid {victim.pid}\) exited with code -9"):
            for _ in range(3):  # the first step may still be answered if the kill lands late
                env.step(np.zeros((4, env.action_dim)))
    finally:
        env.close()
    assert all(not p.is_alive() for p in env._procs)


def test_a_script_without_a_main_guard_fails_instead_of_hanging(robot_set, tmp_path):
    """Spawned workers re-run an unguarded script and die while the parent sends them 20 robots."""
    script = tmp_path / "unguarded.py"
    script.write_text(textwrap.dedent(f"""
        from pathlib import Path
        from hyperpolicy.envs.locomotion.batched import BatchedLocomotionEnv

        robots = sorted(Path({str(robot_set / "xml")!r}).glob("*.xml"))
        env = BatchedLocomotionEnv(robots, num_envs=len(robots), num_workers=2)
        env.reset(seed=0)
        print("unreachable")
    """))
    try:
        proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300,
                              cwd=tmp_path)
    except subprocess.TimeoutExpired:
        pytest.fail("the parent hung after its workers died")
    assert proc.returncode != 0 and "unreachable" not in proc.stdout
    assert "WorkerError: locomotion worker failed" in proc.stderr
    assert 'if __name__ == "__main__":' in proc.stderr.splitlines()[-1]
