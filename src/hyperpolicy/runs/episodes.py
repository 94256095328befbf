"""Episodes of any controller on a set of robots, all at once: :func:`run_episodes`."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from hyperpolicy.envs.locomotion.batched import BatchedLocomotionEnv
from hyperpolicy.morphology.features import ContextBounds
from hyperpolicy.utils.io import torch_threads

Actor = Callable[[dict[str, np.ndarray], np.ndarray], np.ndarray]


def run_episodes(act: Actor, robots: list, task: str, task_overrides: dict, episodes: int = 1, seed: int = 12345,
                 num_workers: int | None = None, context_bounds: ContextBounds | None = None,
                 names: list[str] | None = None) -> dict[str, Any]:
    """Run ``episodes`` episodes of every robot at once (env slot -> fixed robot) with
    ``act(obs, assign) -> actions (N, A)``; ``assign[k]`` is the robot index of env slot k.

    Returns {"per_robot": {name: {"return", "return_std", "length"}}, "mean_return", "mean_length",
    "episodes_per_robot"}; the first episode of every slot counts."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if not robots:
        raise ValueError("run_episodes: no robots given")
    assign = np.array([r for r in range(len(robots)) for _ in range(episodes)])
    env = BatchedLocomotionEnv(robots, num_envs=len(assign), task=task, config=task_overrides,
                               num_workers=num_workers, fixed_robots=list(assign), context_bounds=context_bounds)
    try:
        names = names or env.robot_names
        obs, _ = env.reset(seed=seed)
        returns = np.full(len(assign), np.nan)
        lengths = np.zeros(len(assign), np.int64)
        with torch_threads(1):  # leave the cores to the env workers
            while np.isnan(returns).any():
                obs, _, _, _, info = env.step(act(obs, assign))
                first = info["done"] & np.isnan(returns)
                returns[first] = info["episode_return"][first]
                lengths[first] = info["episode_length"][first]
    finally:
        env.close()
    per_robot = {}
    for r, name in enumerate(names):
        sel = assign == r
        per_robot[name] = {"return": float(returns[sel].mean()), "return_std": float(returns[sel].std()),
                           "length": float(lengths[sel].mean())}
    return {"per_robot": per_robot, "mean_return": float(np.mean([v["return"] for v in per_robot.values()])),
            "mean_length": float(np.mean([v["length"] for v in per_robot.values()])), "episodes_per_robot": episodes}


def zero_action(obs: dict[str, np.ndarray], assign: np.ndarray) -> np.ndarray:
    """The no-torque reference controller: every action slot 0."""
    return np.zeros_like(obs["action_mask"], dtype=np.float32)
