"""Shared fixtures: small synthetic datasets and a GL-availability probe."""

from __future__ import annotations

import contextlib
from pathlib import Path

import numpy as np
import pytest

from hyperpolicy import keys
from hyperpolicy.data.lerobot import DatasetWriter, Feature
from hyperpolicy.utils.gl import RenderUnavailable, ensure_gl_backend

with contextlib.suppress(RenderUnavailable):  # before anything imports mujoco: MuJoCo reads MUJOCO_GL once, at import
    ensure_gl_backend()


def gl_unavailable_reason() -> str | None:
    """Why rendering cannot run here, or None when an offscreen GL backend works."""
    from hyperpolicy.utils.gl import offscreen_gl_problem

    return offscreen_gl_problem()


_GL_REASON: list[str | None] = []


@pytest.fixture(scope="session")
def require_gl() -> None:
    if not _GL_REASON:
        _GL_REASON.append(gl_unavailable_reason())
    if _GL_REASON[0] is not None:
        pytest.skip(f"no offscreen OpenGL backend: {_GL_REASON[0]}")


SYN_LENGTHS = (5, 3, 7)
SYN_TASKS = ("push the red block", "open the drawer", "push the red block")
SYN_PARAPHRASES = {"push the red block": ["shove the red cube", "move the red block"], "open the drawer": []}


def synthetic_frames(length: int, episode: int, size: int = 16) -> dict[str, np.ndarray]:
    """Frames whose values encode (episode, frame) so tests can check where they came from."""
    t = np.arange(length, dtype=np.float32)
    img = np.zeros((length, size, size, 3), dtype=np.uint8)  # (T, H, W, C)
    img[:, 0, 0, 0] = episode * 10 + np.arange(length)  # marker pixel
    img[:, 1:, :, 1] = 40 + 20 * episode
    return {
        keys.image_key("front"): img,
        keys.OBS_STATE: np.stack([t, t + 1, t + 2, np.full(length, episode)], axis=1),  # (T, 4)
        keys.ACTION: np.stack([t, -t, np.full(length, episode), t * 0.5], axis=1).astype(np.float32),
    }


def synthetic_features(size: int = 16) -> dict[str, Feature]:
    return {
        keys.image_key("front"): Feature("image", (size, size, 3), ["height", "width", "channels"]),
        keys.OBS_STATE: Feature("float32", (4,), None),
        keys.ACTION: Feature("float32", (4,), None),
    }


def write_synthetic(root: Path, lengths=SYN_LENGTHS, tasks=SYN_TASKS, flush_each: bool = True) -> Path:
    writer = DatasetWriter.create(root, synthetic_features(), fps=10, robot_type="test")
    for e, (n, task) in enumerate(zip(lengths, tasks)):
        writer.add_episode(synthetic_frames(n, e), task, SYN_PARAPHRASES.get(task, []))
        if flush_each:
            writer.flush()
    writer.flush()
    return root


@pytest.fixture
def synthetic_dataset(tmp_path) -> Path:
    return write_synthetic(tmp_path / "syn")
