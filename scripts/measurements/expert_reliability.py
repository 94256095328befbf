"""Scripted-expert reliability of the Meta-World v3 tasks outside MT10, and the HyperLoRA task split made from it.

For every task outside MT10, the expert runs the first ``--episodes`` attempts that ``demos collect --seed 0``
makes (the same goal/object variants and reset seeds, ``data.collect.attempt_seed``), state-only, up to 500
steps, in this one process. Writes ``src/hyperpolicy/envs/manipulation/splits/expert_reliability.json`` (per task:
successes, attempts, mean steps to success) and, with ``--write-split``, ``splits/hyperlora.json``
(``envs.manipulation.splits.make_split``).

    python scripts/measurements/expert_reliability.py --episodes 5 --write-split
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from hyperpolicy.data.collect import attempt_seed
from hyperpolicy.envs.manipulation.metaworld_env import MT10, MT50, MetaWorldConfig, MetaWorldEnv
from hyperpolicy.envs.manipulation.splits import RELIABILITY_FILE, SPLITS_DIR, make_split
from hyperpolicy.utils.io import atomic_write_json
from hyperpolicy.utils.machine import machine_info


def expert_episode(env: MetaWorldEnv, reset_seed: int, variant: int, max_steps: int = 500) -> int | None:
    """Steps to the first success of the scripted expert, or None."""
    expert = env.make_expert()
    env.reset(seed=reset_seed, options={"variant": variant})
    for t in range(max_steps):
        _, _, _, truncated, info = env.step(expert(env.raw_observation))
        if info["success"]:
            return t + 1
        if truncated:
            break
    return None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=5, help="attempts per task")
    ap.add_argument("--threshold", type=float, default=0.9, help="reliable: success rate >= this")
    ap.add_argument("--write-split", action="store_true", help="also write splits/hyperlora.json")
    args = ap.parse_args()
    tasks = [t for t in MT50 if t not in MT10]
    t0 = time.perf_counter()
    per_task = {}
    for task in tasks:
        t1 = time.perf_counter()
        steps = []
        with MetaWorldEnv(MetaWorldConfig(task=task, seed=0, render=False)) as env:
            for a in range(args.episodes):
                steps.append(expert_episode(env, *attempt_seed(0, task, a)))
        ok = [s for s in steps if s is not None]
        per_task[task] = {"successes": len(ok), "attempts": len(steps), "success_rate": len(ok) / len(steps),
                          "mean_steps_to_success": float(np.mean(ok)) if ok else None,
                          "seconds": time.perf_counter() - t1}
        print(f"{task:32s} {len(ok)}/{len(steps)}  {per_task[task]['seconds']:.1f}s", flush=True)
    out = {"command": f"python scripts/measurements/expert_reliability.py --episodes {args.episodes}"
                      f"{' --write-split' if args.write_split else ''}",
           "what": "scripted-expert success on the first attempts of demos collect --seed 0 (state-only, <= 500 steps)",
           "episodes_per_task": args.episodes, "seconds": time.perf_counter() - t0, "machine": machine_info(),
           "tasks": per_task}
    atomic_write_json(RELIABILITY_FILE, out)
    print(f"wrote {RELIABILITY_FILE}")
    if args.write_split:
        split = make_split({t: r["success_rate"] for t, r in per_task.items()}, threshold=args.threshold)
        atomic_write_json(SPLITS_DIR / "hyperlora.json", {**split.to_dict(), "reliability": RELIABILITY_FILE.name})
        print(f"wrote {SPLITS_DIR / 'hyperlora.json'}: {len(split.adaptation)} adaptation, {len(split.unseen)} unseen")


if __name__ == "__main__":
    main()
