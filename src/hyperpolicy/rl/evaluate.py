"""Load a PPO run as a :class:`~hyperpolicy.runs.Run` and evaluate it per robot.

``load_run(RUN)`` rebuilds the policy from ``RUN/config.json`` and the last checkpoint (never from
flags) together with its frozen observation normaliser; ``from_pretrained(RUN)`` is its policy alone
(LeRobot's ``from_pretrained``, as the VLA policies have it); ``evaluate_policy`` runs ``episodes``
episodes of every robot at once in one batched env (env slot -> fixed robot) and reports per-robot
and mean return and episode length.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hyperpolicy.envs.locomotion.env import load_robot
from hyperpolicy.envs.locomotion.tasks import LocomotionConfig, make_task_config
from hyperpolicy.envs.normalizer import RunningNormalizer
from hyperpolicy.morphology.design.robotset import morphology_hash, write_robot_set
from hyperpolicy.morphology.features import ContextBounds
from hyperpolicy.policies import ActorCritic, policy_class
from hyperpolicy.rl.config import TrainConfig
from hyperpolicy.runs import CheckpointError, Run, RunDir, load_checkpoint, load_model_weights, run_episodes
from hyperpolicy.runs.checkpoint import save_checkpoint
from hyperpolicy.utils.config import config_from_dict
from hyperpolicy.utils.io import atomic_dir, atomic_write_json, atomic_write_text

KIND = "ppo"


def ppo_run(cfg: TrainConfig, policy, obs_norm: RunningNormalizer | None, bounds: ContextBounds, path: Path,
            iteration: int) -> Run:
    """A :class:`Run` of a PPO policy (also used for the in-training evaluation)."""
    return Run(KIND, cfg, policy, obs_norm, bounds, cfg.task, dict(cfg.task_overrides), Path(path), iteration,
               "iteration")


def load_train_config(run: str | Path | RunDir) -> tuple[TrainConfig, dict | None]:
    """The run's :class:`TrainConfig` (robot paths resolved against the run directory, see
    :meth:`RunDir.resolve_path`) and its stored ``policy_config`` dict (None when absent)."""
    rd = run if isinstance(run, RunDir) else RunDir(run)
    raw = rd.require_kind(KIND, "a PPO training run")
    policy_cfg = raw.pop("policy_config", None)
    try:
        cfg = TrainConfig.from_dict(raw, str(rd.config_path))
    except (TypeError, ValueError, KeyError) as e:
        msg = str(e) if str(e).startswith(str(rd.config_path)) else f"{rd.config_path}: invalid run config: {e}"
        raise CheckpointError(msg) from e
    return dataclasses.replace(cfg, robots=tuple(rd.resolve_path(r) for r in cfg.robots)), policy_cfg


def load_run(run: str | Path, checkpoint: str | None = None, log: Callable[[str], None] | None = None) -> Run:
    """The PPO run's policy from its newest intact checkpoint, or from ``RUN/checkpoints/<checkpoint>``
    (``log``: where a fallback from a corrupt newest checkpoint is reported, default stderr)."""
    rd = RunDir(run)
    cfg, policy_cfg = load_train_config(rd)
    if policy_cfg is None:
        raise CheckpointError(f"{rd.config_path}: missing field 'policy_config'")
    try:
        cls = policy_class(cfg.policy)
        pcfg = config_from_dict(cls.config_class, policy_cfg, f"{rd.config_path}: policy_config")
    except (TypeError, ValueError, KeyError) as e:
        raise CheckpointError(f"{rd.config_path}: invalid run config: {e}") from e
    policy = cls(pcfg)
    ckpt = load_checkpoint(rd.path, checkpoint, **({"log": log} if log else {}))
    load_model_weights(policy, ckpt["model"], str(ckpt["path"]), config=pcfg,
                       config_where=f"{rd.config_path} (field policy_config)")
    policy.eval()
    norm = RunningNormalizer.from_tensors(ckpt["extra"], "obs/", str(ckpt["path"])) if cfg.ppo.normalize_obs else None
    bounds = ContextBounds.load(rd.context_bounds_path)
    return ppo_run(cfg, policy, norm, bounds, rd.path, int(ckpt["state"]["iteration"]))


def from_pretrained(run_or_folder: str | Path, checkpoint: str | None = None) -> ActorCritic:
    """The policy of a PPO run, in eval mode: ``run_or_folder`` is a run directory (a training run, or a packed one
    such as ``src/hyperpolicy/assets/teacher_flat``) or one of its checkpoint folders (``RUN/checkpoints/NAME``).
    The architecture comes from ``RUN/config.json`` (registered ``policy`` + ``policy_config``), the weights from
    the newest intact checkpoint (or ``checkpoint``, or the folder given); ``CheckpointError`` naming the file
    otherwise. The VLA policies' ``VLAPolicy.from_pretrained`` is the same verb for their ``save_pretrained``
    folders. To act, a policy needs its run's observation normaliser: :func:`load_run` gives both (``Run.predict``)."""
    path = Path(run_or_folder)
    run = RunDir(path.parent.parent)
    if not RunDir(path).exists() and run.exists() and path.parent.resolve() == run.checkpoints_dir.resolve():
        if checkpoint is not None and checkpoint != path.name:
            raise CheckpointError(f"{path}: a checkpoint folder, and checkpoint={checkpoint!r} names another one")
        return load_run(run.path, path.name).policy
    return load_run(path, checkpoint).policy


def run_task_config(run: Run, task: str | LocomotionConfig | None = None,
                    overrides: dict[str, Any] | None = None) -> LocomotionConfig:
    """The typed task config to act in: the run's own (``task`` + ``task_overrides`` of its config.json), or
    ``task`` (a config as it is; a task name with the run's overrides), with ``overrides`` on top."""
    if isinstance(task, LocomotionConfig):
        return make_task_config(task, overrides)
    return make_task_config(task or run.task, {**run.task_overrides, **(overrides or {})})


@torch.no_grad()
def evaluate_policy(run: Run, robots: list, episodes: int = 1, deterministic: bool = True,
                    task: str | LocomotionConfig | None = None, task_overrides: dict | None = None, seed: int = 12345,
                    names: list[str] | None = None) -> dict[str, Any]:
    """Returns {"per_robot": {name: {"return", "return_std", "length"}}, "mean_return", "mean_length"}.
    ``task``: a typed task config, or a task name (with the run's ``task_overrides``); default the run's."""
    gen = torch.Generator().manual_seed(seed)

    def act(obs, assign):
        return run.policy.act(run.batch(obs), deterministic=deterministic, generator=gen)[0].numpy()

    task_cfg = run_task_config(run, task, task_overrides)
    res = run_episodes(act, robots, task_cfg, {}, episodes, seed, run.config.ppo.num_workers, run.bounds, names)
    return {**res, "deterministic": deterministic, "iteration": run.step}


def pack_run(run: str | Path, out: str | Path, command: str | None = None, heldout: str | Path | None = None) -> Path:
    """A weights-only copy of a trained run, small enough to ship: ``config.json``, ``context_bounds.json``,
    the last checkpoint without optimizer state (``load_run`` works on it; ``--resume`` continues it with a
    fresh optimizer), ``training_summary.json`` (iterations, steps, first/last training return, the
    producing command, the training robots' morphology hashes) and copies of the training robots in
    ``robots/``, which ``config.json`` names relative to the run. Written atomically.

    ``heldout`` (robots: a set, a folder of XMLs or a file) is copied as the robot set ``heldout/``, the
    teacher's held-out robots (``quickstart`` and ``bench hyperdistill`` evaluate on them); they must share no
    limb-tree shape (:func:`topology_key`, hence no robot) with the training robots.

    The packed run is finished at the packed checkpoint: an unfinished source (a run still training) gets its
    budget ``ppo.total_steps`` set to the steps done and its checkpoint marked done, so that it is reused as a
    finished teacher; ``train --resume --total-steps N`` trains it on (the summary keeps the source's budget)."""
    src, out = RunDir(run), Path(out)
    ckpt = load_checkpoint(src.path)
    loaded = load_run(src.path, ckpt["path"].name)
    rows = src.read_metrics()
    if not rows:
        raise CheckpointError(f"{src.metrics_path}: empty training log")
    missing = [f for f in loaded.config.robots if not Path(f).is_file()]
    if missing:
        raise CheckpointError(f"{src.config_path}: training robot {missing[0]} not found ({len(missing)} missing); "
                              f"the packed run copies its robots")
    rows = [r for r in rows if r["iteration"] <= ckpt["state"]["iteration"]] or rows  # a run still training logs on
    summary = {"source_run": str(run), "command": command, "policy": loaded.config.policy,
               "task": loaded.config.task, "iterations": rows[-1]["iteration"], "global_steps": rows[-1]["global_step"],
               "first_mean_return": rows[0].get("mean_return"), "last_mean_return": rows[-1].get("mean_return"),
               "best_mean_return": max((r.get("mean_return") or float("-inf")) for r in rows),
               "steps_per_s": float(np.mean([r["steps_per_s"] for r in rows])),
               "robots": {Path(f).stem: morphology_hash(load_robot(f)) for f in loaded.config.robots}}
    state = dict(ckpt["state"])
    summary["source_total_steps"] = loaded.config.ppo.total_steps
    held = []
    if heldout is not None:
        from hyperpolicy.morphology.design import load_robots, topology_key

        held = load_robots(heldout, "--heldout")
        train_keys = {topology_key(load_robot(f)): Path(f).stem for f in loaded.config.robots}
        same = [f"{m.name} = {train_keys[topology_key(m)]}" for m in held if topology_key(m) in train_keys]
        if same:
            raise CheckpointError(f"--heldout {heldout}: {len(same)} robot(s) share a limb-tree shape with a training "
                                  f"robot ({'; '.join(same[:3])}); held-out robots must be of unseen topology")
        summary["heldout"] = {m.name: morphology_hash(m) for m in held}  # a training robot shares its own shape
    with atomic_dir(out) as tmp:
        dst = RunDir(tmp)
        raw = src.read_config()
        kind = raw.pop("kind", KIND)
        if not state.get("done"):  # finished where it was packed (see above)
            raw["ppo"] = {**raw["ppo"], "total_steps": int(state["global_step"])}
            state["done"] = True
        dst.write_config(kind, {**raw, "robots": dst.store_robots(loaded.config.robots)})
        shutil.copyfile(src.context_bounds_path, dst.context_bounds_path)
        save_checkpoint(tmp, ckpt["path"].name, loaded.policy, None, ckpt["extra"], state, keep=1)
        atomic_write_json(tmp / "training_summary.json", summary)
        atomic_write_text(dst.metrics_path, "".join(json.dumps(r) + "\n" for r in rows))
        if held:
            write_robot_set(tmp / "heldout", held, provenance={"source": str(heldout), "role": "held-out robots"})
    return out
