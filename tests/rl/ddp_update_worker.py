"""One rank of the DDP update check in test_ppo_ddp.py (run by ``python -m torch.distributed.run``).

Reads PAYLOAD (torch.save of the initial policy, the PPO fields and every env's slice of one buffer), takes
this rank's envs, normalises their advantages over all ranks and runs ``rl.ppo.ppo_update`` on them; writes
its final weights and update statistics to OUT/rank<r>.pt, and whether ``check_ranks_agree`` fails on a
tensor that differs between the ranks.
"""

from __future__ import annotations

import sys

import torch

from hyperpolicy.policies import build_policy, make_policy_config
from hyperpolicy.rl.config import PPOConfig
from hyperpolicy.rl.losses import normalize_advantages
from hyperpolicy.rl.ppo import ppo_update
from hyperpolicy.utils.dist import check_ranks_agree, dist_info, global_mean_std, init_distributed, shutdown_distributed


def main(payload: str, out: str) -> None:
    started = init_distributed()
    rank, world = dist_info()
    d = torch.load(payload, weights_only=True)
    policy = build_policy(d["policy"], make_policy_config(d["policy"], "cpu", **d["policy_config"]))
    policy.load_state_dict(d["state_dict"])
    optimizer = torch.optim.Adam(policy.parameters(), lr=d["lr"])
    p = PPOConfig(**d["ppo"])
    n = d["num_envs"] // world  # this rank's envs: rank * n ... rank * n + n - 1 of the buffer

    def mine(x: torch.Tensor) -> torch.Tensor:  # (T, N_all, ...) -> (T * n, ...)
        return x[:, rank * n:(rank + 1) * n].flatten(0, 1)

    flat_obs = {k: mine(v) for k, v in d["obs"].items()}
    adv = mine(d["adv"])
    flat = {"actions": mine(d["actions"]), "logp": mine(d["logp"]), "values": mine(d["values"]),
            "returns": mine(d["returns"]), "adv": normalize_advantages(adv, mean_std=global_mean_std(adv))}
    stats, stopped, n_updates = ppo_update(policy, optimizer, flat_obs, flat, p, torch.Generator().manual_seed(rank),
                                           0, out)
    try:  # the agreement check must fail where the ranks differ
        check_ranks_agree([torch.tensor([float(rank)])])
        check_fails = False
    except RuntimeError:
        check_fails = True
    torch.save({"state_dict": policy.state_dict(), "stats": stats, "stopped": stopped, "updates": n_updates,
                "world": world, "check_fails": check_fails}, f"{out}/rank{rank}.pt")
    shutdown_distributed(started)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
