"""``hyperpolicy adapt``: a new robot, end to end: the universal HyperDistill student generates its specialist
(zero-shot), PPO fine-tunes it from the generated weights, and the result is written as a specialist file.

The generated base MLP (ReLU, per-limb first and last layers) is exactly a single-robot ``mlp`` policy over the
robot's zero-padded limbs: the first layer's weights of limb l go to columns ``l*S:(l+1)*S`` of the mlp's input
layer (zero for padded limbs and masked state entries), the last layer's to rows ``l*J:(l+1)*J``, and the
student's observation normaliser becomes the run's. So the PPO run starts from the specialist's very actions
(tested) and only its critic is new: ``critic_warmup_iters`` iterations train the critic alone first.

    OUT/zero_shot.npz       the generated specialist (``hyperpolicy export`` format)
    OUT/init.safetensors    its weights as the PPO run's ``init_weights``
    OUT/run/                the PPO fine-tuning run (resumable)
    OUT/specialist.npz      the fine-tuned specialist, same format (runs with numpy alone)
    OUT/adapt.json          returns before and after, and the learning curve
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hyperpolicy.distill.export import ExportError, generate_specialist
from hyperpolicy.rl.config import PPO_PRESETS, PPOConfig, TrainConfig
from hyperpolicy.runs import Run
from hyperpolicy.utils.config import check_field_types, config_from_dict
from hyperpolicy.utils.io import atomic_path, atomic_write_json

Log = Callable[[str], None]


@dataclass(frozen=True)
class AdaptConfig:
    """Fine-tuning a generated specialist on its robot with PPO."""

    steps: int = 100_000
    """PPO environment steps of the fine-tuning."""
    seed: int = 0
    """Seed of the PPO run."""
    critic_warmup_iters: int = 5
    """First PPO iterations that train the fresh critic only (the generated actor is kept)."""
    lr: float = 3e-4
    """Adam learning rate of the fine-tuning."""
    eval_every: int = 5
    """Iterations between deterministic evaluations (the learning curve); 0: off."""
    episodes: int = 3
    """Deterministic episodes of the zero-shot and final evaluations."""

    def __post_init__(self):
        check_field_types(self)  # a string where a number belongs is named, not compared with '<='
        for f in ("steps", "episodes"):
            if not isinstance(getattr(self, f), int) or getattr(self, f) <= 0:
                raise ValueError(f"AdaptConfig.{f} must be a positive integer, got {getattr(self, f)!r}")
        if self.critic_warmup_iters < 0 or self.eval_every < 0:
            raise ValueError("AdaptConfig.critic_warmup_iters and eval_every must be >= 0")
        if not (np.isfinite(self.lr) and self.lr > 0):
            raise ValueError(f"AdaptConfig.lr must be a positive number, got {self.lr!r}")


def scratch_config(robot: str, steps: int, seed: int, eval_every: int = 5, task: str = "flat",
                   task_overrides: dict | None = None, **policy_overrides: Any) -> TrainConfig:
    """The single-robot mlp PPO run of an expert (``experts train``): the from-scratch baseline of ``adapt``."""
    from hyperpolicy.policies import ppo_overrides

    ppo = {**PPO_PRESETS["cpu"](task).__dict__, **ppo_overrides("mlp", "cpu"), "total_steps": steps,
           "num_workers": 0, "eval_every": eval_every}
    return TrainConfig(policy="mlp", task=task, robots=(str(robot),), seed=seed, preset="cpu",
                       policy_overrides=dict(policy_overrides), task_overrides=dict(task_overrides or {}),
                       ppo=config_from_dict(PPOConfig, ppo))


def mlp_tensors(arrays: dict[str, np.ndarray], L: int, S: int, J: int) -> dict[str, torch.Tensor]:
    """A specialist's base MLP as the actor tensors of an ``mlp`` policy over ``L`` padded limbs."""
    n = arrays["in_weight"].shape[0]
    hidden = arrays["in_weight"].shape[1]
    w_in = np.zeros((hidden, L, S), np.float32)
    w_in[:, :n] = (arrays["in_weight"] * arrays["state_mask"][:, None, :]).transpose(1, 0, 2)  # (H1, n, S)
    t = {"actor.net.0.weight": w_in.reshape(hidden, L * S), "actor.net.0.bias": arrays["in_bias"]}
    k = 0
    while f"h{k}_weight" in arrays:
        t[f"actor.net.{2 * (k + 1)}.weight"] = arrays[f"h{k}_weight"]
        t[f"actor.net.{2 * (k + 1)}.bias"] = arrays[f"h{k}_bias"]
        k += 1
    h_last = arrays["out_weight"].shape[2]
    w_out = np.zeros((L, J, h_last), np.float32)
    w_out[:n] = arrays["out_weight"]
    b_out = np.zeros((L, J), np.float32)
    b_out[:n] = arrays["out_bias"]
    t[f"actor.net.{2 * (k + 1)}.weight"] = w_out.reshape(L * J, h_last)
    t[f"actor.net.{2 * (k + 1)}.bias"] = b_out.reshape(-1)
    return {key: torch.as_tensor(np.ascontiguousarray(v, np.float32)) for key, v in t.items()}


def specialist_arrays(policy, obs_norm, template: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The inverse of :func:`mlp_tensors`: a fine-tuned mlp actor (and its normaliser) back in the specialist
    format of ``template`` (the generated specialist: joint maps, control ranges)."""
    sd = {k: v.detach().numpy().astype(np.float32) for k, v in policy.state_dict().items()}
    n, hidden, S = template["in_weight"].shape
    J = template["out_weight"].shape[1]
    linear = sorted({int(k.split(".")[2]) for k in sd if k.startswith("actor.net.")})
    out = dict(template)
    out["in_weight"] = sd["actor.net.0.weight"].reshape(hidden, -1, S)[:, :n].transpose(1, 0, 2).copy()
    out["in_bias"] = sd["actor.net.0.bias"]
    for k, idx in enumerate(linear[1:-1]):
        out[f"h{k}_weight"], out[f"h{k}_bias"] = sd[f"actor.net.{idx}.weight"], sd[f"actor.net.{idx}.bias"]
    last = linear[-1]
    out["out_weight"] = sd[f"actor.net.{last}.weight"].reshape(-1, J, sd[f"actor.net.{last}.weight"].shape[1])[:n]
    out["out_bias"] = sd[f"actor.net.{last}.bias"].reshape(-1, J)[:n]
    if obs_norm is not None:
        out["obs_mean"] = obs_norm.mean[:n].astype(np.float64)
        out["obs_std"] = np.sqrt(obs_norm.var[:n] + obs_norm.eps).astype(np.float64)
    return out


def _write_npz(path: Path, arrays: dict[str, np.ndarray], meta: dict) -> None:
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez(f, meta=np.array(json.dumps(meta)), **arrays)


def adapt(run: Run, robot: str | Path, out: str | Path, cfg: AdaptConfig, log: Log = print) -> dict[str, Any]:
    """Generate ``robot``'s specialist from the universal student ``run``, fine-tune it with PPO into ``out``,
    write both specialists and ``adapt.json``; returns the summary. Rerunning continues the PPO run."""
    from safetensors.torch import save_file

    from hyperpolicy.envs.locomotion.env import load_robot
    from hyperpolicy.rl.evaluate import evaluate_policy, load_run
    from hyperpolicy.rl.ppo import train_or_resume
    from hyperpolicy.runtime import Specialist

    out, robot = Path(out), str(robot)
    net_cfg = run.policy.config
    if getattr(net_cfg, "heightmap_dim", 0):
        raise ExportError(f"{run.path}: adapt fine-tunes flat-terrain specialists only (this student reads a "
                          f"height map)")
    arrays, meta = generate_specialist(run, robot)  # ExportError for students that generate nothing
    L, S, J = net_cfg.max_limbs, net_cfg.state_dim, net_cfg.max_joints
    out.mkdir(parents=True, exist_ok=True)
    _write_npz(out / "zero_shot.npz", arrays, meta)
    tensors = mlp_tensors(arrays, L, S, J)
    if run.obs_norm is not None:
        tensors.update({k: torch.as_tensor(np.asarray(v, np.float64))
                        for k, v in run.obs_norm.to_tensors("obs/").items()})
    with atomic_path(out / "init.safetensors", suffix=".safetensors") as tmp:
        save_file(tensors, str(tmp))
    base = scratch_config(robot, cfg.steps, cfg.seed, cfg.eval_every, run.task, run.task_overrides,
                          hidden=tuple(meta["hidden"]), activation="relu")
    tcfg = TrainConfig(**{**base.__dict__, "init_weights": str((out / "init.safetensors").resolve()),
                          "ppo": config_from_dict(PPOConfig, {**base.ppo.__dict__, "lr": cfg.lr,
                                                                 "critic_warmup_iters": cfg.critic_warmup_iters})})
    zero = _spec_return(Specialist(arrays, meta), robot, run, cfg.episodes)
    log(f"[adapt] {Path(robot).stem}: zero-shot specialist return {zero:.1f}; fine-tuning {cfg.steps:,} PPO steps")
    train_or_resume(tcfg, out / "run", log=log)
    tuned = load_run(out / "run")
    final = evaluate_policy(tuned, [robot], episodes=cfg.episodes, deterministic=True)["mean_return"]
    new = specialist_arrays(tuned.policy, tuned.obs_norm, arrays)
    _write_npz(out / "specialist.npz", new, {**meta, "fine_tuned": {"steps": cfg.steps, "seed": cfg.seed}})
    spec_final = _spec_return(Specialist.load(out / "specialist.npz"), robot, run, cfg.episodes)
    curve = [(r["global_step"], r["eval_mean_return"]) for r in tuned.dir.read_metrics() if "eval_mean_return" in r]
    summary = {"robot": Path(robot).stem, "universal": str(run.path), "zero_shot_return": zero,
               "final_return": final, "specialist_file_return": spec_final, "steps": cfg.steps, "seed": cfg.seed,
               "curve": [[0, zero], *curve], "num_limbs": load_robot(robot).num_limbs}
    atomic_write_json(out / "adapt.json", summary)
    log(f"[adapt] {Path(robot).stem}: {zero:.1f} zero-shot -> {final:.1f} after {cfg.steps:,} steps; wrote "
        f"{out / 'specialist.npz'}")
    return summary


def _spec_return(spec, robot: str, run: Run, episodes: int) -> float:
    from hyperpolicy.keys import OBS_PROPRIO
    from hyperpolicy.runs import run_episodes

    def act(obs, assign):
        a = np.zeros_like(obs["action_mask"], dtype=np.float32)
        for k in range(len(assign)):
            a[k, : spec.n * spec.J] = spec.forward(obs[OBS_PROPRIO][k, : spec.n]).reshape(-1)
        return a * obs["action_mask"]

    return run_episodes(act, [robot], run.task, run.task_overrides, episodes)["mean_return"]


def steps_to_reach(curve: list[list[float]], target: float) -> int | None:
    """The first env step count of ``curve`` ([(step, return)]) whose return is at least ``target``."""
    for step, ret in curve:
        if ret is not None and ret >= target:
            return int(step)
    return None
