"""The machine record of reports: every value read from this machine."""

from __future__ import annotations

import os
import platform
import sys
from types import SimpleNamespace

import mujoco
import numpy
import pytest
import torch

from hyperpolicy.utils import machine as machine_module
from hyperpolicy.utils.machine import gl_renderer, machine_info, machine_markdown, recorded_machine


def test_machine_info_reads_cores_versions_and_os_from_this_machine():
    info = machine_info()
    assert info["logical_cores"] == os.cpu_count()
    if hasattr(os, "sched_getaffinity"):
        assert info["usable_cores"] == len(os.sched_getaffinity(0))
    assert info["python"] == platform.python_version() == ".".join(map(str, sys.version_info[:3]))
    assert info["numpy"] == numpy.__version__
    assert info["torch"] == torch.__version__
    assert info["mujoco"] == mujoco.__version__
    assert info["os"] == platform.platform()
    assert len(info["gpus"]) == (torch.cuda.device_count() if torch.cuda.is_available() else 0)
    assert "gl" not in info


def test_cpu_model_is_the_first_model_name_of_proc_cpuinfo():
    try:
        with open("/proc/cpuinfo") as f:
            names = [line.split(":", 1)[1].strip() for line in f if line.startswith("model name")]
    except OSError:  # not Linux
        names = []
    expected = names[0] if names else (platform.processor() or platform.machine() or "unknown")
    assert machine_info()["cpu"] == expected


def test_recorded_machine_reads_the_load_average_at_start_and_at_end(monkeypatch):
    readings = iter([(1.0, 2.0, 3.0), (4.5, 5.0, 6.0)])
    monkeypatch.setattr(os, "getloadavg", lambda: next(readings))
    with recorded_machine() as info:
        assert info["loadavg_start"] == [1.0, 2.0, 3.0]
        assert "loadavg_end" not in info and "loadavg" not in info
    assert info["loadavg_end"] == [4.5, 5.0, 6.0]
    text = machine_markdown(info)
    assert "1-min load average 1.00 at start, 4.50 at end" in text


def test_recorded_machine_records_the_end_load_when_the_work_fails(monkeypatch):
    monkeypatch.setattr(os, "getloadavg", lambda: (0.25, 0.5, 0.75))
    with pytest.raises(ValueError), recorded_machine() as info:
        raise ValueError("benchmark failed")
    assert info["loadavg_end"] == [0.25, 0.5, 0.75]


def test_gpus_come_from_torch_cuda(monkeypatch):
    props = [SimpleNamespace(name="Fake GPU A", total_memory=80 * 2**30),
             SimpleNamespace(name="Fake GPU B", total_memory=24 * 2**30)]
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    monkeypatch.setattr(torch.cuda, "get_device_properties", lambda i: props[i])
    info = machine_info()
    assert info["gpus"] == [{"name": "Fake GPU A", "memory_gib": 80.0}, {"name": "Fake GPU B", "memory_gib": 24.0}]
    assert "Fake GPU A (80 GiB), Fake GPU B (24 GiB)" in machine_markdown(info)


def test_markdown_names_every_value_and_says_no_gpu_without_one(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    info = machine_info()
    text = machine_markdown(info)
    assert info["gpus"] == [] and "no GPU" in text
    for key in ("cpu", "os", "python", "numpy", "torch", "mujoco"):
        assert str(info[key]) in text
    assert f"{os.cpu_count()} logical cores" in text


def test_gl_renderer_is_read_from_a_gl_context_or_says_why_not(monkeypatch):
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.delenv("PYOPENGL_PLATFORM", raising=False)
    gl = gl_renderer()
    assert gl["mujoco_gl"] == os.environ.get("MUJOCO_GL")  # the backend rendering would use
    if gl["renderer"] is None:
        assert gl["unavailable"]
    else:
        from mujoco import gl_context
        from OpenGL import GL

        ctx = gl_context.GLContext(1, 1)
        ctx.make_current()
        try:
            assert gl["renderer"] == GL.glGetString(GL.GL_RENDERER).decode()
        finally:
            ctx.free()
        assert f"MUJOCO_GL={gl['mujoco_gl']} on {gl['renderer']}" in machine_markdown({**machine_info(), "gl": gl})


def test_gl_renderer_reports_a_missing_backend_instead_of_failing(monkeypatch):
    from hyperpolicy.utils import gl as gl_module

    def unavailable():
        raise gl_module.RenderUnavailable("no offscreen OpenGL backend")

    monkeypatch.setattr(gl_module, "ensure_gl_backend", unavailable)
    gl = machine_module.gl_renderer()
    assert gl["renderer"] is None and gl["unavailable"] == "no offscreen OpenGL backend"
    assert "no rendering (no offscreen OpenGL backend)" in machine_markdown({**machine_info(), "gl": gl})
