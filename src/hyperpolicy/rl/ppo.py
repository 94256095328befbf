"""PPO for universal morphology control: one readable training loop.

    # SETUP    env pool, policy, optimizer, normalisers (or everything from the last checkpoint)
    # ROLLOUT  T steps of N envs; the true final observation bootstraps time-limit truncations
    # UPDATE   GAE, then epochs x minibatches of clipped PPO with KL early stopping
    # LOG      one stdout line per iteration; TensorBoard train/, losses/; a tqdm bar with the ETA on a terminal
    # SAMPLE   balanced robot sampling: p(robot) ~ 1 / EMA(episode length) after the warm-up
    # EVAL     every eval_every iterations: deterministic returns on the training robots (eval/)
    # SAVE     atomic checkpoint every few iterations and at the end

Under ``torchrun --nproc_per_node=W -m hyperpolicy train ...`` every rank steps its own N envs (env slots
rN..rN+N-1 of the run's seed, action noise seeded with seed + 1000r) and the ranks stay one run: the
normalisers see every rank's samples, advantages are normalised over all of them, gradients are averaged
before clipping, KL stopping uses the ranks' mean KL, and rank 0 alone logs and writes (docs/design.md, DDP).

Shapes: T rollout steps, N envs (of this rank), L limbs, J joint slots, A = L*J actions, B minibatch.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from hyperpolicy.envs.locomotion.batched import BatchedLocomotionEnv
from hyperpolicy.envs.locomotion.env import load_robot
from hyperpolicy.envs.normalizer import RunningNormalizer, normalize_obs
from hyperpolicy.keys import OBS_PROPRIO, OBS_STATE_MASK
from hyperpolicy.morphology.features import ContextBounds
from hyperpolicy.policies import ActorCritic, build_policy, make_config
from hyperpolicy.rl.config import PPOConfig, TrainConfig
from hyperpolicy.rl.evaluate import KIND, evaluate_policy, load_train_config, ppo_run
from hyperpolicy.rl.losses import (
    approx_kl,
    compute_gae,
    next_state_values,
    normalize_advantages,
    policy_loss,
    value_loss,
)
from hyperpolicy.runs import (
    CheckpointError,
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
from hyperpolicy.utils.config import json_plain, json_show
from hyperpolicy.utils.dist import (
    average_gradients,
    barrier,
    check_ranks_agree,
    dist_info,
    gather_objects,
    gather_rows,
    global_mean_std,
    init_distributed,
    mean_over_ranks,
    shutdown_distributed,
)
from hyperpolicy.utils.tensors import to_torch


class ReturnNormalizer:
    """Scales rewards by the running std of the discounted return (reference: clip +-10); under torchrun the
    statistics take every rank's returns."""

    def __init__(self, num_envs: int, gamma: float, clip: float = 10.0):
        self.stats = RunningNormalizer((1,), clip=clip)
        self.ret = np.zeros(num_envs)
        self.gamma, self.clip = gamma, clip

    def __call__(self, reward: np.ndarray, done: np.ndarray) -> np.ndarray:
        self.ret = self.ret * self.gamma + reward
        self.stats.update(gather_rows(self.ret[:, None]))
        self.ret[done] = 0.0
        return np.clip(reward / np.sqrt(self.stats.var[0] + 1e-8), -self.clip, self.clip)


def policy_config_for(cfg: TrainConfig, env: BatchedLocomotionEnv):
    """The policy config: preset + overrides, with the env's dimensions filled in."""
    c = env.config
    dims = {"max_limbs": c.max_limbs, "max_joints": c.max_joints,
            "state_dim": env.state_dim, "context_dim": env.context_dim, "heightmap_dim": env.heightmap_dim}
    return make_config(cfg.policy, cfg.preset, **{**dims, **cfg.policy_overrides})


def check_recorded_architecture(rd: RunDir, recorded: dict | None, built) -> None:
    """Refuse to resume a run whose ``config.json`` records a ``policy_config`` other than the one ``built`` from
    its other fields (for a PPO run its policy, preset and ``policy_overrides``): an edited architecture field,
    whose weights do not fit; the message names the fields."""
    if recorded is None:
        return
    if not isinstance(recorded, dict):
        raise CheckpointError(f"{rd.config_path}: field 'policy_config' must be an object")
    own = built.to_dict()
    # fields of both only: a run of an older version records no field added since (nor compares one removed)
    differ = sorted(k for k in set(own) & set(recorded) if json_plain(recorded[k]) != json_plain(own[k]))
    if differ:
        shown = ", ".join(f"{k} = {json_show(recorded[k])} recorded vs {json_show(own[k])} built" for k in differ[:5])
        raise CheckpointError(f"{rd.config_path}: policy_config does not match the architecture that the run's "
                              f"other fields build ({shown}): one of them was edited after the run started, and the "
                              f"checkpoints' weights fit only the architecture it was trained with; restore the edited "
                              f"field")


def _extend_budget(rd: RunDir, cfg: TrainConfig, total_steps: int, main: bool,
                   log: Callable[[str], None]) -> tuple[TrainConfig, PPOConfig]:
    """The run's config with budget ``total_steps`` (rank 0 writes it into ``RUN/config.json``)."""
    import dataclasses

    ppo = dataclasses.replace(cfg.ppo, total_steps=total_steps)
    if main:
        raw = rd.read_config()
        kind = raw.pop("kind", KIND)
        raw["ppo"] = {**raw["ppo"], "total_steps": total_steps}
        rd.write_config(kind, raw)
        log(f"--total-steps: the run's budget is now {total_steps} steps ({ppo.iterations(dist_info()[1])} "
            f"iterations; it was {cfg.ppo.total_steps})")
    return dataclasses.replace(cfg, ppo=ppo), ppo


def fit_context_bounds(cfg: TrainConfig) -> ContextBounds:
    """Context bounds of the training robots: every env of the run (and its zero-shot evaluations)
    scales morphology context with these."""
    task = cfg.task_config
    return ContextBounds.fit([load_robot(r) for r in cfg.robots], task.max_joints, task.absolute_pos)


def make_env(cfg: TrainConfig, bounds: ContextBounds, num_envs: int | None = None, robots=None,
             **kw) -> BatchedLocomotionEnv:
    return BatchedLocomotionEnv(list(robots or cfg.robots), num_envs or cfg.ppo.num_envs, cfg.task_config,
                                num_workers=kw.pop("num_workers", cfg.ppo.num_workers), context_bounds=bounds, **kw)


def lr_at(it: int, cfg, world: int = 1) -> float:
    """Linear warm-up for ``warmup_iters`` then cosine decay to 0 over the remaining iterations (of ``world``
    ranks)."""
    if it < cfg.warmup_iters:
        return cfg.lr * (it + 1) / cfg.warmup_iters
    if not cfg.cosine:
        return cfg.lr
    progress = (it - cfg.warmup_iters) / max(1, cfg.iterations(world) - cfg.warmup_iters)
    return cfg.lr * 0.5 * (1 + math.cos(math.pi * min(1.0, progress)))


def train(cfg: TrainConfig, out: str | Path, resume: bool = False, log: Callable[[str], None] = print,
          max_iterations: int | None = None, checkpoint: str | None = None, progress: bool = True,
          total_steps: int | None = None) -> Path:
    """Train ``cfg`` into run directory ``out``; returns it. ``resume`` continues from its newest intact
    checkpoint (or from ``checkpoint``, a name in ``RUN/checkpoints``), with the config saved in the run;
    ``total_steps`` (with ``resume``) gives the run a new budget. A resume changes nothing of the run (newer
    checkpoints set aside, metrics rows dropped, the budget in ``config.json``) before the checkpoint, the recorded
    architecture and the env state have all loaded.
    ``progress``: a tqdm bar over the iterations with the ETA on stderr while it is a terminal
    (:func:`progress_bar`; the per-iteration log lines are the same either way).
    Rank 0 holds the run folder's lock throughout (:func:`training_run`: a new run that fails before its first
    checkpoint leaves nothing behind, and takes over a folder that such a failure left); SIGTERM ends the run after
    the current iteration with a checkpoint (:class:`RunStopped`)."""
    if int(os.environ.get("RANK", "0")) != 0:  # torchrun: rank 0 alone writes (and locks) the run
        return _train(cfg, out, resume, log, max_iterations, checkpoint, False, total_steps)
    with training_run(out, "PPO run", resume, log):
        return _train(cfg, out, resume, log, max_iterations, checkpoint, progress, total_steps)


def progress_bar(total: int, initial: int, desc: str, unit: str, enabled: bool, **kw) -> tqdm:
    """The trainers' tqdm bar (with its ETA) on stderr: shown when ``enabled`` and stderr is a terminal; never in
    a log file, whose lines say how far the run is (tqdm's ``disable=None``, as ``robots generate`` does). It does
    not stay on the screen once closed: the log lines do."""
    return tqdm(total=total, initial=initial, desc=desc, unit=unit, disable=None if enabled else True,
                leave=False, dynamic_ncols=True, **kw)


def above_bar(log: Callable[[str], None], bar: tqdm) -> Callable[[str], None]:
    """``log`` writing above ``bar`` while it is shown (clear the bar, write the line, draw the bar again)."""
    if bar.disable:
        return log

    def write(msg: str) -> None:
        with tqdm.external_write_mode():
            log(msg)

    return write


def _train(cfg: TrainConfig, out: str | Path, resume: bool, log: Callable[[str], None],
           max_iterations: int | None, checkpoint: str | None, progress: bool, total_steps: int | None = None) -> Path:
    from torch.utils.tensorboard import SummaryWriter

    rd = RunDir(out)
    out = rd.path
    p = cfg.ppo
    started_dist = init_distributed()  # under torchrun; a single process is rank 0 of 1
    rank, world = dist_info()
    main = rank == 0  # rank 0 alone logs and writes the run
    if not main:
        log = _silent
    # ---------------------------------------------------------------------------------- SETUP
    if resume:
        saved, saved_policy = load_train_config(rd)  # the architecture comes from the run, never from flags
        if saved.to_dict() != cfg.to_dict():
            log(f"resume: using the config saved in {rd.config_path}")
        cfg, p = saved, saved.ppo
        ckpt = load_checkpoint(out, checkpoint, log=log)
    elif rd.has_checkpoint():  # (rank 0 checked it, and took over a failed start, in training_run)
        raise FileExistsError(f"{out} already holds a run; pass --resume to continue it or choose another --out")
    torch.manual_seed(cfg.seed)  # the same initial policy on every rank
    bounds = ContextBounds.load(rd.context_bounds_path) if resume else fit_context_bounds(cfg)
    env = make_env(cfg, bounds)
    policy: ActorCritic = build_policy(cfg.policy, policy_config_for(cfg, env))
    if resume:
        check_recorded_architecture(rd, saved_policy, policy.config)
    optimizer = torch.optim.Adam(policy.parameters(), lr=p.lr, eps=p.adam_eps)
    obs_norm = RunningNormalizer(env.observation_shape(OBS_PROPRIO), clip=10.0)
    ret_norm = ReturnNormalizer(p.num_envs, p.gamma)
    ep_len_ema = np.full(env.pool_size, np.nan)
    start_it, global_step = 0, 0
    recent_returns: list[float] = []  # the last 100 episode returns (mean_return), checkpointed
    seed = cfg.seed + 1000 * rank  # this rank's action noise and minibatch order (rank 0: the run's seed)
    rng = np.random.default_rng(seed)
    torch_gen = torch.Generator().manual_seed(seed)
    obs, _ = env.reset(seed=cfg.seed, first_slot=rank * p.num_envs)
    if not resume and cfg.init_weights is not None:
        obs_norm = _init_weights(policy, cfg.init_weights, obs_norm)
    if resume:
        load_model_weights(policy, ckpt["model"], str(ckpt["path"]), config=policy.config,
                           config_where=f"{rd.config_path} (fields policy, preset, policy_overrides)")
        if ckpt["optimizer_groups"]:
            optimizer_from_tensors(optimizer, ckpt["optimizer"], ckpt["optimizer_groups"])
        else:  # a packed run (rl.evaluate.pack_run) ships weights only
            log(f"{ckpt['path']}: no optimizer state (a packed run); Adam starts afresh")
        st = ckpt["state"]
        start_it, global_step = st["iteration"], st["global_step"]
        obs_norm = RunningNormalizer.from_tensors(ckpt["extra"], "obs/", str(ckpt["path"])) or obs_norm
        ret_norm.stats = RunningNormalizer.from_tensors(ckpt["extra"], "ret/", str(ckpt["path"])) or ret_norm.stats
        mine, mine_extra = _rank_entries(ckpt, rank, world)  # this rank's envs and generators
        ret_norm.ret = mine_extra["ret_running"].numpy().astype(np.float64)
        ep_len_ema = ckpt["extra"]["ep_len_ema"].numpy().astype(np.float64)
        if "recent_returns" in ckpt["extra"]:  # absent in checkpoints written before it was saved
            recent_returns = ckpt["extra"]["recent_returns"].numpy().astype(np.float64).tolist()
        rng.bit_generator.state = mine["numpy_rng"]
        torch_gen.set_state(mine_extra["torch_rng"])
        env.set_state(mine["env"])
        obs = env.current_observation()
        if not np.isnan(ep_len_ema).all() and p.balanced_sampling and start_it >= p.balance_warmup_iters:
            env.set_sampling_weights(_balanced_weights(ep_len_ema))
    barrier()  # every rank has read the run and its checkpoint before rank 0 changes it
    if resume and total_steps is not None and total_steps != p.total_steps:
        cfg, p = _extend_budget(rd, cfg, total_steps, main, log)
    if resume and main:
        set_aside = rd.set_aside_checkpoints_after(ckpt["path"].name)  # the next save writes their names again
        if set_aside:
            log(f"resume from {ckpt['path'].name}: set aside the newer checkpoint(s) {', '.join(set_aside)}")
        rd.truncate_metrics(ckpt["state"]["iteration"])  # rows the interrupted process logged after it
    if resume:
        log(f"resumed {out} at iteration {start_it} ({global_step} steps)")
    elif main:
        # the run keeps copies of its robots, named relative to it: it still resolves them after it moves
        rd.write_config(KIND, {**cfg.to_dict(), "robots": rd.store_robots(cfg.robots),
                               "policy_config": policy.config.to_dict()})
        bounds.save(rd.context_bounds_path)
    writer = SummaryWriter(str(rd.tb_dir), purge_step=global_step if resume else None) if main else _NoWriter()
    n_params = sum(x.numel() for x in policy.parameters())
    n_iters = p.iterations(world)  # total_steps is the budget of all ranks together
    log(f"{cfg.policy} ({n_params / 1e6:.2f}M params) on {cfg.task}, {env.pool_size} robots, {p.num_envs} envs"
        f"{f' x {world} ranks' if world > 1 else ''}, {n_iters} iterations x {p.batch_size * world} steps")
    T, N = p.rollout_steps, p.num_envs
    # threads: acting on N envs is small ops, run on one thread so that the env workers keep the other cores;
    # the update uses the torch thread count the caller set (docs/design.md, "Threads and workers")
    update_threads = torch.get_num_threads()
    # the update's forward pass, compiled on request (the module itself stays eager: its state_dict, acting)
    evaluate = torch.compile(policy.evaluate) if p.compile else policy.evaluate
    end_it = n_iters if max_iterations is None else min(n_iters, start_it + max_iterations)
    t_train = time.perf_counter()
    bar = progress_bar(n_iters, start_it, f"ppo {cfg.policy}", "it", progress and main)
    log = above_bar(log, bar)

    stop = StopRequest().__enter__()  # SIGTERM: finish this iteration, checkpoint, stop
    try:
        for it in range(start_it, end_it):
            t0 = time.perf_counter()
            lr = lr_at(it, p, world)
            for group in optimizer.param_groups:
                group["lr"] = lr
            # ------------------------------------------------------------------------ ROLLOUT
            torch.set_num_threads(1)
            resample = bool(getattr(policy.config, "resample_dropout", False))
            policy.train(resample)  # reference behaviour: dropout on while acting (thesis A.3)
            buf: dict[str, list] = {"obs": [], "actions": [], "logp": [], "values": [], "rewards": [],
                                    "final_values": [], "terminated": [], "dones": []}
            episodes = []
            norm = obs_norm if p.normalize_obs else None
            for t in range(T):
                if p.normalize_obs:  # with every rank's observations: the ranks' normalisers stay identical
                    obs_norm.update(gather_rows(obs[OBS_PROPRIO]), gather_rows(obs[OBS_STATE_MASK]))
                o = to_torch(normalize_obs(obs, norm))
                actions, logp, value = policy.act(o, generator=torch_gen)
                obs, reward, terminated, truncated, info = env.step(actions.numpy())
                done = info["done"]
                # V(s_{t+1}) where the episode ended: from its true final observation (bootstraps time-limit
                # truncations). Elsewhere s_{t+1} is the next step's state, whose value act() computes there.
                final_value = torch.zeros(N)
                if done.any():
                    ended = np.flatnonzero(done)
                    final = to_torch(normalize_obs({k: v[ended] for k, v in info["final_obs"].items()}, norm))
                    with torch.no_grad():
                        final_value[ended] = policy.value(final)
                scaled = ret_norm(reward, done) if p.normalize_reward else reward
                buf["obs"].append(o)
                buf["actions"].append(actions)
                buf["logp"].append(logp)
                buf["values"].append(value)
                buf["final_values"].append(final_value)
                buf["rewards"].append(torch.as_tensor(scaled, dtype=torch.float32))
                buf["terminated"].append(torch.as_tensor(terminated))
                buf["dones"].append(torch.as_tensor(done))
                for i in np.flatnonzero(done):
                    episodes.append((t, int(i), int(info["episode_robot"][i]), float(info["episode_return"][i]),
                                     int(info["episode_length"][i])))
            episodes = _all_episodes(episodes, N)  # (robot, return, length) of every rank's envs
            global_step += T * N * world
            rollout_time = time.perf_counter() - t0
            with torch.no_grad():  # V(s_T) of the envs still running: the bootstrap of the last step
                last_value = policy.value(to_torch(normalize_obs(obs, norm)))
            # --------------------------------------------------------------------------- UPDATE
            torch.set_num_threads(update_threads)
            stack = {k: torch.stack(v) for k, v in buf.items() if k != "obs"}  # (T, N, ...)
            next_values = next_state_values(stack["values"], stack["final_values"], stack["dones"], last_value)
            adv, returns = compute_gae(stack["rewards"], stack["values"], next_values,
                                       stack["terminated"], stack["dones"], p.gamma, p.lam)
            flat_obs = {k: torch.stack([o[k] for o in buf["obs"]]).flatten(0, 1) for k in buf["obs"][0]}  # (T*N, ...)
            adv = adv.flatten()
            flat = {"actions": stack["actions"].flatten(0, 1), "logp": stack["logp"].flatten(0, 1),
                    "values": stack["values"].flatten(0, 1), "returns": returns.flatten(),
                    "adv": normalize_advantages(adv, mean_std=global_mean_std(adv) if world > 1 else None)}
            stats, stopped, n_updates = ppo_update(policy, optimizer, flat_obs, flat, p, torch_gen, it,
                                                   rd.checkpoints_dir, evaluate,
                                                   value_only=it < p.critic_warmup_iters)
            # ------------------------------------------------------------------------------ LOG
            for robot, ret, length in episodes:
                recent_returns.append(ret)
                a = p.ema_alpha
                ep_len_ema[robot] = length if np.isnan(ep_len_ema[robot]) else (1 - a) * ep_len_ema[robot] + a * length
            recent_returns = recent_returns[-100:]
            dt = time.perf_counter() - t0
            mean = {k: float(np.mean(v)) if v else float("nan") for k, v in stats.items()}
            mean_ret = float(np.mean(recent_returns)) if recent_returns else float("nan")
            row = {"iteration": it + 1, "global_step": global_step, "steps_per_s": T * N * world / dt,
                   "rollout_steps_per_s": T * N * world / rollout_time, "lr": lr, "kl": mean["kl"],
                   "clipfrac": mean["clipfrac"], "policy_loss": mean["pg"], "value_loss": mean["vf"],
                   "entropy": mean["entropy"], "episodes": len(episodes), "mean_return": mean_ret,
                   "kl_stopped": stopped, "updates": n_updates}
            log(f"it {it + 1:4d}/{n_iters} step {global_step:8d} | {row['steps_per_s']:6.0f} steps/s "
                f"| kl {mean['kl']:.4f} clip {mean['clipfrac']:.3f}{' (KL stop)' if stopped else ''} "
                f"| return {mean_ret:8.1f} ({len(episodes)} eps) "
                f"| ETA {_eta(t_train, it + 1 - start_it, end_it - it - 1)}")
            bar.set_postfix_str(f"return {mean_ret:.1f}", refresh=False)
            bar.update(1)
            for k in ("steps_per_s", "lr", "mean_return"):
                writer.add_scalar(f"train/{k}", row[k], global_step)
            for k in ("policy_loss", "value_loss", "kl", "clipfrac", "entropy"):
                writer.add_scalar(f"losses/{k}", row[k], global_step)
            # --------------------------------------------------------------------------- SAMPLE
            if p.balanced_sampling and it + 1 >= p.balance_warmup_iters and not np.isnan(ep_len_ema).all():
                env.set_sampling_weights(_balanced_weights(ep_len_ema))
            # ----------------------------------------------------------------------------- EVAL
            if main and p.eval_every and (it + 1) % p.eval_every == 0:
                policy.eval()  # the next rollout sets the mode again
                current = ppo_run(cfg, policy, obs_norm if p.normalize_obs else None, bounds, out, it + 1)
                ev = evaluate_policy(current, list(cfg.robots), episodes=1, deterministic=True)
                writer.add_scalar("eval/mean_return", ev["mean_return"], global_step)
                writer.add_scalar("eval/mean_length", ev["mean_length"], global_step)
                row.update(eval_mean_return=ev["mean_return"], eval_mean_length=ev["mean_length"])
                log(f"eval  it {it + 1}: mean return {ev['mean_return']:.1f}, length {ev['mean_length']:.0f}")
            if main:
                rd.append_metrics(row)
            # ----------------------------------------------------------------------------- SAVE
            stopping = stop.requested()  # a collective under torchrun: the ranks stop together
            if (it + 1) % p.checkpoint_every == 0 or it + 1 == end_it or stopping:
                # every rank's envs and generators (rank 0's under the single-process names): exact --resume
                ranks = gather_objects(({"numpy_rng": rng.bit_generator.state, "env": env.get_state()},
                                        {"ret_running": ret_norm.ret, "torch_rng": torch_gen.get_state()}))
                extra = {"ep_len_ema": ep_len_ema, **ranks[0][1],
                         "recent_returns": np.asarray(recent_returns, np.float64)}
                extra.update(obs_norm.to_tensors("obs/"))
                extra.update(ret_norm.stats.to_tensors("ret/"))
                state = {"iteration": it + 1, "global_step": global_step, "done": it + 1 == n_iters, **ranks[0][0]}
                if world > 1:
                    state.update(world_size=world, ranks={str(r): ranks[r][0] for r in range(1, world)})
                    extra.update({f"rank{r}/{k}": v for r in range(1, world) for k, v in ranks[r][1].items()})
                if main:
                    save_checkpoint(out, f"iter_{it + 1:06d}", policy, optimizer, extra, state,
                                    keep=p.keep_checkpoints)
            if stopping and it + 1 < end_it:
                barrier()
                raise RunStopped(f"stopped by SIGTERM after iteration {it + 1} ({global_step} steps); checkpoint "
                                 f"iter_{it + 1:06d} is written. Resume with: hyperpolicy train --out {out} --resume")
        # the ranks trained one policy: parameters and normalisers must be identical (recorded in ddp_check.json)
        check_ranks_agree([*policy.parameters(), *map(torch.as_tensor, (obs_norm.mean, obs_norm.var, obs_norm.count,
                                                   ret_norm.stats.mean, ret_norm.stats.var))],
                          out / "ddp_check.json")
    finally:
        bar.close()
        stop.__exit__()
        torch.set_num_threads(update_threads)
        writer.close()
        env.close()
        shutdown_distributed(started_dist)
    return out


def ppo_update(policy: ActorCritic, optimizer: torch.optim.Optimizer, flat_obs: dict[str, torch.Tensor],
               flat: dict[str, torch.Tensor], p: PPOConfig, generator: torch.Generator, it: int,
               checkpoints_dir: Path, evaluate: Callable | None = None, value_only: bool = False
               ) -> tuple[dict[str, list[float]], bool, int]:
    """``p.epochs`` passes of clipped PPO over this rank's batch in minibatches of ``p.minibatch_size``, with
    KL early stopping. ``flat_obs``/``flat``: (T*N, ...) observations and actions, logp, values, adv
    (normalised), returns. Under torchrun every rank runs it on its own batch: the gradients are averaged
    before clipping, and KL stopping and the divergence check use the ranks' means, so every rank takes the
    same steps: those of one process whose minibatches are the union of the ranks' minibatches.
    ``evaluate``: ``policy.evaluate`` or a compiled version of it (``PPOConfig.compile``). ``value_only``: the
    loss is the value loss alone (``PPOConfig.critic_warmup_iters``): the actor's gradients are 0 and Adam leaves
    it where it is.
    Returns (per-minibatch pg, vf, kl, clipfrac, entropy: the ranks' means; KL-stopped; updates applied)."""
    evaluate = evaluate or policy.evaluate
    policy.train()
    stats: dict[str, list[float]] = {"pg": [], "vf": [], "kl": [], "clipfrac": [], "entropy": []}
    n = len(flat["adv"])
    for _epoch in range(p.epochs):
        perm = torch.randperm(n, generator=generator)
        for start in range(0, n, p.minibatch_size):
            mb = perm[start:start + p.minibatch_size]
            mb_obs = {k: v[mb] for k, v in flat_obs.items()}
            logp, entropy, v = evaluate(mb_obs, flat["actions"][mb])
            pg, clipfrac = policy_loss(logp, flat["logp"][mb], flat["adv"][mb], p.clip)
            vf = value_loss(v, flat["values"][mb], flat["returns"][mb], p.value_clip)
            ent = entropy.mean()
            loss = p.vf_coef * vf if value_only else pg + p.vf_coef * vf - p.ent_coef * ent
            # the global minibatch's means: every rank decides KL stopping and divergence alike
            kl, m_pg, m_vf, m_clip, m_ent, m_loss = mean_over_ranks(
                approx_kl(flat["logp"][mb], logp), pg, vf, clipfrac, ent, loss)
            if p.target_kl is not None and kl.item() > p.target_kl:
                return stats, True, len(stats["kl"])  # KL early stopping: before applying this minibatch
            if not torch.isfinite(m_loss):
                raise TrainingDivergedError(
                    f"iteration {it}: non-finite loss (policy {m_pg.item()}, value {m_vf.item()}); stopping")
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            average_gradients(policy.parameters())  # no-op in a single process
            grad_norm = torch.nn.utils.clip_grad_norm_(policy.parameters(), p.max_grad_norm)
            if not torch.isfinite(grad_norm):
                raise TrainingDivergedError(f"iteration {it}: non-finite gradient norm; stopping")
            optimizer.step()
            for k, val in (("pg", m_pg), ("vf", m_vf), ("kl", kl), ("clipfrac", m_clip), ("entropy", m_ent)):
                stats[k].append(val.item())
    return stats, False, len(stats["kl"])


class _NoWriter:
    """The TensorBoard writer of ranks other than 0: writes nothing."""

    def add_scalar(self, *args, **kwargs) -> None:
        pass

    def close(self) -> None:
        pass


def _silent(msg: str) -> None:
    """The log of ranks other than 0."""


def _all_episodes(episodes: list[tuple[int, int, int, float, int]], num_envs: int) -> list[tuple[int, float, int]]:
    """Every rank's finished episodes (step, env, robot, return, length) as (robot, return, length), in the
    order one process stepping all ranks' envs sees them: by step, then by env slot rank * num_envs + env."""
    ranked = [(t, r * num_envs + i, *ep) for r, eps in enumerate(gather_objects(episodes)) for t, i, *ep in eps]
    return [(robot, ret, length) for _, _, robot, ret, length in sorted(ranked, key=lambda e: e[:2])]


def _rank_entries(ckpt: dict, rank: int, world: int) -> tuple[dict, dict]:
    """(state, extra tensors) of ``rank`` in a checkpoint: its env state and numpy rng, its running returns and
    torch generator. Rank 0's are the checkpoint's own entries (those of a single-process run)."""
    saved = int(ckpt["state"].get("world_size", 1))
    if saved != world:
        raise CheckpointError(f"{ckpt['path']}: written by {saved} rank(s), resumed with {world}: resume it with "
                              f"{'one process' if saved == 1 else f'torchrun --nproc_per_node={saved}'}")
    if rank == 0:
        return ckpt["state"], ckpt["extra"]
    prefix = f"rank{rank}/"
    return (ckpt["state"]["ranks"][str(rank)],
            {k[len(prefix):]: v for k, v in ckpt["extra"].items() if k.startswith(prefix)})


def train_or_resume(cfg: TrainConfig, out: str | Path, log: Callable[[str], None] = print) -> Path:
    """Train PPO config ``cfg`` into ``out``: reuse a finished run, resume an unfinished one, restart one that
    stopped before its first checkpoint (a new run takes such a folder over: :func:`training_run`)."""
    rd = RunDir(out)
    if rd.is_complete():
        log(f"{out}: already trained ({rd.last_state()['iteration']} iterations), reusing it")
        return out
    return train(cfg, out, resume=rd.last_checkpoint() is not None, log=log)


def _init_weights(policy: ActorCritic, path: str, obs_norm: RunningNormalizer) -> RunningNormalizer:
    """Load ``TrainConfig.init_weights`` into a new run's policy; returns its normaliser (or ``obs_norm``)."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    try:
        tensors = load_file(path)
    except FileNotFoundError as e:
        raise CheckpointError(f"init_weights {path}: no such file") from e
    except (SafetensorError, OSError, ValueError) as e:
        raise CheckpointError(f"init_weights {path}: unreadable or truncated ({e})") from e
    weights = {k: v.float() for k, v in tensors.items() if not k.startswith("obs/")}
    if any(not torch.isfinite(v).all() for v in weights.values()):
        raise CheckpointError(f"init_weights {path}: non-finite weights")
    load_model_weights(policy, weights, f"init_weights {path}", expected=weights)
    norm = RunningNormalizer.from_tensors(tensors, "obs/", f"init_weights {path}")
    if norm is not None and norm.shape != obs_norm.shape:
        raise CheckpointError(f"init_weights {path}: normaliser of shape {norm.shape}, the env's is {obs_norm.shape}")
    return norm or obs_norm


def _eta(t_start: float, done: int, left: int) -> str:
    """Remaining time at the mean pace so far, as h:mm:ss."""
    s = int((time.perf_counter() - t_start) / max(done, 1) * left)
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


def _balanced_weights(ep_len_ema: np.ndarray) -> np.ndarray:
    """p(robot) proportional to 1 / EMA(episode length); unseen robots get the largest weight."""
    inv = 1.0 / np.maximum(ep_len_ema, 1.0)
    inv = np.where(np.isnan(inv), np.nanmax(inv) if not np.isnan(inv).all() else 1.0, inv)
    return inv / inv.sum()
