"""Where a cpu MetaMorph* PPO iteration spends its time, and two levers tried on the update (issue 10, section 3).

The 12 generated training robots of the benchmarks, flat task, untrained cpu-preset MetaMorph*, 16 envs in
process, minibatch 512 (the observations of the first step repeated). Prints:

    python scripts/measurements/transformer_parts.py parts     # act ms/step, env ms/step, update samples/s (1 thread)
    python scripts/measurements/transformer_parts.py threads   # update samples/s and act ms: 1, 2, and 1<->2 switching
    python scripts/measurements/transformer_parts.py compile   # torch.compile (inductor) vs eager update, compile time

Figures quoted in docs/design.md ("Transformer throughput, threads and workers") come from these, 2026-12-17.
"""

from __future__ import annotations

import sys
import tempfile
import time

import numpy as np
import torch

from hyperpolicy.distill.pipeline import generated_set
from hyperpolicy.envs.normalizer import normalize_obs
from hyperpolicy.policies import build_policy
from hyperpolicy.rl.config import TrainConfig
from hyperpolicy.rl.ppo import fit_context_bounds, make_env, policy_config_for
from hyperpolicy.utils.tensors import to_torch


def setup(tmp):
    robots = generated_set(f"{tmp}/robots", 12, 0, "train")
    cfg = TrainConfig(policy="metamorph_star", task="flat", robots=tuple(robots),
                      task_overrides={"episode_length": 1000})
    env = make_env(cfg, fit_context_bounds(cfg), num_workers=0)
    policy = build_policy("metamorph_star", policy_config_for(cfg, env))
    obs, _ = env.reset(seed=0)
    return cfg, env, policy, obs


def update_rate(policy, batch, actions, opt, n=4):
    t = time.perf_counter()
    for _ in range(n):
        logp, _, v = policy.evaluate(batch, actions)
        loss = logp.mean() + v.mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return n * len(actions) / (time.perf_counter() - t)


def act_ms(policy, o, n=20):
    t = time.perf_counter()
    for _ in range(n):
        policy.act(o)
    return (time.perf_counter() - t) / n * 1e3


def main(mode: str) -> None:
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        cfg, env, policy, obs = setup(tmp)
        o = to_torch(normalize_obs(obs, None))
        batch = {k: torch.cat([v] * 32) for k, v in o.items()}  # (512, ...)
        actions = torch.zeros(512, env.config.max_limbs * env.config.max_joints)
        opt = torch.optim.Adam(policy.parameters())
        if mode == "parts":
            ta = te = 0.0
            for _ in range(128):
                t1 = time.perf_counter()
                a, _, _ = policy.act(to_torch(normalize_obs(obs, None)))
                t2 = time.perf_counter()
                obs, *_ = env.step(a.numpy())
                ta, te = ta + t2 - t1, te + time.perf_counter() - t2
            print(f"act {ta / 128 * 1e3:.1f} ms/step, env {te / 128 * 1e3:.1f} ms/step (16 envs), "
                  f"update {update_rate(policy, batch, actions, opt, 5):.0f} samples/s")
        elif mode == "threads":
            for setting in ("1", "2", "switch") * 2:
                torch.set_num_threads(1 if setting == "1" else 2)
                a, u = [], []
                for _ in range(3):
                    if setting == "switch":
                        torch.set_num_threads(1)
                    a.append(act_ms(policy, o))
                    if setting == "switch":
                        torch.set_num_threads(2)
                    u.append(update_rate(policy, batch, actions, opt))
                print(f"threads {setting:6s}: act {np.mean(a):.1f} ms, update {np.mean(u):.0f} samples/s")
        elif mode == "compile":
            compiled = build_policy("metamorph_star", policy.config)
            compiled.load_state_dict(policy.state_dict())
            compiled.actor, compiled.critic = torch.compile(compiled.actor), torch.compile(compiled.critic)
            t = time.perf_counter()
            update_rate(compiled, batch, actions, torch.optim.Adam(compiled.parameters()), 1)
            print(f"compile + first step {time.perf_counter() - t:.0f} s")
            copt = torch.optim.Adam(compiled.parameters())
            for _ in range(3):
                print(f"eager {update_rate(policy, batch, actions, opt):.0f}, "
                      f"compiled {update_rate(compiled, batch, actions, copt):.0f} samples/s")
        else:
            raise SystemExit(f"unknown mode {mode!r}: parts | threads | compile")
        env.close()


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "parts")
