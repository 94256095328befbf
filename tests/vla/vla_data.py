"""A tiny Meta-World-like demonstration dataset written with the data layer (no simulator needed), tiny policy
sizes, random normaliser statistics and an Adam loop that overfits one batch, for the VLA policy, training and
evaluation tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from hyperpolicy import keys
from hyperpolicy.data.lerobot import DatasetWriter, Feature
from hyperpolicy.envs.manipulation.instructions import instruction, paraphrases

CAM = keys.image_key("corner")
TASKS = ("reach-v3", "button-press-topdown-v3")
SIZE = 16
TINY_COMMON = {"image_size": SIZE, "cnn_channels": (8, 16), "max_text_tokens": 16}
TINY = {
    "hypervla": {**TINY_COMMON, "hn_dim": 16, "hn_layers": 1, "hn_heads": 2, "hn_mlp": 32, "head_dim": 16,
                 "head_layers": 1, "head_heads": 2, "head_mlp": 32},
    "monolithic": {**TINY_COMMON, "d_model": 16, "layers": 1, "heads": 2, "mlp": 32},
    "base": {**TINY_COMMON, "head_dim": 16, "head_layers": 1, "head_heads": 2, "head_mlp": 32},
    "task_cnn": {**TINY_COMMON, "task_dim": 8, "hidden": 32},
}


def features(size: int = SIZE, action_dim: int = 4) -> dict[str, Feature]:
    return {CAM: Feature("image", (size, size, 3), ["height", "width", "channels"]),
            keys.OBS_STATE: Feature("float32", (4,), None),
            keys.ACTION: Feature("float32", (action_dim,), None)}


def episode(length: int, task: int, episode: int, size: int = SIZE, action_dim: int = 4) -> dict[str, np.ndarray]:
    """Frames whose actions depend on the task and the frame (learnable from the instruction and the state)."""
    rng = np.random.default_rng([task, episode])
    t = np.arange(length, dtype=np.float32) / length
    img = rng.integers(0, 255, (length, size, size, 3), dtype=np.uint8)  # (T, H, W, C)
    img[:, :4, :4, task] = 255
    state = np.stack([t, 1 - t, np.full(length, 0.1 * episode), np.full(length, task)], 1).astype(np.float32)
    sign = 1.0 if task == 0 else -1.0
    action = np.stack([sign * t, sign * (1 - t), t ** 2, np.full(length, sign)][:action_dim], 1).astype(np.float32)
    return {CAM: img, keys.OBS_STATE: state, keys.ACTION: action}


def write_dataset(root: Path, lengths=(12, 10), episodes_per_task: int = 2, size: int = SIZE, action_dim: int = 4,
                  tasks=TASKS, collection: dict | None = None) -> Path:
    """``episodes_per_task`` episodes of each task, recorded like ``demos collect`` (collection.json settings,
    ``hyperpolicy/env_name`` per episode)."""
    coll = {"suite": "metaworld", "camera": "corner", "image_size": size, "post_success_steps": 2,
            "max_episode_steps": 15, "attempts": {}} if collection is None else collection
    writer = DatasetWriter.create(root, features(size, action_dim), fps=80, robot_type="sawyer", collection=coll)
    e = 0
    for ti, task in enumerate(tasks):
        for k in range(episodes_per_task):
            writer.add_episode(episode(lengths[k % len(lengths)], ti, e, size, action_dim), instruction(task),
                               list(paraphrases(task)), extra={"hyperpolicy/env_name": task})
            e += 1
    writer.flush(coll)
    return root


def gl_unavailable_reason() -> str | None:
    """Why offscreen rendering cannot run here, or None when it can."""
    from hyperpolicy.utils.gl import offscreen_gl_problem

    return offscreen_gl_problem()


def set_random_stats(policy, seed=1):
    """Seeded random state and action statistics (4-d), as a dataset would set them."""
    g = torch.Generator().manual_seed(seed)
    policy.set_stats({
        keys.OBS_STATE: {"mean": torch.randn(4, generator=g), "std": torch.rand(4, generator=g) + 0.5},
        keys.ACTION: {"mean": torch.randn(4, generator=g) * 0.1, "std": torch.rand(4, generator=g) + 0.5},
    })


def overfit(policy, batch, steps: int, lr: float) -> tuple[float, float]:
    """``steps`` Adam steps (over ``policy.param_groups(lr)``) on one ``batch``: (the first step's loss, the loss
    after the last step)."""
    opt = torch.optim.Adam(policy.param_groups(lr=lr), lr=lr)
    first = None
    for _ in range(steps):
        loss, info = policy(batch)
        first = info["loss"] if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    return first, policy(batch)[1]["loss"]
