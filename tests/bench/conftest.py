"""Fixtures of the end-to-end benchmark tests: a module's folder with a tiny text encoder (skipping without an
offscreen OpenGL backend: the benchmarks render Meta-World), and a second invocation of a benchmark."""

from __future__ import annotations

from pathlib import Path

import pytest

from hyperpolicy.cli import main
from vla.tiny_models import make_tiny_bert
from vla.vla_data import gl_unavailable_reason


@pytest.fixture(scope="module")
def bench_tmp(request, tmp_path_factory) -> Path:
    """A fresh folder for the module's benchmark run (``bench_<name>`` of ``test_bench_<name>.py``) with a tiny
    random BERT-like text encoder in ``tiny_bert/``."""
    reason = gl_unavailable_reason()
    if reason is not None:
        pytest.skip(f"no offscreen OpenGL backend: {reason}")
    tmp = tmp_path_factory.mktemp(request.module.__name__.rsplit(".", 1)[-1].removeprefix("test_"))
    make_tiny_bert(tmp / "tiny_bert")
    return tmp


def _mtimes(folder: Path) -> dict[Path, int]:
    return {p: p.stat().st_mtime_ns for p in folder.rglob("*") if p.is_file()}


@pytest.fixture
def rerun(capsys):
    """``rerun(argv, runs)`` invokes the benchmark again (it must exit 0) and returns its stdout and the mtimes of
    every file under ``runs`` before and after (a rerun that reuses every run leaves them equal)."""

    def _rerun(argv: list[str], runs: Path) -> tuple[str, dict[Path, int], dict[Path, int]]:
        before = _mtimes(runs)
        capsys.readouterr()
        assert main(argv) == 0
        return capsys.readouterr().out, before, _mtimes(runs)

    return _rerun
