"""Load a trained run and evaluate it per robot.

``load_run(RUN)`` rebuilds the policy from ``RUN/config.json`` and the last checkpoint (never from
flags) together with its frozen observation normaliser; ``evaluate_policy`` runs ``episodes``
episodes of every robot at once in one batched env (env slot -> fixed robot) and reports per-robot
and mean return and episode length.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hyperpolicy.envs.locomotion.batched import BatchedLocomotionEnv
from hyperpolicy.envs.locomotion.env import load_robot
from hyperpolicy.envs.normalizer import RunningNormalizer
from hyperpolicy.keys import OBS_PROPRIO, OBS_STATE_MASK
from hyperpolicy.morphology.features import ContextBounds
from hyperpolicy.policies import build_policy
from hyperpolicy.policies.base import ActorCritic, from_dict
from hyperpolicy.rl.checkpoint import CheckpointError, load_checkpoint, load_model_weights
from hyperpolicy.rl.config import TrainConfig
from hyperpolicy.utils.io import torch_threads


@dataclass
class LoadedRun:
    config: TrainConfig
    policy: ActorCritic
    obs_norm: RunningNormalizer | None
    bounds: ContextBounds
    path: Path
    iteration: int

    def normalize(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        if self.obs_norm is None:
            return obs
        return {**obs, OBS_PROPRIO: self.obs_norm.normalize(obs[OBS_PROPRIO], obs[OBS_STATE_MASK]).astype(np.float32)}


def load_run(run: str | Path, checkpoint: str | None = None) -> LoadedRun:
    """The run's policy from its last checkpoint, or from ``RUN/checkpoints/<checkpoint>``."""
    run = Path(run)
    cfg_path = run / "config.json"
    if not cfg_path.exists():
        raise CheckpointError(f"{cfg_path}: not a training run (no config.json)")
    raw = json.loads(cfg_path.read_text())
    policy_cfg_dict = raw.pop("policy_config", None)
    cfg = TrainConfig.from_dict(raw)
    if policy_cfg_dict is None:
        raise CheckpointError(f"{cfg_path}: missing 'policy_config'")
    from hyperpolicy.policies import POLICIES

    pcfg_dict = {k: tuple(v) if isinstance(v, list) else v for k, v in policy_cfg_dict.items()}
    policy = build_policy(cfg.policy, from_dict(POLICIES[cfg.policy].config_cls, pcfg_dict))
    ckpt = load_checkpoint(run if checkpoint is None else run / "checkpoints" / checkpoint)
    load_model_weights(policy, ckpt["model"], str(ckpt["path"]))
    policy.eval()
    norm = None
    if cfg.ppo.normalize_obs:
        norm = RunningNormalizer(tuple(ckpt["extra"]["obs/mean"].shape), clip=10.0)
        norm.load_state_dict({k[4:]: v.numpy() for k, v in ckpt["extra"].items() if k.startswith("obs/")})
    bounds = ContextBounds.load(run / "context_bounds.json")
    return LoadedRun(cfg, policy, norm, bounds, run, int(ckpt["state"]["iteration"]))


def run_episodes(act, robots: list, task: str, task_overrides: dict, episodes: int = 1, seed: int = 12345,
                 num_workers: int | None = None, context_bounds: ContextBounds | None = None,
                 names: list[str] | None = None) -> dict[str, Any]:
    """Run ``episodes`` episodes of every robot at once (env slot -> fixed robot) with
    ``act(obs, assign) -> actions (N, A)``; ``assign[k]`` is the robot index of env slot k.

    Returns {"per_robot": {name: {"return", "return_std", "length"}}, "mean_return", "mean_length",
    "episodes_per_robot"}; the first episode of every slot counts."""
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


@torch.no_grad()
def evaluate_policy(run: LoadedRun, robots: list, episodes: int = 1, deterministic: bool = True,
                    task: str | None = None, task_overrides: dict | None = None, seed: int = 12345,
                    names: list[str] | None = None) -> dict[str, Any]:
    """Returns {"per_robot": {name: {"return", "return_std", "length"}}, "mean_return", "mean_length"}."""
    cfg = run.config
    gen = torch.Generator().manual_seed(seed)

    def act(obs, assign):
        o = {k: torch.from_numpy(v) for k, v in run.normalize(obs).items()}
        return run.policy.act(o, deterministic=deterministic, generator=gen)[0].numpy()

    res = run_episodes(act, robots, task or cfg.task, {**cfg.task_overrides, **(task_overrides or {})}, episodes,
                       seed, cfg.ppo.num_workers, run.bounds, names)
    return {**res, "deterministic": deterministic, "iteration": run.iteration}


def pack_run(run: str | Path, out: str | Path, command: str | None = None) -> Path:
    """A weights-only copy of a trained run, small enough to ship: ``config.json``, ``context_bounds.json``,
    the last checkpoint without optimizer state (``load_run`` works on it; ``--resume`` does not), and
    ``training_summary.json`` (iterations, steps, first/last training return, the producing command, the
    training robots' morphology hashes). Written atomically."""
    import shutil

    from hyperpolicy.morphology.design.robotset import morphology_hash
    from hyperpolicy.rl.checkpoint import save_checkpoint
    from hyperpolicy.utils.io import atomic_dir

    run, out = Path(run), Path(out)
    loaded = load_run(run)
    ckpt = load_checkpoint(run)
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines() if line.strip()]
    if not rows:
        raise CheckpointError(f"{run / 'metrics.jsonl'}: empty training log")
    summary = {"source_run": str(run), "command": command, "policy": loaded.config.policy, "task": loaded.config.task,
               "iterations": rows[-1]["iteration"], "global_steps": rows[-1]["global_step"],
               "first_mean_return": rows[0].get("mean_return"), "last_mean_return": rows[-1].get("mean_return"),
               "best_mean_return": max((r.get("mean_return") or float("-inf")) for r in rows),
               "steps_per_s": float(np.mean([r["steps_per_s"] for r in rows])),
               "robots": {Path(f).stem: morphology_hash(load_robot(f)) for f in loaded.config.robots
                          if Path(f).exists()}}
    with atomic_dir(out) as tmp:
        shutil.copyfile(run / "config.json", tmp / "config.json")
        shutil.copyfile(run / "context_bounds.json", tmp / "context_bounds.json")
        save_checkpoint(tmp, ckpt["path"].name, loaded.policy, None, ckpt["extra"], ckpt["state"], keep=1)
        (tmp / "training_summary.json").write_text(json.dumps(summary, indent=2))
        (tmp / "metrics.jsonl").write_text((run / "metrics.jsonl").read_text())
    return out
