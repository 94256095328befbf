"""DAgger from per-robot experts into one universal student (GET-Zero's second stage; Ross et al., 2011).

    round 0:  every training robot's expert acts (sampled from its Gaussian); its states are labelled with
              the expert's action distribution; the student is distilled on them
    round k:  the round-(k-1) student acts, mixed with the experts (each step of each env slot: the
              expert's action with probability ``beta ** k``, else the student's); every visited state is
              labelled by that robot's expert; the data of all rounds is aggregated, and the student is
              trained on (warm-started from the round before)

Layout of ``OUT``::

    OUT/dagger.json                the settings (a rerun with others is refused)
    OUT/data/                      one distillation dataset (hyperpolicy.distill.dataset) that grows by one
                                   chunk per robot and round; its normaliser (``teacher_normalizer``) is
                                   fitted once, on round 0's expert states, and frozen
    OUT/data/rounds.json           chunks recorded after each collected round
    OUT/round_KK/                  the student distilled after round K (an ordinary distillation run)
    OUT/student -> round_KK        the final student (``hyperpolicy eval``/``export --run OUT/student``)

Every step resumes: a collected round is not collected again (a round interrupted while collecting is
collected anew, with the same seeds), and each round's student is a resumable distillation run
(:func:`hyperpolicy.distill.train.distill`) that trains on exactly the chunks recorded when it started.
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hyperpolicy.distill.config import DistillConfig
from hyperpolicy.distill.dataset import FORMAT, read_manifest, write_chunk, write_manifest
from hyperpolicy.distill.evaluate import student_actor
from hyperpolicy.distill.experts import expert_robot, load_experts, read_settings
from hyperpolicy.distill.students import STUDENTS, student_bounds
from hyperpolicy.distill.train import distill, load_student
from hyperpolicy.envs.locomotion.batched import BatchedLocomotionEnv
from hyperpolicy.envs.locomotion.env import load_robot
from hyperpolicy.envs.normalizer import RunningNormalizer
from hyperpolicy.keys import OBS_ACTION_MASK, OBS_HEIGHTMAP, OBS_LIMB_MASK, OBS_PROPRIO, OBS_STATE_MASK
from hyperpolicy.morphology.design.robotset import robot_files
from hyperpolicy.runs import RunDir, RunStopped, run_lock
from hyperpolicy.utils.config import check_field_types, config_from_dict
from hyperpolicy.utils.dist import barrier, init_distributed, is_main, shutdown_distributed
from hyperpolicy.utils.io import atomic_path, atomic_write_json, torch_threads

Log = Callable[[str], None]


class DaggerError(ValueError):
    """A DAgger folder cannot be used as asked; the message names the path or field."""


@dataclass(frozen=True)
class DaggerConfig:
    """A DAgger distillation from experts (saved as ``OUT/dagger.json``)."""

    experts: tuple[str, ...]
    """Experts folders (``hyperpolicy experts train``); a robot's expert is looked up in each (one folder must
    have it)."""
    robots: tuple[str, ...] = ()
    """Training robots (XML files); empty: the robot of every expert in the folder."""
    student: str = "hyperdistill"
    """Registered student (distill.students.STUDENTS)."""
    student_overrides: dict[str, Any] = field(default_factory=dict)
    """Policy config fields of the student."""
    rounds: int = 4
    """Data rounds: round 0 of expert rollouts, then ``rounds - 1`` rounds of student rollouts."""
    transitions_per_robot: int = 2000
    """Transitions collected per robot and round."""
    envs_per_robot: int = 2
    """Envs per robot in the collection (episodes run on; fewer envs, longer trajectories)."""
    beta: float = 0.5
    """Round k executes the expert's action with probability beta ** k (round 0: always), else the student's."""
    samples_per_round: int = 1_000_000
    """Distillation samples after each round, drawn from the aggregated data (epochs over it, the last one cut)."""
    batch_size: int = 1024
    """Distillation batch."""
    lr: float = 3e-4
    """Adam learning rate of each round's distillation."""
    seed: int = 0
    """Seed of the student init, the data order and the collection."""
    eval_episodes: int = 1
    """Deterministic episodes per robot in each round's evaluation."""
    heldout_robots: tuple[str, ...] = ()
    """Held-out robots evaluated zero-shot after each round (XML files)."""

    def __post_init__(self):
        experts = (self.experts,) if isinstance(self.experts, str | Path) else self.experts
        for name, value in (("experts", experts), ("robots", self.robots), ("heldout_robots", self.heldout_robots)):
            if isinstance(value, list | tuple):  # library callers' Paths: the config stores text
                object.__setattr__(self, name, tuple(str(v) if isinstance(v, Path) else v for v in value))
        check_field_types(self)  # a string where a number belongs is named, not compared with '<='
        for f in ("rounds", "transitions_per_robot", "envs_per_robot", "samples_per_round", "batch_size",
                  "eval_episodes"):
            v = getattr(self, f)
            if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
                raise ValueError(f"DaggerConfig.{f} must be a positive integer, got {v!r}")
        if not (math.isfinite(self.beta) and 0.0 <= self.beta <= 1.0):
            raise ValueError(f"DaggerConfig.beta must be in [0, 1], got {self.beta!r}")
        if not (math.isfinite(self.lr) and self.lr > 0):
            raise ValueError(f"DaggerConfig.lr must be a positive number, got {self.lr!r}")
        if self.student not in STUDENTS:
            raise ValueError(f"DaggerConfig.student must be one of {sorted(STUDENTS)}, got {self.student!r}")
        experts = (self.experts,) if isinstance(self.experts, str | Path) else tuple(self.experts)
        if not experts:
            raise ValueError("DaggerConfig.experts: give at least one experts folder")
        object.__setattr__(self, "experts", tuple(str(e) for e in experts))
        object.__setattr__(self, "robots", tuple(str(r) for r in self.robots))
        object.__setattr__(self, "heldout_robots", tuple(str(r) for r in self.heldout_robots))

    def round_config(self, out: Path, k: int, chunks: int) -> DistillConfig:
        """The distillation run of round ``k``, on the first ``chunks`` chunks of the aggregated data."""
        return DistillConfig(data=str(out / "data"), student=self.student,
                             student_overrides=dict(self.student_overrides),
                             seed=self.seed, total_samples=self.samples_per_round, batch_size=self.batch_size,
                             lr=self.lr, eval_robots=self.robots, heldout_robots=self.heldout_robots,
                             eval_episodes=self.eval_episodes, checkpoint_every=2,
                             init_from=str(round_dir(out, k - 1)) if k > 0 else None, chunks=chunks)


def round_dir(out: Path, k: int) -> Path:
    return out / f"round_{k:02d}"


def expert_beta(cfg: DaggerConfig, k: int) -> float:
    """Probability that a step of round ``k`` executes the expert's action."""
    return 1.0 if k == 0 else cfg.beta ** k


# ------------------------------------------------------------------------------------------ SETTINGS
def resolve_config(cfg: DaggerConfig) -> DaggerConfig:
    """``cfg`` with its training robots filled in (every expert's robot when none are given)."""
    for folder in cfg.experts:
        read_settings(folder)  # an experts folder, or a clear error
    robots = cfg.robots or tuple(str(expert_robot(p)) for folder in cfg.experts
                                 for p in sorted((Path(folder) / "actors").iterdir()) if p.is_dir())
    if not robots:
        raise DaggerError(f"{', '.join(cfg.experts)}: holds no finished expert (actors/ is empty)")
    return dataclasses.replace(cfg, robots=tuple(robots))


def check_settings(out: Path, cfg: DaggerConfig) -> None:
    path = out / "dagger.json"
    want = json.loads(json.dumps(dataclasses.asdict(cfg)))
    if path.exists():
        try:
            have = json.loads(path.read_text())["config"]
        except (OSError, json.JSONDecodeError, KeyError, TypeError) as e:
            raise DaggerError(f"{path}: unreadable DAgger settings ({e})") from e
        diff = sorted(k for k in set(want) | set(have) if want.get(k) != have.get(k))
        if diff == ["rounds"] and want["rounds"] > have["rounds"]:  # more rounds extend the run
            atomic_write_json(path, {"kind": "dagger", "config": want})
            return
        if diff:
            raise DaggerError(f"{path}: this DAgger run has other settings ({', '.join(diff)}); only --rounds may "
                              f"grow; choose another --out")
        return
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(path, {"kind": "dagger", "config": want})


def read_config(out: str | Path) -> DaggerConfig:
    path = Path(out) / "dagger.json"
    try:
        return config_from_dict(DaggerConfig, json.loads(path.read_text())["config"], str(path))
    except FileNotFoundError as e:
        raise DaggerError(f"{out}: not a DAgger run (no dagger.json)") from e
    except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
        raise DaggerError(f"{path}: unreadable DAgger settings ({e})") from e


def expert_pool(folders: tuple[str, ...], robots: list[str]) -> dict:
    """{robot name: expert Run} of ``robots``, each from the one folder of ``folders`` that has its expert."""
    by_folder: dict[str, list[str]] = {}
    for r in robots:
        have = [f for f in folders if (Path(f) / "actors" / Path(r).stem).is_dir()]
        if len(have) != 1:
            raise DaggerError(f"robot {Path(r).stem}: {'no expert in' if not have else 'an expert in each of'} "
                              f"{', '.join(have or folders)}")
        by_folder.setdefault(have[0], []).append(r)
    return {k: v for f, rs in by_folder.items() for k, v in load_experts(f, rs).items()}


# ------------------------------------------------------------------------------------------ COLLECTION
def collect_round(cfg: DaggerConfig, out: Path, k: int, experts: dict, log: Log = print) -> None:
    """Roll out round ``k`` (experts mixed with the round-(k-1) student) on every training robot and append
    one chunk per robot, labelled by the robot's expert, to ``OUT/data``."""
    data = out / "data"
    files = [Path(f) for f in cfg.robots]
    names = [f.stem for f in files]
    R, E = len(files), cfg.envs_per_robot
    assign = np.repeat(np.arange(R), E)  # env slot -> robot
    N = len(assign)
    T = math.ceil(cfg.transitions_per_robot / E)
    beta = expert_beta(cfg, k)
    student = load_student(round_dir(out, k - 1)) if k > 0 else None
    bounds = student.bounds if student is not None else student_bounds([load_robot(f) for f in files],
                                                                         experts[names[0]].policy.config.max_joints)
    env = BatchedLocomotionEnv([str(f) for f in files], num_envs=N, task=experts[names[0]].task,
                               config=experts[names[0]].task_overrides, fixed_robots=list(assign),
                               context_bounds=bounds)
    rng = np.random.default_rng([cfg.seed, k])
    gen = torch.Generator().manual_seed(int(rng.integers(2**62)))
    try:
        obs, _ = env.reset(seed=cfg.seed + 1000 * k)
        masks = {key: obs[key].copy() for key in (OBS_LIMB_MASK, OBS_STATE_MASK, OBS_ACTION_MASK)}
        A = obs[OBS_ACTION_MASK].shape[1]
        buf = {"state": np.zeros((T, N, *obs[OBS_PROPRIO].shape[1:]), np.float32),
               "action_mean": np.zeros((T, N, A), np.float32), "action_std": np.zeros((T, N, A), np.float32)}
        if OBS_HEIGHTMAP in obs:
            buf["heightmap"] = np.zeros((T, N, obs[OBS_HEIGHTMAP].shape[1]), np.float32)
        slots = [np.flatnonzero(assign == r) for r in range(R)]
        std = np.stack([experts[n].policy.log_std.exp().detach().numpy() for n in names])  # (R, A)
        student_act = student_actor(student, [str(f) for f in files]) if student is not None else None
        with torch_threads(1), torch.no_grad():
            for t in range(T):
                buf["state"][t] = obs[OBS_PROPRIO]
                if "heightmap" in buf:
                    buf["heightmap"][t] = obs[OBS_HEIGHTMAP]
                mean = np.zeros((N, A), np.float32)
                for r, n in enumerate(names):  # label: each robot's expert on its own slots
                    sub = {key: v[slots[r]] for key, v in obs.items()}
                    mean[slots[r]] = experts[n].policy.action_mean(experts[n].batch(sub)).numpy()
                buf["action_mean"][t] = mean
                buf["action_std"][t] = std[assign] * obs[OBS_ACTION_MASK]
                executed = mean
                if student_act is not None and beta < 1.0:
                    use_student = rng.random(N) >= beta
                    if use_student.any():
                        executed = np.where(use_student[:, None], student_act(obs, assign), mean)
                noise = torch.randn((N, A), generator=gen).numpy() * std[assign]
                actions = ((executed + noise) * obs[OBS_ACTION_MASK]).astype(np.float32)
                obs, _, _, _, _ = env.step(actions)
    finally:
        env.close()
    manifest = read_manifest(data) if (data / "manifest.json").exists() else None
    if manifest is None:  # round 0 founds the dataset
        (data / "robots").mkdir(parents=True, exist_ok=True)
        for f in files:
            shutil.copyfile(f, data / "robots" / f.name)
        first = experts[names[0]]
        manifest = {"format": FORMAT, "task": first.task, "task_overrides": first.task_overrides,
                    "teacher": {"experts": list(cfg.experts), "policy": "experts (one mlp per robot)",
                                "policy_config": None, "normalizer": "fitted on round 0's expert states"},
                    "max_limbs": env.config.max_limbs, "max_joints": env.config.max_joints,
                    "state_dim": env.state_dim, "heightmap_dim": env.heightmap_dim,
                    "transitions_per_robot": cfg.transitions_per_robot, "seed": cfg.seed,
                    "deterministic_actions": False,
                    "robots": [{"id": i, "name": f.stem, "xml": f"robots/{f.name}", "sha256": _sha(f)}
                               for i, f in enumerate(files)], "chunks": []}
        norm = RunningNormalizer(buf["state"].shape[2:], clip=10.0)
        flat = buf["state"].reshape(-1, *buf["state"].shape[2:])  # (T*N, L, S)
        norm.update(flat, np.broadcast_to(masks[OBS_STATE_MASK][None], buf["state"].shape).reshape(flat.shape))
        from safetensors.numpy import save_file

        with atomic_path(data / "teacher_normalizer.safetensors") as tmp:
            save_file({key: np.asarray(v, np.float64) for key, v in norm.state_dict().items()}, str(tmp))
    n = cfg.transitions_per_robot
    entries = []
    for r in range(R):
        cols = slots[r]
        arrays = {key: v[:, cols].swapaxes(0, 1).reshape(-1, *v.shape[2:])[:n] for key, v in buf.items()}
        arrays["robot_id"] = np.full(n, r, np.int32)
        arrays["limb_mask"] = masks[OBS_LIMB_MASK][cols[0]].astype(bool)
        arrays["state_mask"] = masks[OBS_STATE_MASK][cols[0]].astype(bool)
        arrays["action_mask"] = masks[OBS_ACTION_MASK][cols[0]].astype(bool)
        entries.append({"robot": r, "round": k, **write_chunk(data, f"round{k:02d}_{names[r]}", arrays)})
    manifest["chunks"] = [c for c in manifest["chunks"] if c.get("round", 0) < k] + entries
    write_manifest(data, manifest)
    rounds = _rounds(out)
    rounds[str(k)] = len(manifest["chunks"])
    atomic_write_json(data / "rounds.json", rounds)
    log(f"[dagger] round {k}: {R} robots x {n} transitions (expert actions with p = {beta:.3f})")


def _sha(path: Path) -> str:
    from hyperpolicy.utils.io import sha256_file

    return sha256_file(path)


def _rounds(out: Path) -> dict[str, int]:
    path = out / "data" / "rounds.json"
    return json.loads(path.read_text()) if path.exists() else {}


# ------------------------------------------------------------------------------------------ THE LOOP
def dagger(cfg: DaggerConfig, out: str | Path, log: Log = print) -> Path:
    """Run (or continue) DAgger ``cfg`` into ``out``; returns the final student's run directory. Holds the
    folder's lock; on SIGTERM the running round stops with a checkpoint and a rerun continues it."""
    out = Path(out)
    cfg = resolve_config(cfg)
    started = init_distributed()  # under torchrun: rank 0 holds the lock, collects and writes; every rank distils
    try:
        if not is_main():
            return _dagger(cfg, out, lambda line: None)
        with run_lock(out, "DAgger run"):
            try:
                return _dagger(cfg, out, log)
            except RunStopped as e:
                raise RunStopped(f"{e}. (A DAgger round: rerun the same `distill --experts` command "
                                 "instead.)") from None
    finally:
        shutdown_distributed(started)


def _dagger(cfg: DaggerConfig, out: Path, log: Log) -> Path:
    main = is_main()
    if cfg.heldout_robots:
        robot_files(cfg.heldout_robots[0], "--heldout-robots")  # exists
    if main:
        check_settings(out, cfg)
    barrier()
    experts = expert_pool(cfg.experts, list(cfg.robots)) if main else {}
    for k in range(cfg.rounds):
        rounds = _rounds(out)
        rd = RunDir(round_dir(out, k))
        if rd.is_complete():
            log(f"[dagger] round {k}: done, reusing {rd.path}")
            continue
        t0 = time.perf_counter()
        if str(k) not in rounds:
            if main:  # one collection, whatever the world size: the data do not depend on it
                collect_round(cfg, out, k, experts, log)
            barrier()
            rounds = _rounds(out)
        t1 = time.perf_counter()
        dcfg = cfg.round_config(out, k, rounds[str(k)])
        resume = rd.last_checkpoint() is not None
        barrier()  # every rank has read the round's state before rank 0 changes it
        if not resume and main and rd.exists():
            shutil.rmtree(rd.path)
        barrier()
        distill(dcfg, rd.path, resume=resume, log=log)
        if main:
            _add_timings(out, collect_s=t1 - t0, distill_s=time.perf_counter() - t1)
    final = round_dir(out, cfg.rounds - 1)
    if main:
        atomic_write_json(out / "student.json", {"student": final.name, "rounds": cfg.rounds})
        link = out / "student"
        if link.is_symlink() or link.exists():
            link.unlink()
        link.symlink_to(final.name)
    barrier()
    return final


def _add_timings(out: Path, **seconds: float) -> None:
    """Add to ``OUT/timings.json``: the seconds every invocation spent collecting and distilling."""
    path = out / "timings.json"
    have = json.loads(path.read_text()) if path.exists() else {}
    atomic_write_json(path, {k: have.get(k, 0.0) + seconds.get(k, 0.0) for k in {*have, *seconds}})


def history(out: str | Path) -> list[dict[str, Any]]:
    """Per round: the evaluation of its student (training and held-out return) and its data size."""
    out = Path(out)
    cfg = read_config(out)
    rows = []
    rounds = _rounds(out)
    for k in range(cfg.rounds):
        rd = RunDir(round_dir(out, k))
        if not rd.exists():
            break
        last = (rd.read_metrics() or [{}])[-1]
        rows.append({"round": k, "chunks": rounds.get(str(k)), "expert_beta": expert_beta(cfg, k),
                     "train_return": last.get("eval/train_return"), "heldout_return": last.get("eval/heldout_return"),
                     "loss": last.get("loss")})
    return rows
