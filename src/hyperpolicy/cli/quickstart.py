"""``hyperpolicy quickstart``: the end-to-end demo on embedded defaults.

Current stage (foundation): generate a few UNIMAL-like robots, write them as a robot set, show
their limb trees, and run a random policy on two tasks with the batched multi-robot environment,
printing returns and env-steps/s. Later stages extend it into train -> distil -> export.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

DEFAULTS = {"robots": 4, "seed": 0, "tasks": ("flat", "variable_terrain"), "num_envs": 8, "steps": 300}


def register(sub) -> None:
    p = sub.add_parser("quickstart", help="end-to-end demo on embedded defaults")
    p.add_argument("--out", default="quickstart_out", help="output folder (default: %(default)s)")
    p.add_argument("--robots", type=int, default=DEFAULTS["robots"], help="robots to generate")
    p.add_argument("--seed", type=int, default=DEFAULTS["seed"])
    p.add_argument("--steps", type=int, default=DEFAULTS["steps"], help="batched env steps per task")
    p.set_defaults(func=run)


def run(args) -> int:
    from hyperpolicy.envs.locomotion.batched import BatchedLocomotionEnv
    from hyperpolicy.morphology.design import generate_robots, write_robot_set
    from hyperpolicy.morphology.features import ContextBounds

    out = Path(args.out)
    print(f"== 1. generating {args.robots} UNIMAL-like robots (seed {args.seed})")
    t0 = time.perf_counter()
    robots = generate_robots(args.robots, seed=args.seed)
    robot_dir = out / "robots"
    write_robot_set(robot_dir, robots, seed=args.seed, overwrite=True)
    bounds = ContextBounds.fit(robots)
    bounds.save(robot_dir / "context_bounds.json")
    print(f"   wrote {robot_dir}/xml, metadata/, manifest.json, context_bounds.json "
          f"({time.perf_counter() - t0:.1f} s)")
    print("\n== 2. their limb trees")
    for m in robots:
        print(m.tree_str())
        print()
    print("== 3. a random policy on two tasks (batched multi-robot env)")
    rng = np.random.default_rng(args.seed)
    rows = []
    for task in DEFAULTS["tasks"]:
        env = BatchedLocomotionEnv(robots, num_envs=DEFAULTS["num_envs"], task=task, context_bounds=bounds)
        try:
            obs, _ = env.reset(seed=args.seed)
            mask = obs["action_mask"]
            returns = np.zeros(env.num_envs)
            finished: list[float] = []
            t = time.perf_counter()
            for _ in range(args.steps):
                actions = rng.uniform(-1, 1, mask.shape) * mask
                obs, reward, _, _, info = env.step(actions)
                returns += reward
                for i in np.flatnonzero(info["done"]):
                    finished.append(float(info["episode_return"][i]))
                    returns[i] = 0.0
            sps = args.steps * env.num_envs / (time.perf_counter() - t)
        finally:
            env.close()
        partial = float(np.mean(returns))
        rows.append((task, env.num_envs, args.steps, len(finished),
                     float(np.mean(finished)) if finished else float("nan"), partial, sps))
    print(f"\n{'task':<18}{'envs':>5}{'steps':>7}{'episodes':>10}{'mean ep return':>16}"
          f"{'partial return':>16}{'env-steps/s':>13}")
    for task, n, steps, eps, ep_ret, partial, sps in rows:
        print(f"{task:<18}{n:>5}{steps:>7}{eps:>10}{ep_ret:>16.1f}{partial:>16.1f}{sps:>13.0f}")
    print("\n(random actions: returns are forward displacement rewards of an untrained policy; "
          "'partial' = mean return of the episodes still running)")
    return 0
