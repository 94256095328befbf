"""What a report says about the machine it ran on, read from the machine itself.

Every benchmark report records the CPU model, the logical and usable cores, the GPUs torch sees, the
load average when the work started and when it ended (the machine may be shared), the OS and the
Python, numpy, torch and MuJoCo versions -- and, for reports that render, the OpenGL renderer that
an offscreen MuJoCo context actually gets. Nothing here is written down by hand::

    with recorded_machine() as machine:  # load average read here ...
        results = run_the_benchmark()
    # ... and here
    payload["machine"] = machine
    lines.append(f"Machine: {machine_markdown(machine)}.")

or ``machine = start_machine_record()`` ... ``end_machine_record(machine)`` where a block does not fit.
"""

from __future__ import annotations

import contextlib
import os
import platform
from collections.abc import Iterator
from pathlib import Path
from typing import Any


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo`` on Linux, else :func:`platform.processor`)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def usable_cores() -> int:
    """Cores this process may run on (its CPU affinity; ``os.cpu_count()`` where that is unknown)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def loadavg() -> list[float] | None:
    """The 1, 5 and 15 minute load averages, or None where the OS has none."""
    try:
        return [round(float(x), 2) for x in os.getloadavg()]
    except (AttributeError, OSError):
        return None


def _module_version(name: str) -> str | None:
    try:
        module = __import__(name)
    except ImportError:
        return None
    return str(module.__version__)


def gpu_info() -> list[dict[str, Any]]:
    """The CUDA devices torch sees: name and memory (GiB). Empty without torch or without a GPU."""
    try:
        import torch
    except ImportError:
        return []
    if not torch.cuda.is_available():
        return []
    gpus = []
    for i in range(torch.cuda.device_count()):
        props = torch.cuda.get_device_properties(i)
        gpus.append({"name": str(props.name), "memory_gib": round(props.total_memory / 2**30, 1)})
    return gpus


def gl_renderer() -> dict[str, Any]:
    """The OpenGL backend MuJoCo renders with and the renderer a context on it reports.

    Picks the backend as rendering would (:func:`hyperpolicy.utils.gl.ensure_gl_backend`), opens a
    1x1 MuJoCo GL context and reads ``GL_RENDERER``, ``GL_VENDOR`` and ``GL_VERSION`` from it. Where no
    context can be made, ``renderer`` is None and ``unavailable`` says why.
    """
    from hyperpolicy.utils.gl import RenderUnavailable, ensure_gl_backend

    try:
        backend = ensure_gl_backend()
    except RenderUnavailable as e:
        return {"mujoco_gl": os.environ.get("MUJOCO_GL"), "renderer": None, "unavailable": str(e)}
    try:
        from mujoco import gl_context
        from OpenGL import GL

        ctx = gl_context.GLContext(1, 1)
        try:
            ctx.make_current()
            strings = {k: GL.glGetString(getattr(GL, f"GL_{k.upper()}")) for k in ("renderer", "vendor", "version")}
        finally:
            ctx.free()
    except Exception as e:  # no display for GLFW, a broken driver, PyOpenGL missing: report, do not fail
        return {"mujoco_gl": backend, "renderer": None, "unavailable": f"{type(e).__name__}: {e}"}
    if strings["renderer"] is None:
        return {"mujoco_gl": backend, "renderer": None, "unavailable": "glGetString(GL_RENDERER) returned NULL"}
    return {"mujoco_gl": backend, **{k: v.decode() if isinstance(v, bytes) else str(v) for k, v in strings.items()}}


def machine_info(*, renderer: bool = False) -> dict[str, Any]:
    """A snapshot of this machine (JSON-ready). ``renderer=True`` adds :func:`gl_renderer` as ``gl``.

    ``loadavg`` is the load average now; :func:`recorded_machine` (or :func:`start_machine_record` and
    :func:`end_machine_record`) record ``loadavg_start`` and ``loadavg_end`` around a piece of work
    instead. ``renderer=True`` sets ``MUJOCO_GL`` as rendering would, when it is unset.
    """
    info: dict[str, Any] = {
        "cpu": cpu_model(),
        "logical_cores": os.cpu_count(),
        "usable_cores": usable_cores(),
        "gpus": gpu_info(),
        "loadavg": loadavg(),
        "os": platform.platform(),
        "python": platform.python_version(),
        "numpy": _module_version("numpy"),
        "torch": _module_version("torch"),
        "mujoco": _module_version("mujoco"),
    }
    if renderer:
        info["gl"] = gl_renderer()
    return info


def start_machine_record(*, renderer: bool = False) -> dict[str, Any]:
    """:func:`machine_info` with ``loadavg_start`` (the load average now) instead of ``loadavg``."""
    info = machine_info(renderer=renderer)
    info["loadavg_start"] = info.pop("loadavg")
    return info


def end_machine_record(info: dict[str, Any]) -> dict[str, Any]:
    """Add ``loadavg_end`` (the load average now) to a :func:`start_machine_record` dict and return it."""
    info["loadavg_end"] = loadavg()
    return info


@contextlib.contextmanager
def recorded_machine(*, renderer: bool = False) -> Iterator[dict[str, Any]]:
    """Yield :func:`start_machine_record`; ``loadavg_end`` is added when the block ends (also when it
    raises)."""
    info = start_machine_record(renderer=renderer)
    try:
        yield info
    finally:
        end_machine_record(info)


def _load(values: list[float] | None) -> str:
    return "unknown" if values is None else f"{values[0]:.2f}"


def machine_markdown(info: dict[str, Any]) -> str:
    """One sentence for a report: CPU, cores, GPUs, load average at start and end, versions, renderer."""
    gpus = info.get("gpus") or []
    gpu = ", ".join(f"{g['name']} ({g['memory_gib']:g} GiB)" for g in gpus) if gpus else "no GPU"
    cores = f"{info['logical_cores']} logical cores, {info['usable_cores']} usable"
    parts = [f"{info['cpu']} ({cores}), {gpu}"]
    if "loadavg_start" in info or "loadavg_end" in info:
        parts.append(
            f"1-min load average {_load(info.get('loadavg_start'))} at start, {_load(info.get('loadavg_end'))} at end"
        )
    elif "loadavg" in info:
        parts.append(f"1-min load average {_load(info['loadavg'])}")
    parts.append(
        f"{info['os']}, Python {info['python']}, numpy {info['numpy']}, torch {info['torch']}, MuJoCo {info['mujoco']}"
    )
    gl = info.get("gl")
    if gl is not None:
        if gl.get("renderer"):
            parts.append(f"rendering MUJOCO_GL={gl['mujoco_gl']} on {gl['renderer']}")
        else:
            parts.append(f"no rendering ({gl.get('unavailable')})")
    return "; ".join(parts)
