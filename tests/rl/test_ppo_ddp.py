"""PPO under torchrun: two gloo ranks on CPU train one policy (issue 10 section 6).

What is compared, and why not more: two ranks cannot reproduce one process with twice the envs step for
step, because each rank draws its action noise from its own generator (seed + 1000 * rank) and one process
draws all of it from one. So the checks are:

- the env slots: rank r's N envs start exactly as envs rN..rN+N-1 of one process with 2N envs;
- the update: on one fixed buffer (real env observations and policy actions, random advantages and
  returns), ``ppo_update`` on two ranks holding half of the envs each equals ``ppo_update`` in one process
  on all of them, to 1e-5, with advantage normalisation over both halves, averaged gradients and KL
  stopping on the ranks' mean KL;
- a real run of ``torchrun --nproc_per_node=2 -m hyperpolicy train``: the ranks end with identical
  parameters and normalisers (a checksum per rank, ``ddp_check.json``), the normalisers counted both ranks'
  samples, rank 0 alone logs, and ``--resume`` continues it to exactly the weights of the uninterrupted run.
"""

from __future__ import annotations

import copy
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from hyperpolicy.policies import build_policy
from hyperpolicy.rl.config import PPOConfig, TrainConfig
from hyperpolicy.rl.evaluate import load_train_config
from hyperpolicy.rl.losses import normalize_advantages
from hyperpolicy.rl.ppo import fit_context_bounds, make_env, policy_config_for, ppo_update, train
from hyperpolicy.runs import RunDir
from hyperpolicy.runs.checkpoint import CheckpointError, resolve
from hyperpolicy.utils.tensors import to_torch

T, N = 8, 2  # rollout steps, envs per rank
WORKER = Path(__file__).with_name("ddp_update_worker.py")
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}


def _torchrun(*args: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", *args]
    return subprocess.run(cmd, capture_output=True, text=True, env=ENV, timeout=300)


@pytest.fixture(scope="module")
def robot_dir(robot_files, tmp_path_factory):
    d = tmp_path_factory.mktemp("robots")
    for f in robot_files[:2]:
        shutil.copy(f, d)
    return d


def _config(robot_dir, num_envs=N) -> TrainConfig:
    return TrainConfig(policy="mlp", task="flat", robots=tuple(sorted(str(f) for f in robot_dir.glob("*.xml"))),
                       seed=5, policy_overrides={"hidden": (32,)}, task_overrides={"episode_length": 10},
                       ppo=PPOConfig(num_envs=num_envs, rollout_steps=T, num_workers=0))


def test_rank_env_slots_continue_the_single_process_slots(robot_dir):
    cfg = _config(robot_dir)
    bounds = fit_context_bounds(cfg)
    one, rank1 = make_env(cfg, bounds, num_envs=2 * N), make_env(cfg, bounds, num_envs=N)
    try:
        all_obs, _ = one.reset(seed=cfg.seed)
        mine, _ = rank1.reset(seed=cfg.seed, first_slot=N)
        rank0, _ = rank1.reset(seed=cfg.seed)
        for k in all_obs:
            np.testing.assert_array_equal(mine[k], all_obs[k][N:])
            np.testing.assert_array_equal(rank0[k], all_obs[k][:N])
        assert not np.array_equal(mine["proprioceptive"], rank0["proprioceptive"])
    finally:
        one.close()
        rank1.close()


def _buffer(cfg: TrainConfig, tmp_path: Path, ppo: dict) -> tuple[Path, dict, torch.nn.Module]:
    """One (T, 2N) buffer: env observations and the policy's actions, random advantages and returns."""
    env = make_env(cfg, fit_context_bounds(cfg), num_envs=2 * N)
    torch.manual_seed(0)
    pcfg = policy_config_for(cfg, env)
    policy = build_policy("mlp", pcfg)
    gen = torch.Generator().manual_seed(0)
    obs, _ = env.reset(seed=0)
    steps: dict[str, list] = {"obs": [], "actions": [], "logp": [], "values": []}
    for _ in range(T):
        o = to_torch(obs)
        with torch.no_grad():
            a, logp, v = policy.act(o, generator=gen)
        for k, x in zip(steps, (o, a, logp, v)):
            steps[k].append(x)
        obs, *_ = env.step(a.numpy())
    env.close()
    buf = {"obs": {k: torch.stack([o[k] for o in steps["obs"]]) for k in steps["obs"][0]},  # (T, 2N, ...)
           **{k: torch.stack(steps[k]) for k in ("actions", "logp", "values")}}
    # not zero-mean, not unit std; with this sign the updates lower the sampled actions' logp (approx KL > 0)
    buf["adv"] = -1 - 3 * torch.randn(T, 2 * N, generator=gen)
    buf["returns"] = buf["values"] + torch.randn(T, 2 * N, generator=gen)
    payload = tmp_path / "buffer.pt"
    torch.save({**buf, "policy": "mlp", "policy_config": pcfg.to_dict(), "state_dict": policy.state_dict(),
                "lr": 3e-3, "ppo": ppo, "num_envs": 2 * N}, payload)
    return payload, buf, policy


def _one_process(buf: dict, policy: torch.nn.Module, ppo: dict) -> tuple[dict, dict]:
    policy = copy.deepcopy(policy)
    optimizer = torch.optim.Adam(policy.parameters(), lr=3e-3)
    flat = {k: buf[k].flatten(0, 1) for k in ("actions", "logp", "values", "returns")}
    flat["adv"] = normalize_advantages(buf["adv"].flatten())
    stats, stopped, n = ppo_update(policy, optimizer, {k: v.flatten(0, 1) for k, v in buf["obs"].items()}, flat,
                                   PPOConfig(**{**ppo, "minibatch_size": 2 * ppo["minibatch_size"]}),
                                   torch.Generator().manual_seed(0), 0, Path("."))
    return policy.state_dict(), {"stats": stats, "stopped": stopped, "updates": n}


@pytest.mark.parametrize("target_kl", [None, "between"])
def test_ddp_update_over_two_halves_equals_one_process_over_the_whole(robot_dir, tmp_path, target_kl):
    """Each rank's minibatch is its whole half (minibatch_size = T*N), the single process's the whole buffer
    (2*T*N): then both see the same samples per step, in any order. 3 epochs = 3 Adam steps (target_kl None),
    or KL stopping set below the KL before the 2nd step, which must stop both after 1."""
    ppo = {"epochs": 3, "minibatch_size": T * N, "target_kl": None, "num_envs": N, "rollout_steps": T}
    cfg = _config(robot_dir)
    payload, buf, policy = _buffer(cfg, tmp_path, ppo)
    if target_kl == "between":
        kls = _one_process(buf, policy, ppo)[1]["stats"]["kl"]  # KL before each of the 3 steps: 0, k1, k2
        assert abs(kls[0]) < 1e-6 and kls[1] > 0, kls
        ppo["target_kl"] = kls[1] / 2  # exceeded before the 2nd step: both stop after 1
        torch.save({**torch.load(payload, weights_only=True), "ppo": ppo}, payload)
    want, info = _one_process(buf, policy, ppo)
    assert info["updates"] == (3 if target_kl is None else 1) and info["stopped"] == (target_kl is not None)
    proc = _torchrun(str(WORKER), str(payload), str(tmp_path))
    assert proc.returncode == 0, proc.stderr[-3000:]
    r0, r1 = (torch.load(tmp_path / f"rank{r}.pt", weights_only=True) for r in (0, 1))
    assert r0["world"] == 2 and r0["check_fails"] and r1["check_fails"]
    for k in want:
        assert torch.equal(r0["state_dict"][k], r1["state_dict"][k]), f"ranks differ in {k}"
    init = torch.load(payload, weights_only=True)["state_dict"]
    moved = max((want[k] - init[k]).abs().max().item() for k in want)
    diff = max((r0["state_dict"][k] - want[k]).abs().max().item() for k in want)
    assert moved > 1e-3 and diff < 1e-5, (diff, moved)
    assert (r0["updates"], r0["stopped"]) == (info["updates"], info["stopped"])
    for k, v in info["stats"].items():  # the logged statistics are those of the union's minibatches
        np.testing.assert_allclose(r0["stats"][k], v, rtol=1e-4, atol=1e-6, err_msg=k)


def _train_args(out: Path, robot_dir: Path, total_steps: int) -> list[str]:
    return ["-m", "hyperpolicy", "train", "--policy", "mlp", "--robots", str(robot_dir), "--out", str(out),
            "--seed", "5", "--policy-config", '{"hidden": [32]}', "--task-config", '{"episode_length": 10}',
            "--num-envs", str(N), "--rollout-steps", str(T), "--epochs", "2", "--minibatch-size", str(T),
            "--total-steps", str(total_steps), "--num-workers", "0", "--cosine", "off", "--warmup-iters", "1",
            "--checkpoint-every", "1", "--eval-every", "2"]


@pytest.fixture(scope="module")
def ddp_run(robot_dir, tmp_path_factory):
    """Two ranks, two iterations of 2 x 2 envs x 8 steps (total_steps 64 is the budget of both)."""
    out = tmp_path_factory.mktemp("ddp") / "run"
    proc = _torchrun(*_train_args(out, robot_dir, 2 * 2 * N * T))
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out, proc


def test_two_ranks_train_one_policy_and_rank_0_alone_writes(ddp_run):
    out, proc = ddp_run
    check = json.loads((out / "ddp_check.json").read_text())
    assert check["world_size"] == 2 and check["checksums"][0] == check["checksums"][1]
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["global_step"] for r in rows] == [2 * N * T, 4 * N * T]  # both ranks' steps
    assert "eval_mean_return" in rows[1] and "eval_mean_return" not in rows[0]  # rank 0 evaluates
    assert sum(r["episodes"] for r in rows) >= 2 * N  # each env of both ranks ends a 10-step episode in 16 steps
    lines = proc.stdout.splitlines()
    assert sum(line.startswith("it    1/2") for line in lines) == 1, proc.stdout  # rank 1 prints nothing
    assert sum(line.startswith("run written to") for line in lines) == 1
    extra = load_file(str(resolve(out) / "extra.safetensors"))
    # every always-present state entry was counted once per env and step of both ranks
    assert extra["obs/count"].max().item() == 2 * 2 * N * T
    assert extra["ret/count"].item() == 2 * 2 * N * T
    state = json.loads((resolve(out) / "state.json").read_text())
    assert state["world_size"] == 2 and set(state["ranks"]) == {"1"}
    assert state["ranks"]["1"]["env"] != state["env"]
    assert "rank1/torch_rng" in extra and "rank1/ret_running" in extra
    assert not torch.equal(extra["rank1/torch_rng"], extra["torch_rng"])


def test_resume_under_torchrun_reproduces_the_uninterrupted_run(ddp_run, robot_dir, tmp_path):
    out, _ = ddp_run
    run = tmp_path / "run"
    proc = _torchrun(*_train_args(run, robot_dir, 2 * N * T))  # one iteration
    assert proc.returncode == 0, proc.stderr[-3000:]
    proc = _torchrun("-m", "hyperpolicy", "train", "--out", str(run), "--resume", "--total-steps", str(4 * N * T))
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "resumed" in proc.stdout
    a, b = (load_file(str(resolve(r) / "model.safetensors")) for r in (out, run))
    for k in a:
        assert torch.equal(a[k], b[k]), f"{k} differs after resume under torchrun"
    ea, eb = (load_file(str(resolve(r) / "extra.safetensors")) for r in (out, run))
    for k in ("obs/mean", "obs/var", "ret/var", "rank1/torch_rng", "rank1/ret_running"):
        assert torch.equal(ea[k], eb[k]), k
    check = json.loads((run / "ddp_check.json").read_text())
    assert check["checksums"][0] == check["checksums"][1]


def test_a_two_rank_checkpoint_refuses_one_process(ddp_run, tmp_path):
    out, _ = ddp_run
    moved = tmp_path / "copy"
    shutil.copytree(out, moved)
    with pytest.raises(CheckpointError, match="nproc_per_node=2"):
        train(load_train_config(RunDir(moved))[0], moved, resume=True, log=lambda s: None)
