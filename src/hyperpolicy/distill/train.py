"""Distillation: one readable supervised loop for every student (thesis ch. 7).

    # SETUP   data (all chunks, hashes checked), the teacher's normaliser, student context + masks,
    #         student, Adam; DDP (gloo on CPU, NCCL on GPUs) when launched by torchrun
    # EPOCH   seeded permutation (identical on every rank); each global batch is split across ranks
    # STEP    KL(teacher || student) over valid actuators (``--precision bf16``: the forward pass and the KL under
    #         bfloat16 autocast), backward (DDP averages), clip 0.5, Adam
    # LOG     one stdout line per epoch; TensorBoard distill/; a tqdm bar with the ETA on a terminal
    # EVAL    every eval_every epochs and at the end: returns in simulation on training and held-out robots
    # SAVE    atomic checkpoint (rank 0) every checkpoint_every epochs and at the end; exact --resume

Shapes: N transitions, B batch, L limbs, S state width, C context width, A = L*J action slots.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from hyperpolicy.distill.config import DistillConfig
from hyperpolicy.distill.dataset import load_dataset, load_teacher_normalizer, read_manifest
from hyperpolicy.distill.evaluate import evaluate_student
from hyperpolicy.distill.students import (
    StudentPolicy,
    batch_obs,
    gaussian_kl,
    log_std_from,
    robot_table,
    student_bounds,
    student_policy_config,
)
from hyperpolicy.envs.locomotion.env import load_robot
from hyperpolicy.envs.normalizer import RunningNormalizer
from hyperpolicy.keys import (
    OBS_ACTION_MASK,
)
from hyperpolicy.morphology.features import ContextBounds
from hyperpolicy.policies import POLICIES
from hyperpolicy.rl.ppo import above_bar, progress_bar
from hyperpolicy.runs import (
    CheckpointError,
    Run,
    RunDir,
    RunStopped,
    StopRequest,
    TrainingDivergedError,
    load_checkpoint,
    load_model_weights,
    save_checkpoint,
    training_run,
)
from hyperpolicy.runs.checkpoint import optimizer_from_tensors
from hyperpolicy.utils.config import config_from_dict
from hyperpolicy.utils.dist import check_ranks_agree, dist_info, init_distributed, shutdown_distributed
from hyperpolicy.utils.io import atomic_write_json, portable_path
from hyperpolicy.utils.precision import autocast

KIND = "distill"
WHAT = "distillation run"
"""How messages name a run of this trainer (its lock, and :meth:`RunDir.holds_run_message`)."""
REPORT_EVERY_S = 15.0
DATA_MANIFEST = "data_manifest.json"


def _sample_budget(cfg: DistillConfig, n: int, world: int = 1) -> tuple[int, int, int]:
    """(epochs, samples per full epoch, samples in the last epoch) for this config and dataset size.

    An epoch is ``n // batch_size`` full batches (all ``n`` samples when ``n < batch_size``). With
    ``total_samples`` the budget is honoured exactly: the last epoch stops part-way, its last batch
    smaller. Under DDP that last batch keeps a multiple of ``world`` samples, so that no rank is left
    without any (up to ``world - 1`` samples fewer)."""
    bs = cfg.batch_size
    per_epoch = (n // bs) * bs if n >= bs else n
    if cfg.total_samples is None:
        return cfg.epochs, per_epoch, per_epoch
    epochs = -(-cfg.total_samples // per_epoch)
    last = cfg.total_samples - (epochs - 1) * per_epoch
    if world > 1:
        last -= (last % bs) % world
        if last == 0:  # fewer than ``world`` samples were left for the last epoch
            epochs, last = epochs - 1, per_epoch
        if epochs == 0:
            raise ValueError(f"DistillConfig.total_samples ({cfg.total_samples}) is smaller than the {world} ranks")
    return epochs, per_epoch, last


def distill(cfg: DistillConfig, out: str | Path, resume: bool = False, log: Callable[[str], None] = print,
            max_epochs: int | None = None, progress: bool = True) -> Path:
    """Train student ``cfg.student`` on dataset ``cfg.data`` into run directory ``out``; returns it. Rank 0 holds
    the run folder's lock (:func:`training_run`: a new run that fails before its first checkpoint leaves nothing
    behind, and takes over a folder that such a failure left); SIGTERM ends the run after the current epoch with a
    checkpoint (:class:`RunStopped`). ``progress``: a tqdm bar over the samples of the whole run with the ETA on
    stderr while it is a terminal (:func:`hyperpolicy.rl.ppo.progress_bar`; the log lines are the same either
    way)."""
    if int(os.environ.get("RANK", "0")) != 0:
        return _distill(cfg, out, resume, log, max_epochs, False)
    with training_run(out, WHAT, resume, log, extra=(DATA_MANIFEST,)):
        return _distill(cfg, out, resume, log, max_epochs, progress)


def _distill(cfg: DistillConfig, out: str | Path, resume: bool, log: Callable[[str], None],
             max_epochs: int | None, progress: bool) -> Path:
    from torch.utils.tensorboard import SummaryWriter

    rd = RunDir(out)
    out = rd.path
    started_dist = init_distributed()
    rank, world = dist_info()
    writer, sigterm, bar = None, None, None
    try:
        # ------------------------------------------------------------------------------ SETUP
        if resume:
            cfg = _saved_config(rd)
            _check_saved_data(rd, cfg)
        else:  # paths stored resolved: a resume from another folder reads the same data
            cfg = cfg.with_resolved_paths()
        if not resume and rd.has_checkpoint():  # (rank 0 checked it, and took over a failed start, in training_run)
            raise FileExistsError(rd.holds_run_message(WHAT))
        torch.manual_seed(cfg.seed)
        data = load_dataset(cfg.data, chunks=cfg.chunks)
        m = data.manifest
        L, J, S = m["max_limbs"], m["max_joints"], m["state_dim"]
        norm = load_teacher_normalizer(cfg.data)
        # the teacher's normaliser, applied once to the whole dataset (frozen: it is the teacher's)
        norm_state = (norm.normalize(data.state, data.state_mask[data.robot_id]) if norm is not None
                      else data.state).astype(np.float32)
        morphs = [load_robot(f) for f in data.robot_files]
        bounds = (ContextBounds.load(rd.context_bounds_path) if resume
                  else student_bounds(morphs, J))
        table = robot_table(morphs, bounds, L, J, data.robot_files)
        teacher_cfg = _teacher_policy_config(m)
        dims = {"max_limbs": L, "max_joints": J, "state_dim": S, "context_dim": table.context.shape[-1],
                "heightmap_dim": m["heightmap_dim"]}
        policy_name, pcfg = student_policy_config(cfg.student, dims, teacher_cfg, cfg.student_overrides)
        std = data.action_std.max(0)  # (A,) the teacher's std per slot (fixed for a fixed-std teacher)
        student = StudentPolicy(policy_name, pcfg, log_std_from(std))
        optimizer = torch.optim.Adam(student.parameters(), lr=cfg.lr)
        device = next(student.parameters()).device  # (the student trains where its weights are: the CPU today)
        epochs, per_epoch, last_samples = _sample_budget(cfg, len(data), world)
        epoch, history = 0, []
        if resume:
            ckpt = load_checkpoint(out)
            _check_recorded_architecture(rd, pcfg)
            load_model_weights(student, ckpt["model"], str(ckpt["path"]), config=pcfg,
                               config_where=f"{rd.config_path} (fields student, student_overrides)")
            optimizer_from_tensors(optimizer, ckpt["optimizer"], ckpt["optimizer_groups"])
            epoch = int(ckpt["state"]["epoch"])
            history = ckpt["state"].get("history", [])
            torch.set_rng_state(torch.tensor(ckpt["state"]["torch_rng"], dtype=torch.uint8))
        elif cfg.init_from is not None:
            init = load_student(cfg.init_from)
            if init.policy.policy_name != policy_name or init.policy.config.to_dict() != pcfg.to_dict():
                raise CheckpointError(f"init_from {cfg.init_from}: its student ({init.policy.policy_name}) differs "
                                      f"from this run's ({policy_name}) in architecture")
            load_model_weights(student, init.policy.state_dict(), f"{cfg.init_from} (init_from)")
        if not resume and rank == 0:
            rd.write_config(KIND, {**cfg.to_dict(), "policy": policy_name, "policy_config": pcfg.to_dict()})
            bounds.save(rd.context_bounds_path)
            atomic_write_json(out / DATA_MANIFEST, _manifest_summary(m))
        model: torch.nn.Module = student
        if world > 1:
            model = torch.nn.parallel.DistributedDataParallel(student)
        writer = SummaryWriter(str(rd.tb_dir)) if rank == 0 else None
        if rank == 0:
            budget = f"{epochs} epochs of {per_epoch:,} samples"
            if last_samples != per_epoch:
                budget += f" (the last one stops after {last_samples:,})"
            total = (epochs - 1) * per_epoch + last_samples
            log(f"[distill] {cfg.student} ({policy_name}): {sum(p.numel() for p in student.parameters()):,} params, "
                f"{len(data):,} transitions of {len(morphs)} robots, {total:,} samples = {budget} in batches of "
                f"{cfg.batch_size}, world {world}{', bf16 autocast' if cfg.precision == 'bf16' else ''}")
        stop = epochs if max_epochs is None else min(epochs, epoch + max_epochs)
        bar = progress_bar((epochs - 1) * per_epoch + last_samples, epoch * per_epoch, f"distill {cfg.student}",
                           "sample", progress and rank == 0, unit_scale=True)
        log = above_bar(log, bar)
        sigterm = StopRequest().__enter__()  # SIGTERM: finish this epoch, checkpoint, stop
        while epoch < stop:
            # ---------------------------------------------------------------------------- EPOCH
            t0 = time.perf_counter()
            perm = np.random.default_rng([cfg.seed, epoch]).permutation(len(data))
            # the training-time randomness (context dropout) of this epoch and rank: ranks draw different masks for
            # their different samples, and a resumed run draws what the uninterrupted one did
            torch.manual_seed(int(np.random.default_rng([cfg.seed, epoch, rank]).integers(2**62)))
            losses = []
            student.train()
            n_samples = last_samples if epoch + 1 == epochs else per_epoch
            n_batches = -(-n_samples // cfg.batch_size)
            last_report = t0  # a progress line inside an epoch at most every REPORT_EVERY_S seconds
            for b in range(n_batches):
                full = perm[b * cfg.batch_size: min((b + 1) * cfg.batch_size, n_samples)]  # the global batch
                idx = full[rank::world]  # this rank's share
                # valid action slots of the whole global batch: every rank divides its KL sum by this count and
                # DDP averages the ranks' gradients, so the update is the one of one process on the global batch
                # (dividing by a rank's own count weighs samples differently when robots' actuator counts differ)
                count = float(table.action_mask[data.robot_id[full]].sum()) / world
                # --------------------------------------------------------------------- STEP
                obs = batch_obs(data, table, norm_state, idx)
                mu_t = torch.from_numpy(data.action_mean[idx])
                std_t = torch.from_numpy(np.where(data.action_std[idx] > 0, data.action_std[idx], 1.0))
                with autocast(cfg.precision, device):
                    mean = model(obs)  # (B, A), padded slots 0
                    loss = gaussian_kl(mu_t, std_t, mean, student.log_std.exp(), obs[OBS_ACTION_MASK], count=count)
                loss = loss.float()  # bf16: the KL may come out of autocast in bfloat16; fp32: unchanged
                if not torch.isfinite(loss):
                    raise TrainingDivergedError(f"distill epoch {epoch} batch {b}: loss is {loss.item()}")
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                gn = torch.nn.utils.clip_grad_norm_(student.parameters(), cfg.max_grad_norm)
                if not torch.isfinite(gn):
                    raise TrainingDivergedError(f"distill epoch {epoch} batch {b}: gradient norm is {gn.item()}")
                optimizer.step()
                logged = loss.detach().clone()
                if world > 1:  # the global batch's mean KL: the mean of the ranks' shares of it
                    torch.distributed.all_reduce(logged)
                    logged /= world
                losses.append(logged.item())
                bar.update(len(full))
                if rank == 0 and b + 1 < n_batches and time.perf_counter() - last_report >= REPORT_EVERY_S:
                    last_report = time.perf_counter()
                    el = last_report - t0
                    eta = el / (b + 1) * (n_batches - b - 1)
                    log(f"[distill] epoch {epoch + 1}/{epochs}: batch {b + 1}/{n_batches}, loss {np.mean(losses):.5f}, "
                        f"{(b + 1) * cfg.batch_size / el:.0f} samples/s, epoch ETA {eta:.0f} s")
            epoch += 1
            dt = time.perf_counter() - t0
            row = {"epoch": epoch, "loss": float(np.mean(losses)), "samples_per_s": n_samples / dt,
                   "time": time.time()}
            # ---------------------------------------------------------------------------- EVAL
            last = epoch == stop
            if rank == 0 and (cfg.eval_robots or cfg.heldout_robots) and (
                    last or (cfg.eval_every and epoch % cfg.eval_every == 0)):
                run = student_run(cfg, student, norm, bounds, out, epoch, _manifest_summary(m))
                for name, robots in (("train", cfg.eval_robots), ("heldout", cfg.heldout_robots)):
                    if robots:
                        res = evaluate_student(run, list(robots), episodes=cfg.eval_episodes)
                        row[f"eval/{name}_return"] = res["mean_return"]
            # ---------------------------------------------------------------------------- LOG
            history.append(row)
            if rank == 0:
                for k, v in row.items():
                    if k not in ("epoch", "time"):
                        writer.add_scalar(k if "/" in k else f"distill/{k}", v, epoch)
                evals = " ".join(f"{k[5:]} {v:.1f}" for k, v in row.items() if k.startswith("eval/"))
                log(f"[distill] epoch {epoch}/{epochs} loss {row['loss']:.5f} {row['samples_per_s']:.0f} samples/s "
                    f"{evals}".rstrip())
                bar.set_postfix_str(f"loss {row['loss']:.5f}", refresh=False)
                rd.append_metrics(row)
            # ---------------------------------------------------------------------------- SAVE
            stopping = sigterm.requested() and epoch < stop  # a collective under torchrun
            if rank == 0 and (epoch % cfg.checkpoint_every == 0 or epoch == epochs or last or stopping):
                extra = norm.to_tensors("obs/") if norm is not None else {}
                save_checkpoint(out, f"epoch_{epoch:05d}", student, optimizer, extra,
                                {"epoch": epoch, "history": history, "done": epoch == epochs,
                                 "torch_rng": torch.get_rng_state().tolist()}, keep=cfg.keep_checkpoints)
            if stopping:
                sigterm.__exit__()
                raise RunStopped(f"stopped by SIGTERM after epoch {epoch}; checkpoint epoch_{epoch:05d} is written. "
                                 f"Resume with: hyperpolicy distill --out {out} --resume")
        if world > 1:
            check_ranks_agree(student.parameters(), out / "ddp_check.json")
    finally:  # also on a failure: the event file is complete (or removed with a failed start's files)
        if bar is not None:
            bar.close()
        if sigterm is not None:
            sigterm.__exit__()
        if writer is not None:
            writer.close()
        shutdown_distributed(started_dist)
    return out


def _teacher_policy_config(manifest: dict) -> dict | None:
    """The teacher's policy config (for the oracle student's size), recorded by ``collect``."""
    return manifest.get("teacher", {}).get("policy_config")


def _manifest_summary(manifest: dict) -> dict:
    """The dataset manifest without its per-chunk and per-robot lists (task, teacher, dimensions)."""
    return {k: v for k, v in manifest.items() if k not in ("chunks", "robots")}


def _saved_config(rd: RunDir) -> DistillConfig:
    raw = rd.require_kind(KIND, "a distillation run")
    raw.pop("policy_config", None)
    raw.pop("policy", None)
    try:
        return DistillConfig.from_dict(raw)
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"{rd.config_path}: invalid distillation config: {e}") from e


def _check_recorded_architecture(rd: RunDir, built) -> None:
    """Refuse to resume a run whose ``config.json`` records a ``policy_config`` other than the one its student and
    ``student_overrides`` build on its data (an edited architecture field), naming the fields."""
    from hyperpolicy.rl.ppo import check_recorded_architecture

    check_recorded_architecture(rd, rd.read_config().get("policy_config"), built)


def _check_saved_data(rd: RunDir, cfg: DistillConfig) -> None:
    """Refuse to resume a run whose recorded dataset is not there (a relative path that runs of older versions
    stored as typed, resolved from another working directory; or a dataset moved away), naming the field."""
    data = Path(cfg.data).expanduser()
    if not (data / "manifest.json").is_file():
        how = (f"a relative path, resolved from the working directory {Path.cwd()}" if not data.is_absolute()
               else "no distillation dataset there now")
        raise CheckpointError(f"{rd.config_path}: data: {cfg.data!r} holds no distillation dataset ({how}); run "
                              f"from the folder the run was started in, or put the dataset back")


def student_run(cfg: DistillConfig, student: StudentPolicy, norm: RunningNormalizer | None, bounds: ContextBounds,
                path: str | Path, epoch: int, manifest: dict) -> Run:
    """A :class:`Run` of a distilled student; ``manifest``: the data manifest summary (task, teacher)."""
    return Run(KIND, cfg, student, norm, bounds, manifest["task"], dict(manifest.get("task_overrides", {})),
               Path(path), epoch, "epoch", {"manifest": manifest})


def load_student(run: str | Path, checkpoint: str | None = None) -> Run:
    """A distillation run's student from its last checkpoint (architecture from ``RUN/config.json``)."""
    rd = RunDir(run)
    cfg = _saved_config(rd)
    raw = rd.read_config()
    if "policy_config" not in raw or "policy" not in raw:
        raise CheckpointError(f"{rd.config_path}: missing field 'policy' or 'policy_config'")
    if raw["policy"] not in POLICIES:
        raise CheckpointError(f"{rd.config_path}: field 'policy' names an unknown policy '{raw['policy']}'")
    try:
        pcfg = config_from_dict(POLICIES[raw["policy"]].config_cls, raw["policy_config"],
                                f"{rd.config_path}: policy_config")
    except (TypeError, ValueError) as e:
        raise CheckpointError(str(e)) from e
    ckpt = load_checkpoint(rd.path if checkpoint is None else rd.checkpoint_path(checkpoint))
    if "log_std" not in ckpt["model"]:
        raise CheckpointError(f"{ckpt['path']}: model.safetensors has no 'log_std'")
    student = StudentPolicy(raw["policy"], pcfg, ckpt["model"]["log_std"])
    load_model_weights(student, ckpt["model"], str(ckpt["path"]), config=pcfg,
                       config_where=f"{rd.config_path} (field policy_config)")
    student.eval()
    norm = RunningNormalizer.from_tensors(ckpt["extra"], "obs/", str(ckpt["path"]))
    manifest_path = rd.path / DATA_MANIFEST
    manifest = (read_json(manifest_path) if manifest_path.exists() else _manifest_summary(read_manifest(cfg.data)))
    return student_run(cfg, student, norm, ContextBounds.load(rd.context_bounds_path), rd.path,
                       int(ckpt["state"]["epoch"]), manifest)


def read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise CheckpointError(f"{path}: unreadable ({e})") from e


def pack_student(run: str | Path, out: str | Path, robots: list[str], heldout: str | Path | None = None,
                 command: str | None = None, summary: dict | None = None, half: bool = False) -> Path:
    """A weights-only copy of a distilled student to ship, as ``pack-run`` packs a PPO run: ``config.json``,
    ``context_bounds.json``, ``data_manifest.json``, the last checkpoint without optimizer state,
    ``training_summary.json`` (the training robots' morphology hashes, ``command``, ``summary``), copies of the
    training ``robots`` in ``robots/`` and the held-out robots as the robot set ``heldout/`` (they must share no
    limb-tree shape with the training robots). ``load_student`` and the HyperDistill pipeline read it as a
    teacher. ``half`` stores the weights in fp16 (half the size; loaded back into float32). Written atomically;
    ``out`` must not exist."""
    import shutil

    from hyperpolicy.morphology.design import load_robots, morphology_hash, topology_key, write_robot_set
    from hyperpolicy.utils.io import atomic_dir

    src, out = RunDir(run), Path(out)
    if out.exists():
        raise FileExistsError(f"{out} already exists")
    loaded = load_student(src.path)
    ckpt = load_checkpoint(src.path)
    train_morphs = [load_robot(f) for f in robots]
    held = load_robots(heldout, "--heldout") if heldout is not None else []
    seen = {topology_key(m): m.name for m in train_morphs}
    same = [f"{m.name} = {seen[topology_key(m)]}" for m in held if topology_key(m) in seen]
    if same:
        raise CheckpointError(f"--heldout {heldout}: {len(same)} robot(s) share a limb-tree shape with a training "
                              f"robot ({'; '.join(same[:3])})")
    with atomic_dir(out) as tmp:
        dst = RunDir(tmp)
        raw = src.read_config()
        kind = raw.pop("kind", KIND)
        dst.write_config(kind, {**raw, "data": "(packed: see data_manifest.json)", "eval_robots": [],
                                "heldout_robots": [], "init_from": None})
        dst.store_robots(robots)  # RUN/robots/: the training robots (the pipeline's training set)
        shutil.copyfile(src.context_bounds_path, dst.context_bounds_path)
        atomic_write_json(tmp / DATA_MANIFEST, loaded.info["manifest"])
        weights = {k: (v.half() if half and v.is_floating_point() else v).contiguous()
                   for k, v in loaded.policy.state_dict().items()}
        save_checkpoint(tmp, ckpt["path"].name, loaded.policy, None, ckpt["extra"], {**ckpt["state"], "done": True},
                        keep=1, weights=weights)
        atomic_write_json(tmp / "training_summary.json", {
            "source_run": portable_path(src.path), "command": command, "kind": KIND,
            "policy": loaded.policy.policy_name,
            "student": loaded.config.student, "epochs": int(ckpt["state"]["epoch"]), **(summary or {}),
            "robots": {m.name: morphology_hash(m) for m in train_morphs},
            "heldout": {m.name: morphology_hash(m) for m in held}})
        if held:
            write_robot_set(tmp / "heldout", held,
                            provenance={"source": portable_path(heldout), "role": "held-out robots"})
        from hyperpolicy.runs.card import write_card

        write_card(tmp)  # README.md: what it is, how it was trained, its evaluation, how to load it
    return out
