"""PPO sample efficiency of the single-robot MLP: one change at a time.

Trains ``--policy mlp`` (the ``cpu`` preset plus the overrides of each variant below) on the UNIMAL robot
of ``hyperpolicy bench ppo`` for 200k env steps, 2 seeds, 4 epochs, with the benchmark's batch (16 envs
x 128 steps, minibatch 512), and evaluates 3 deterministic episodes per run with the benchmark's code.
Runs live in ``runs/bench_ppo`` next to the benchmark's, so runs with the same settings are shared.
Writes ``docs/results/ppo_sample_efficiency.json``. Needs ``$HYPERPOLICY_UNIMAL_DIR`` or
``../shared/unimal/train``; about 2 min per run on 2 free cores.

    python scripts/measurements/ppo_sample_efficiency.py [variant ...]
"""

import sys
import time
from argparse import Namespace
from pathlib import Path

import numpy as np

from hyperpolicy.bench.ppo import resolve_robots, run_ours
from hyperpolicy.envs.locomotion.flat import fitting_padding
from hyperpolicy.utils.io import atomic_write_json

THESIS_POLICY = {"activation": "relu", "init": "torch", "learn_std": False}
THESIS_PPO = {"cosine": True, "value_clip": 0.2}
VARIANTS = {  # name: (policy overrides, PPO overrides) on top of the mlp's cpu preset
    "old_defaults": (THESIS_POLICY, THESIS_PPO),  # former cpu preset: ReLU, torch init, fixed std, cosine, vclip
    "old+learned_std+constant_lr+no_vclip": (THESIS_POLICY | {"learn_std": True}, {}),
    "cpu": ({}, {}),  # tanh, orthogonal init, learned std, constant LR, no value clip
    "cpu-fixed_std": ({"learn_std": False}, {}),
    "cpu-relu": ({"activation": "relu"}, {}),
    "cpu-torch_init": ({"init": "torch"}, {}),
    "cpu+cosine_lr": ({}, {"cosine": True}),
    "cpu+value_clip": ({}, {"value_clip": 0.2}),
    "cpu+8_epochs": ({}, {"epochs": 8}),
}
OUT = Path("docs/results/ppo_sample_efficiency.json")

if __name__ == "__main__":  # spawn-started env workers need the guard
    import json

    names = sys.argv[1:] or list(VARIANTS)
    work = Path("runs/bench_ppo")
    robot = resolve_robots("unimal", work)[0]["unimal"]
    pad = fitting_padding(robot)
    results = json.loads(OUT.read_text())["variants"] if OUT.exists() else {}
    for name in names:
        policy, ppo = VARIANTS[name]
        args = Namespace(steps=200_000, epochs=4, episodes=3, policy_overrides=policy, ppo_overrides=ppo)
        t0 = time.perf_counter()
        seeds = {s: run_ours(robot, s, args, pad, work) for s in (0, 1)}
        returns = [r["return"] for r in seeds.values()]
        results[name] = {"policy_overrides": policy, "ppo_overrides": ppo,
                         "returns": returns, "mean": float(np.mean(returns)),
                         "steps_per_s": [r["steps_per_s"] for r in seeds.values()],
                         "runs": [r["run"] for r in seeds.values()]}
        print(f"{name}: returns {[round(x) for x in returns]} ({time.perf_counter() - t0:.0f} s)", flush=True)
        atomic_write_json(OUT, {"robot": robot, "steps": 200_000, "seeds": [0, 1], "epochs": 4,
                                "episodes": 3, "variants": results})
