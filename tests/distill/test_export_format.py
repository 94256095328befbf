"""``export`` takes its format from the ``--out`` suffix and refuses a ``--format`` that disagrees."""

from __future__ import annotations

import numpy as np
import pytest

from hyperpolicy.cli import CLIError, main
from hyperpolicy.cli.distill import export_format
from hyperpolicy.runtime import Specialist


def test_format_from_the_suffix():
    assert export_format("x.onnx", None) == "onnx"
    assert export_format("dir/X.NPZ", None) == "npz"
    assert export_format("x.safetensors", "safetensors") == "safetensors"
    assert export_format("x.bin", "npz") == "npz"  # any other name: --format decides
    with pytest.raises(CLIError, match=r"--format npz does not match --out x.onnx \(a .onnx file\)"):
        export_format("x.onnx", "npz")
    with pytest.raises(CLIError, match="cannot tell the format from the name"):
        export_format("spec", None)


def test_mismatch_is_refused_before_any_work(tmp_path, capsys):
    out = tmp_path / "x.onnx"
    assert main(["export", "--run", str(tmp_path / "no_run"), "--robot", "none.xml", "--format", "npz",
                 "--out", str(out)]) == 2
    assert "--format npz does not match --out" in capsys.readouterr().err  # not "no run": checked first
    assert not out.exists()


def test_export_writes_the_format_its_name_says(student_dir, robots, tmp_path, capsys):
    onnx = pytest.importorskip("onnx")
    out = tmp_path / "spec.onnx"
    assert main(["export", "--run", str(student_dir), "--robot", robots[3], "--out", str(out)]) == 0
    onnx.checker.check_model(onnx.load(str(out)))  # a real ONNX graph, not an npz under that name
    npz = tmp_path / "spec.npz"
    assert main(["export", "--run", str(student_dir), "--robot", robots[3], "--out", str(npz)]) == 0
    sp = Specialist.load(npz)
    assert np.isfinite(sp.forward(np.zeros((sp.n, sp.S), np.float32))).all()  # an npz the runtime reads
