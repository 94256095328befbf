"""Offscreen OpenGL selection for MuJoCo rendering.

MuJoCo picks its GL backend from ``MUJOCO_GL`` when ``mujoco`` is first imported with rendering, so
call :func:`ensure_gl_backend` before creating a ``mujoco.Renderer``. When the variable is unset we
probe EGL first (fast, headless), then OSMesa (software). Without either, rendering raises
:class:`RenderUnavailable` with the reason.
"""

from __future__ import annotations

import ctypes.util
import os


class RenderUnavailable(RuntimeError):
    """No offscreen OpenGL backend could be found."""


def _has_lib(name: str) -> bool:
    return ctypes.util.find_library(name) is not None


def _bind_gl_context(backend: str) -> None:
    """Make ``mujoco.Renderer`` use ``backend``'s GL context.

    ``import mujoco`` binds ``mujoco.gl_context.GLContext`` from ``MUJOCO_GL`` once; when mujoco was
    imported before the variable was set (the usual case: the morphology code imports it), the
    Renderer would try GLFW (needs a display) and fail. Rebind it as MuJoCo would have.
    """
    import importlib
    import sys

    if "mujoco" not in sys.modules:
        return  # mujoco will read MUJOCO_GL itself when imported
    module = {"egl": "mujoco.egl", "osmesa": "mujoco.osmesa"}.get(backend)
    if module is None:
        return
    from mujoco import gl_context

    try:
        cls = importlib.import_module(module).GLContext
    except Exception as e:  # missing libEGL / libOSMesa, or PyOpenGL already bound to another platform
        raise RenderUnavailable(f"MUJOCO_GL={backend}: cannot load its GL context ({type(e).__name__}: {e})") from e
    if gl_context.GLContext is not cls:
        gl_context.GLContext = cls


def ensure_gl_backend() -> str:
    """Set ``MUJOCO_GL`` (and ``PYOPENGL_PLATFORM``) if unset, bind MuJoCo's renderer to it, and
    return the backend in use."""
    backend = os.environ.get("MUJOCO_GL")
    if not backend:
        if _has_lib("EGL"):
            backend = "egl"
        elif _has_lib("OSMesa"):
            backend = "osmesa"
        else:
            raise RenderUnavailable(
                "no offscreen OpenGL backend: install libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1 "
                "(EGL) or libosmesa6 (OSMesa), or set MUJOCO_GL"
            )
        os.environ["MUJOCO_GL"] = backend
    if backend in ("egl", "osmesa"):
        os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    _bind_gl_context(backend)
    return backend


def fast_render_settings(model) -> None:
    """Turn off shadows, MSAA and reflections on a compiled ``mujoco.MjModel`` (1-2 ms per frame
    instead of 20-70 ms on llvmpipe)."""
    model.vis.quality.shadowsize = 0
    model.vis.quality.offsamples = 0
    model.mat_reflectance[:] = 0.0
    model.light_castshadow[:] = 0


_MAX_OFFSCREEN: int | None = None


def max_offscreen_size() -> int:
    """The largest offscreen image side (pixels) the GL backend can render: the smaller of
    ``GL_MAX_RENDERBUFFER_SIZE`` and ``GL_MAX_VIEWPORT_DIMS``, which bound the framebuffer that
    ``mujoco.Renderer`` allocates (a larger side fails with "Offscreen framebuffer is not complete").
    Queried once from a 1x1 context; call after :func:`ensure_gl_backend`."""
    global _MAX_OFFSCREEN
    if _MAX_OFFSCREEN is None:
        from mujoco import gl_context

        try:
            ctx = gl_context.GLContext(1, 1)
            ctx.make_current()
            try:
                from OpenGL import GL

                sizes = [int(GL.glGetIntegerv(GL.GL_MAX_RENDERBUFFER_SIZE))]
                sizes += [int(v) for v in GL.glGetIntegerv(GL.GL_MAX_VIEWPORT_DIMS)]
            finally:
                ctx.free()
        except Exception as e:  # no display, broken driver
            raise RenderUnavailable(f"cannot open an offscreen GL context ({type(e).__name__}: {e})") from e
        _MAX_OFFSCREEN = min(sizes)
    return _MAX_OFFSCREEN


def check_image_size(width: int, height: int, names: tuple[str, str] = ("width", "height")) -> None:
    """Raise ValueError naming the offending option unless both sides are in [1, max_offscreen_size()]."""
    for name, v in zip(names, (width, height)):
        if isinstance(v, bool) or not hasattr(v, "__index__") or v < 1:
            raise ValueError(f"{name} must be a positive number of pixels, got {v!r}")
    limit = max_offscreen_size()
    for name, v in zip(names, (width, height)):
        if v > limit:
            raise ValueError(f"{name} {v} exceeds the offscreen GL limit of {limit} pixels on this machine")


def offscreen_gl_problem() -> str | None:
    """Why offscreen rendering cannot run here (no backend, or the backend's context fails on a tiny render),
    or None when it works. Tests use it to skip rendering with the reason."""
    try:
        ensure_gl_backend()
        import mujoco

        model = mujoco.MjModel.from_xml_string("<mujoco><worldbody/></mujoco>")
        with mujoco.Renderer(model, 8, 8) as r:
            r.render()
    except RenderUnavailable as e:
        return str(e)
    except Exception as e:  # GL libraries present but context creation fails
        return f"offscreen GL context failed with MUJOCO_GL={os.environ.get('MUJOCO_GL')}: {e}"
    return None
