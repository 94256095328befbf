"""Returns of a distilled student in simulation, one deterministic episode per robot by default.

A HyperDistill student is evaluated the way it is deployed: the hypernetwork is called once per robot
(:func:`hyperpolicy.distill.export.generate_specialist`) and only the generated base MLP runs, in
numpy (:class:`hyperpolicy.runtime.Specialist`). Other students run their torch forward pass on the
student inputs (teacher-normalised state + absolute-position context).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from hyperpolicy.distill.students import robot_table
from hyperpolicy.envs.locomotion.batched import BatchedLocomotionEnv
from hyperpolicy.envs.locomotion.env import load_robot
from hyperpolicy.envs.locomotion.keys import OBS_CONTEXT, OBS_HEIGHTMAP, OBS_PROPRIO, OBS_STATE_MASK
from hyperpolicy.policies.hyperdistill import OBS_PARENT, HyperDistillNet
from hyperpolicy.utils.io import torch_threads


def run_episodes(act, robots: list, task: str, task_overrides: dict, episodes: int = 1, seed: int = 12345,
                 num_workers: int | None = None, context_bounds=None) -> dict[str, Any]:
    """Run ``episodes`` episodes of every robot with ``act(obs, assign) -> actions (N, A)``."""
    assign = np.array([r for r in range(len(robots)) for _ in range(episodes)])
    env = BatchedLocomotionEnv(robots, num_envs=len(assign), task=task, config=task_overrides,
                               num_workers=num_workers, fixed_robots=list(assign), context_bounds=context_bounds)
    try:
        names = env.robot_names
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
    per_robot = {name: {"return": float(returns[assign == r].mean()), "length": float(lengths[assign == r].mean())}
                 for r, name in enumerate(names)}
    return {"per_robot": per_robot, "mean_return": float(np.mean([v["return"] for v in per_robot.values()])),
            "mean_length": float(np.mean([v["length"] for v in per_robot.values()])), "episodes_per_robot": episodes}


@torch.no_grad()
def evaluate_student(run, robots: list[str | Path], episodes: int = 1, seed: int = 12345,
                     use_runtime: bool = True) -> dict[str, Any]:
    """Deterministic returns of a :class:`~hyperpolicy.distill.train.StudentRun` on ``robots``."""
    student = run.student
    was_training = student.training
    student.eval()
    try:
        cfg = student.config
        L, J = cfg.max_limbs, cfg.max_joints
        if use_runtime and isinstance(student.actor, HyperDistillNet):
            from hyperpolicy.distill.export import generate_specialist
            from hyperpolicy.runtime import Specialist

            specs = [Specialist(*generate_specialist(run, r)) for r in robots]

            def act(obs, assign):
                out = np.zeros((len(assign), L * J), np.float32)
                for k, r in enumerate(assign):
                    sp = specs[r]
                    hm = obs[OBS_HEIGHTMAP][k] if OBS_HEIGHTMAP in obs else None
                    a = sp.forward(obs[OBS_PROPRIO][k, : sp.n], hm)  # (n, J)
                    out[k, : sp.n * J] = a.reshape(-1)
                return out * obs["action_mask"]
        else:
            table = robot_table([load_robot(r) for r in robots], run.bounds, L, J, list(robots))

            def act(obs, assign):
                o = dict(obs)
                if run.norm is not None:
                    o[OBS_PROPRIO] = run.norm.normalize(obs[OBS_PROPRIO], obs[OBS_STATE_MASK]).astype(np.float32)
                o[OBS_CONTEXT] = table.context[assign]
                o[OBS_PARENT] = table.parent[assign]
                t = {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in o.items()}
                return student.action_mean(t).numpy()

        return run_episodes(act, [str(r) for r in robots], run.task, run.task_overrides, episodes, seed)
    finally:
        student.train(was_training)
