"""Pool workers end with their parent (``die_with_parent``), even when the parent is SIGKILLed; without it a
busy worker outlives the parent (the control case, so the test can fail)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

PARENT = textwrap.dedent("""
    import os, sys, time
    from concurrent.futures import ProcessPoolExecutor
    import multiprocessing as mp

    from hyperpolicy.utils.procs import die_with_parent

    def busy(path):
        with open(path + ".tmp", "w") as f:
            f.write(str(os.getpid()))
        os.replace(path + ".tmp", path)
        time.sleep(120)  # a long job

    if __name__ == "__main__":
        guarded = sys.argv[2] == "1"
        kw = {"initializer": die_with_parent, "initargs": (os.getpid(),)} if guarded else {}
        pool = ProcessPoolExecutor(max_workers=1, mp_context=mp.get_context("spawn"), **kw)
        pool.submit(busy, sys.argv[1])
        time.sleep(120)
""")


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state not in ("Z", "X")  # a zombie has ended; only its parent's wait is missing


def _worker_after_parent_killed(tmp_path: Path, guarded: bool) -> tuple[int, bool]:
    script = tmp_path / "parent.py"
    script.write_text(PARENT)
    pid_file = tmp_path / f"worker_{int(guarded)}.pid"
    parent = subprocess.Popen([sys.executable, str(script), str(pid_file), "1" if guarded else "0"])
    try:
        deadline = time.monotonic() + 90
        while not pid_file.exists():
            assert parent.poll() is None, "the parent script ended early"
            assert time.monotonic() < deadline, "the worker never started"
            time.sleep(0.1)
        worker = int(pid_file.read_text())
        assert _alive(worker)
    finally:
        parent.kill()
        parent.wait()
    deadline = time.monotonic() + 20  # the kernel signals at once; this only bounds the wait
    while _alive(worker) and time.monotonic() < deadline:
        time.sleep(0.1)
    return worker, _alive(worker)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux-only")
def test_a_pool_worker_ends_when_its_parent_is_killed(tmp_path):
    _, alive = _worker_after_parent_killed(tmp_path, guarded=True)
    assert not alive


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux-only")
def test_without_it_the_busy_worker_outlives_its_parent(tmp_path):
    worker, alive = _worker_after_parent_killed(tmp_path, guarded=False)
    try:
        assert alive
    finally:
        if _alive(worker):
            os.kill(worker, signal.SIGKILL)
