"""Experts: one single-robot MLP PPO run per robot of a pool (GET-Zero's first stage, Patel & Song, 2024).

An expert is an ordinary PPO :class:`~hyperpolicy.runs.Run`: ``hyperpolicy train --policy mlp`` on one robot.
:func:`train_experts` farms the runs out to ``jobs`` processes (``backend="local"``) or to a Ray cluster
(``backend="ray"``), one core each, and keeps each robot's work apart, so that a killed command loses at most
one checkpoint interval per robot:

    OUT/experts.json               the settings (steps, seed, task, preset): a rerun with others is refused
    OUT/runs/<robot>/              the full PPO run (optimizer state, checkpoints): resumed where it stopped
    OUT/actors/<robot>/            the compact expert: config.json + model.safetensors (actor in fp16, the
                                   frozen observation normaliser) + <robot>.xml + context_bounds.json
    OUT/results/<robot>.json       its evaluation: return against zero action, steps, training time
    OUT/report.{json,md,png}       every robot's row (:func:`write_report`)

A finished robot (its ``results/`` row and ``actors/`` folder exist) is skipped; a killed one resumes from
its last checkpoint. ``runs/`` is the bulky part: ``actors/`` alone is enough to act and to label
(:func:`load_expert`), and about 0.4 MB per robot, so that 100 experts fit a repository.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hyperpolicy.envs.locomotion.env import load_robot
from hyperpolicy.envs.normalizer import RunningNormalizer
from hyperpolicy.morphology.design.robotset import morphology_hash, robot_files
from hyperpolicy.morphology.features import ContextBounds
from hyperpolicy.policies import POLICIES, build_policy, ppo_overrides
from hyperpolicy.rl.config import PPO_PRESETS, PPOConfig, TrainConfig
from hyperpolicy.runs import CheckpointError, Run, RunInUseError, RunStopped, run_episodes, run_lock, zero_action
from hyperpolicy.utils.config import check_field_types, config_from_dict
from hyperpolicy.utils.io import atomic_dir, atomic_write_json, torch_threads

KIND = "expert"
ACTOR_DTYPE = torch.float16
"""Storage precision of an expert's actor weights (the normaliser stays float32)."""

Log = Callable[[str], None]


class ExpertsError(ValueError):
    """An experts folder cannot be used as asked; the message names the path or option."""


@dataclass(frozen=True)
class ExpertsConfig:
    """What defines a set of experts (saved as ``OUT/experts.json``; a rerun with other values is refused)."""

    steps_per_robot: int = 300_000
    """PPO environment steps of each expert (whole iterations of 16 envs x 128 steps, rounded down)."""
    seed: int = 0
    """Seed of every expert's PPO run."""
    task: str = "flat"
    """Registered locomotion task of the experts."""
    preset: str = "cpu"
    """The mlp policy's preset (and its PPO preset): ``cpu`` learns fastest in short single-robot runs."""
    episodes: int = 3
    """Deterministic evaluation episodes per expert (and zero-action episodes of its robot)."""
    checkpoint_every: int = 10
    """PPO iterations between checkpoints of each run (what a killed expert loses at most)."""
    task_overrides: dict[str, Any] = dataclasses.field(default_factory=dict)
    """Task config fields changed from the task's defaults (e.g. {"episode_length": 500})."""

    def __post_init__(self):
        check_field_types(self)  # a string where a number belongs is named, not compared with '<='
        for f in ("steps_per_robot", "episodes", "checkpoint_every"):
            if not isinstance(getattr(self, f), int) or getattr(self, f) <= 0:
                raise ValueError(f"ExpertsConfig.{f} must be a positive integer, got {getattr(self, f)!r}")
        from hyperpolicy.envs.locomotion.tasks import list_tasks

        if self.task not in list_tasks():
            raise ValueError(f"ExpertsConfig.task must be one of {list_tasks()}, got {self.task!r}")
        if self.preset not in PPO_PRESETS:
            raise ValueError(f"ExpertsConfig.preset must be one of {sorted(PPO_PRESETS)}, got {self.preset!r}")

    def train_config(self, robot: str) -> TrainConfig:
        """The expert's PPO run on ``robot``: what ``hyperpolicy train --policy mlp --robots ROBOT --task T
        --preset P --total-steps N --seed S`` runs, in one process (no env workers)."""
        ppo = {**PPO_PRESETS[self.preset](self.task).__dict__, **ppo_overrides("mlp", self.preset),
               "total_steps": self.steps_per_robot, "num_workers": 0, "checkpoint_every": self.checkpoint_every}
        return TrainConfig(policy="mlp", task=self.task, robots=(str(robot),), seed=self.seed, preset=self.preset,
                           policy_overrides={}, task_overrides=dict(self.task_overrides),
                           ppo=config_from_dict(PPOConfig, ppo))


# ------------------------------------------------------------------------------------------ LAYOUT
def settings_path(out: Path) -> Path:
    return out / "experts.json"


def actor_dir(out: Path, name: str) -> Path:
    return out / "actors" / name


def result_path(out: Path, name: str) -> Path:
    return out / "results" / f"{name}.json"


def check_settings(out: Path, cfg: ExpertsConfig) -> None:
    """Write ``OUT/experts.json`` on the first call; later calls must bring the same settings."""
    path = settings_path(out)
    want = dataclasses.asdict(cfg)
    if path.exists():
        try:
            have = json.loads(path.read_text())["config"]
        except (OSError, json.JSONDecodeError, KeyError, TypeError) as e:
            raise ExpertsError(f"{path}: unreadable experts settings ({e})") from e
        diff = sorted(k for k in set(want) | set(have) if want.get(k) != have.get(k))
        if diff:
            trained = ", ".join(f"{k}={have.get(k)!r}" for k in diff)
            raise ExpertsError(f"{path}: these experts were trained with {trained}"
                               f"; asked for {', '.join(f'{k}={want.get(k)!r}' for k in diff)} (choose another --out)")
        return
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(path, {"kind": KIND, "config": want})


def read_settings(out: str | Path) -> ExpertsConfig:
    path = settings_path(Path(out))
    try:
        raw = json.loads(path.read_text())
        return config_from_dict(ExpertsConfig, raw["config"], str(path))
    except FileNotFoundError as e:
        raise ExpertsError(f"{out}: not an experts folder (no {path.name}; made by `hyperpolicy experts train`)") from e
    except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
        raise ExpertsError(f"{path}: unreadable experts settings ({e})") from e


# ------------------------------------------------------------------------------------------ ONE EXPERT
def train_expert(robot: str, out: str | Path, cfg: ExpertsConfig) -> dict[str, Any]:
    """Train (or resume, or reuse) the expert of ``robot`` into ``out``, store its compact actor, evaluate it
    against zero action; returns its result row (also written to ``OUT/results/<robot>.json``). Runs on one
    torch thread. A failure is returned as a row with ``status: failed`` and the error, not raised."""
    from hyperpolicy.rl.evaluate import evaluate_policy, load_run
    from hyperpolicy.rl.ppo import train_or_resume
    from hyperpolicy.runs import RunDir

    out = Path(out)
    name = Path(robot).stem
    morph_hash = morphology_hash(load_robot(robot))
    done = read_result(out, name)
    if done is not None and done.get("status") == "ok" and actor_dir(out, name).is_dir():
        if done.get("morphology_hash") != morph_hash:
            raise ExpertsError(f"{result_path(out, name)}: expert of another robot named {name} (morphology hash "
                               f"{done.get('morphology_hash')}, {robot} has {morph_hash})")
        return {**done, "reused": True}
    run_dir = out / "runs" / name
    log_path = out / "logs" / f"{name}.log"
    log_path.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    try:
        with open(log_path, "a") as logf, torch_threads(1):
            def log(msg: str) -> None:
                logf.write(msg + "\n")
                logf.flush()

            tcfg = cfg.train_config(robot)
            if RunDir(run_dir).exists() and not RunDir(run_dir).is_complete():
                from hyperpolicy.rl.evaluate import load_train_config

                saved, _ = load_train_config(run_dir)
                if saved.ppo.total_steps != tcfg.ppo.total_steps or saved.seed != tcfg.seed:
                    raise ExpertsError(f"{run_dir}: a run with other settings (seed {saved.seed}, "
                                       f"{saved.ppo.total_steps} steps)")
            train_or_resume(tcfg, run_dir, log=log)
            run = load_run(run_dir)
            rows = RunDir(run_dir).read_metrics()
            train_s = _train_seconds(rows)
            res = evaluate_policy(run, [robot], episodes=cfg.episodes, deterministic=True)
            zero = run_episodes(zero_action, [robot], cfg.task, dict(cfg.task_overrides), cfg.episodes, num_workers=0,
                                context_bounds=run.bounds)
            save_actor(run, actor_dir(out, name), robot)
        r = res["per_robot"][name]
        row = {"robot": name, "status": "ok", "return": r["return"], "return_std": r["return_std"],
               "length": r["length"], "zero_action_return": zero["mean_return"],
               "steps": int(rows[-1]["global_step"]) if rows else 0, "train_s": train_s,
               "wall_s": time.perf_counter() - t0, "morphology_hash": morph_hash, "episodes": cfg.episodes}
    except (ExpertsError, CheckpointError, RunStopped, RunInUseError) as e:
        raise e
    except Exception as e:  # noqa: BLE001 - one robot's failure is named in the report, the others go on
        row = {"robot": name, "status": "failed", "error": f"{type(e).__name__}: {e}",
               "wall_s": time.perf_counter() - t0, "morphology_hash": morph_hash}
    atomic_write_json(result_path(out, name), row)
    return row


def _train_seconds(rows: list[dict]) -> float | None:
    """Training time of a PPO run from its log: each iteration's steps over its steps/s (resumes included)."""
    if not rows:
        return None
    steps = np.diff([0] + [r["global_step"] for r in rows])
    return float(sum(s / r["steps_per_s"] for s, r in zip(steps, rows) if r.get("steps_per_s")))


def read_result(out: Path, name: str) -> dict[str, Any] | None:
    path = result_path(out, name)
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None  # a torn row (cannot happen with atomic writes, but never trust it): redo the robot


# ------------------------------------------------------------------------------------------ COMPACT ACTORS
def save_actor(run: Run, out: str | Path, robot: str) -> Path:
    """The acting part of a PPO mlp run: ``config.json`` (the run's TrainConfig and policy config),
    ``model.safetensors`` (actor weights and log-std in fp16, the observation normaliser in float32),
    ``context_bounds.json`` and the robot (``<robot>.xml``). Written atomically; the critic is left out."""
    from safetensors.torch import save_file

    tensors = {f"actor/{k}": v.detach().to(ACTOR_DTYPE).contiguous() for k, v in run.policy.state_dict().items()
               if k.startswith("actor.") or k == "log_std"}
    if any(not torch.isfinite(v).all() for v in tensors.values()):
        raise CheckpointError(f"{run.path}: the actor has non-finite weights; not stored")
    if run.obs_norm is not None:
        tensors.update({k: torch.as_tensor(np.asarray(v)).contiguous()
                        for k, v in run.obs_norm.to_tensors("obs/").items()})
    raw = run.dir.read_config()
    config = {"kind": KIND, "train_config": {k: v for k, v in raw.items() if k not in ("kind", "policy_config")},
              "policy_config": raw["policy_config"], "robot": Path(robot).stem,
              "morphology_hash": morphology_hash(load_robot(robot)), "iteration": run.step}
    config["train_config"]["robots"] = [f"{Path(robot).stem}.xml"]
    with atomic_dir(out) as tmp:
        save_file(tensors, str(tmp / "model.safetensors"))
        (tmp / "config.json").write_text(json.dumps(config, indent=1))
        (tmp / f"{Path(robot).stem}.xml").write_bytes(Path(robot).read_bytes())
        run.bounds.save(tmp / "context_bounds.json")
    return Path(out)


def load_expert(path: str | Path) -> Run:
    """A compact expert (:func:`save_actor`) as a :class:`Run` that acts (``policy.act``); its critic is
    untrained, so it labels and acts but does not train on."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    path = Path(path)
    cfg_path, weights = path / "config.json", path / "model.safetensors"
    try:
        raw = json.loads(cfg_path.read_text())
    except FileNotFoundError as e:
        raise CheckpointError(f"{path}: not an expert (no config.json)") from e
    except (OSError, json.JSONDecodeError) as e:
        raise CheckpointError(f"{cfg_path}: unreadable ({e})") from e
    if not isinstance(raw, dict) or raw.get("kind") != KIND:
        kind = raw.get("kind") if isinstance(raw, dict) else None
        raise CheckpointError(f"{cfg_path}: not an expert config (kind {kind!r})")
    try:
        tcfg = TrainConfig.from_dict({**raw["train_config"],
                                      "robots": [str(path / r) for r in raw["train_config"]["robots"]]})
        pcfg = config_from_dict(POLICIES[tcfg.policy].config_cls, raw["policy_config"], f"{cfg_path}: policy_config")
    except (TypeError, ValueError, KeyError) as e:
        raise CheckpointError(f"{cfg_path}: invalid expert config: {e}") from e
    try:
        tensors = load_file(str(weights))
    except FileNotFoundError as e:
        raise CheckpointError(f"{weights}: missing") from e
    except (SafetensorError, OSError, ValueError) as e:
        raise CheckpointError(f"{weights}: unreadable or truncated ({e})") from e
    policy = build_policy(tcfg.policy, pcfg)
    actor = {k[len("actor/"):]: v.float() for k, v in tensors.items() if k.startswith("actor/")}
    own = {k for k in policy.state_dict() if k.startswith("actor.") or k == "log_std"}
    if set(actor) != own:
        raise CheckpointError(f"{weights}: actor tensors {sorted(set(actor) ^ own)[:3]} missing or unexpected")
    if any(not torch.isfinite(v).all() for v in actor.values()):
        raise CheckpointError(f"{weights}: non-finite actor weights")
    policy.load_state_dict(actor, strict=False)
    policy.eval()
    norm = RunningNormalizer.from_tensors(tensors, "obs/", str(weights)) if tcfg.ppo.normalize_obs else None
    bounds = ContextBounds.load(path / "context_bounds.json")
    return Run(KIND, tcfg, policy, norm, bounds, tcfg.task, dict(tcfg.task_overrides), path,
               int(raw.get("iteration", 0)), "iteration", {"robot": raw.get("robot"),
                                                           "morphology_hash": raw.get("morphology_hash")})


def expert_robot(path: str | Path) -> Path:
    """The robot file stored with the compact expert at ``path``."""
    raw = json.loads((Path(path) / "config.json").read_text())
    return Path(path) / raw["train_config"]["robots"][0]


def load_experts(out: str | Path, robots: Sequence[str] | None = None) -> dict[str, Run]:
    """{robot name: expert Run} of every finished expert in ``OUT/actors`` (or of ``robots``' names, each
    checked against the robot's morphology hash)."""
    out = Path(out)
    names = sorted(p.name for p in (out / "actors").iterdir() if p.is_dir()) if robots is None else \
        [Path(r).stem for r in robots]
    experts = {}
    for i, name in enumerate(names):
        d = actor_dir(out, name)
        if not d.is_dir():
            raise ExpertsError(f"{out}: no expert for robot {name} (no {d}); train it with `hyperpolicy experts train`")
        experts[name] = load_expert(d)
        if robots is not None and experts[name].info["morphology_hash"] != morphology_hash(load_robot(robots[i])):
            raise ExpertsError(f"{d}: the expert was trained on another robot named {name}")
    return experts


# ------------------------------------------------------------------------------------------ MANY EXPERTS
def train_experts(robots: str | Path | Sequence[str], out: str | Path, cfg: ExpertsConfig, jobs: int = 1,
                  backend: str = "local", address: str | None = None, log: Log = print) -> list[dict[str, Any]]:
    """Train the expert of every robot (a pool path or a list of files) into ``out`` over ``jobs`` processes
    (``local``) or Ray tasks of one CPU each (``ray``; ``address`` None starts a local Ray instance of ``jobs``
    CPUs). Returns the result rows in robot order; writes the report."""
    out = Path(out)
    files = robot_files(robots, "--robots") if isinstance(robots, str | Path) else [str(f) for f in robots]
    names = [Path(f).stem for f in files]
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise ExpertsError(f"--robots: robot names must be unique, {dup[:3]} repeat")
    if jobs < 1:
        raise ExpertsError(f"--jobs must be >= 1, got {jobs}")
    with run_lock(out, "experts folder"):
        return _train_experts(files, names, out, cfg, jobs, backend, address, log)


def _train_experts(files, names, out: Path, cfg: ExpertsConfig, jobs: int, backend: str, address: str | None,
                   log: Log) -> list[dict[str, Any]]:
    check_settings(out, cfg)
    todo = [f for f in files if not _finished(out, Path(f).stem)]
    log(f"experts: {len(files)} robots, {len(files) - len(todo)} already trained, {len(todo)} to train "
        f"({cfg.steps_per_robot:,} steps each, {jobs} job(s), backend {backend})")
    t0 = time.perf_counter()
    rows: dict[str, dict] = {}
    for f in files:
        if f not in todo:
            rows[Path(f).stem] = read_result(out, Path(f).stem)
    for i, row in enumerate(_run_all(todo, out, cfg, jobs, backend, address)):
        rows[row["robot"]] = row
        what = (f"return {row['return']:8.1f} (zero action {row['zero_action_return']:6.1f})"
                if row["status"] == "ok" else f"FAILED: {row['error']}")
        log(f"[{i + 1}/{len(todo)}] {row['robot']}: {what}, {row['wall_s']:.0f} s "
            f"({time.perf_counter() - t0:.0f} s so far)")
    ordered = [rows[n] for n in names]
    write_report(out, ordered, cfg)
    return ordered


def _finished(out: Path, name: str) -> bool:
    row = read_result(out, name)
    return row is not None and row.get("status") == "ok" and actor_dir(out, name).is_dir()


def _run_all(files: list[str], out: Path, cfg: ExpertsConfig, jobs: int, backend: str, address: str | None):
    """Yield each robot's result row as it finishes."""
    if not files:
        return
    if backend == "local":
        if jobs == 1:
            for f in files:
                yield train_expert(f, out, cfg)
            return
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        from hyperpolicy.utils.procs import die_with_parent

        with ProcessPoolExecutor(max_workers=min(jobs, len(files)), mp_context=mp.get_context("spawn"),
                                 initializer=die_with_parent, initargs=(os.getpid(),)) as pool:
            futures = [pool.submit(train_expert, f, out, cfg) for f in files]
            for fut in as_completed(futures):
                yield fut.result()
    elif backend == "ray":
        try:
            import ray
        except ImportError as e:
            raise ExpertsError("--backend ray needs Ray: pip install 'hyperpolicy[ray]' (with torch==2.13.0 in the "
                               "same command)") from e
        started = not ray.is_initialized()
        if started:
            env = {"env_vars": {"OMP_NUM_THREADS": "1"}}
            ray.init(address=address, runtime_env=env, include_dashboard=False, log_to_driver=False,
                     **({} if address else {"num_cpus": jobs}))
        try:
            task = ray.remote(num_cpus=1, max_retries=2)(train_expert)
            pending = [task.remote(f, str(out), cfg) for f in files]
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                yield ray.get(ready[0])
        finally:
            if started:
                ray.shutdown()
    else:
        raise ExpertsError(f"--backend must be local or ray, got {backend!r}")


# ------------------------------------------------------------------------------------------ REPORT
def summarize(rows: list[dict[str, Any]]) -> dict[str, Any]:
    ok = [r for r in rows if r and r.get("status") == "ok"]
    rets = np.array([r["return"] for r in ok]) if ok else np.zeros(0)
    flagged = [r["robot"] for r in ok if not r["return"] >= 10 * max(r["zero_action_return"], 1.0)]
    return {"robots": len(rows), "ok": len(ok), "failed": [r["robot"] for r in rows if r and r.get("status") != "ok"],
            "mean_return": float(rets.mean()) if ok else None, "median_return": float(np.median(rets)) if ok else None,
            "min_return": float(rets.min()) if ok else None,
            "mean_zero_action_return": float(np.mean([r["zero_action_return"] for r in ok])) if ok else None,
            "below_10x_zero_action": flagged,
            "train_hours": float(sum(r.get("train_s") or 0.0 for r in ok) / 3600),
            "env_steps": int(sum(r.get("steps", 0) for r in ok))}


def write_report(out: Path, rows: list[dict[str, Any]], cfg: ExpertsConfig) -> dict[str, Any]:
    """``OUT/report.json`` (settings, summary, rows, machine, date), ``report.md`` and ``report.png``."""
    from hyperpolicy.utils.machine import machine_info

    summary = summarize(rows)
    payload = {"config": dataclasses.asdict(cfg), "summary": summary, "rows": rows, "machine": machine_info(),
               "date": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    atomic_write_json(out / "report.json", payload)
    lines = [f"# Experts: {summary['ok']} of {summary['robots']} robots", "",
             f"One `mlp` PPO run per robot, {cfg.steps_per_robot:,} steps each, task `{cfg.task}`, seed {cfg.seed}; "
             f"return over {cfg.episodes} deterministic episodes against zero action (no torque) on the same robot.",
             ""]
    if summary["ok"]:
        lines += [f"Mean return {summary['mean_return']:,.1f}, median {summary['median_return']:,.1f}, lowest "
                  f"{summary['min_return']:,.1f}; zero action {summary['mean_zero_action_return']:,.1f} on average. "
                  f"Training: {summary['env_steps']:,} env steps, {summary['train_hours']:.2f} h of one core.", ""]
    if summary["below_10x_zero_action"]:
        lines += [f"Below 10x the zero-action return (flagged): {', '.join(summary['below_10x_zero_action'])}.", ""]
    if summary["failed"]:
        lines += [f"Failed: {', '.join(summary['failed'])} (errors in the rows below).", ""]
    lines += ["| robot | return | zero action | steps | train s | status |",
              "| --- | ---: | ---: | ---: | ---: | --- |"]
    for r in rows:
        if r and r.get("status") == "ok":
            lines.append(f"| {r['robot']} | {r['return']:,.1f} ± {r['return_std']:,.1f} "
                         f"| {r['zero_action_return']:,.1f} "
                         f"| {r['steps']:,} | {r['train_s'] or 0:,.0f} | ok |")
        elif r:
            lines.append(f"| {r['robot']} | | | | | failed: {r.get('error', '')} |")
    (out / "report.md").write_text("\n".join(lines) + "\n")
    _plot(out / "report.png", rows)
    return payload


def _plot(path: Path, rows: list[dict[str, Any]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = sorted((r for r in rows if r and r.get("status") == "ok"), key=lambda r: r["return"])
    fig, ax = plt.subplots(figsize=(max(6, 0.12 * len(ok) + 2), 3.2))
    x = np.arange(len(ok))
    ax.bar(x, [r["return"] for r in ok], color="tab:blue", label="expert")
    ax.bar(x, [r["zero_action_return"] for r in ok], color="tab:gray", label="zero action")
    ax.set_xlabel("robot (sorted by expert return)")
    ax.set_ylabel("return")
    ax.set_xticks([])
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
