"""Where the in-process batched env spends its time (cProfile), per env step, and the state read.

16 envs on flat terrain over the same UNIMAL robots ``hyperpolicy bench env`` draws (seed 0),
``num_workers=0``, random actions, auto-reset included; 1 s warm-up, then cProfile over
``--steps`` batch steps. Buckets, in microseconds per env step (cProfile's own overhead inflates the
Python-level buckets; the sum is the profiled time):

* ``mj_step``: ``mujoco.mj_step(m, d, nstep=frame_skip)`` (C);
* ``state_read``: the observation of stepped envs (``RobotSim.proprio``: the per-limb state from
  MuJoCo frame sensors, one slice);
* ``reward_termination``: the rest of ``RobotSim.step`` (reward terms, fall test, counters);
* ``reset``: auto-resets of finished episodes;
* ``batch_bookkeeping``: everything else in ``BatchedLocomotionEnv.step`` and its slot group.

Without the profiler, ``timeit`` compares the sensor read with the numpy gathers of
``FeatureExtractor.state`` on the same MjData (the two are equal: the env contract test checks it).

Runs from the repository root in about a minute; the robots come from ``$HYPERPOLICY_UNIMAL_DIR`` or
``../shared/unimal/train``:

    python scripts/measurements/env_profile.py --json docs/results/measurements/env_profile.json
"""

import argparse
import cProfile
import glob
import os
import pstats
import sys
import time
import timeit
from datetime import UTC, datetime

import numpy as np

import hyperpolicy.envs.locomotion.batched as batched_module
from hyperpolicy.envs.locomotion.batched import BatchedLocomotionEnv
from hyperpolicy.envs.locomotion.env import RobotSim
from hyperpolicy.utils.io import atomic_write_json
from hyperpolicy.utils.machine import end_machine_record, start_machine_record

NUM_ENVS = 16


def unimal_robots() -> list[str]:
    root = os.environ.get("HYPERPOLICY_UNIMAL_DIR") or os.path.join("..", "shared", "unimal", "train")
    robots = sorted(glob.glob(os.path.join(root, "xml", "*.xml")))
    if not robots:
        sys.exit(f"env_profile: no UNIMAL robots in {root}/xml (set HYPERPOLICY_UNIMAL_DIR)")
    return robots


def _key(fn) -> tuple[str, int, str]:
    """cProfile's key of a Python function."""
    code = fn.__code__
    return code.co_filename, code.co_firstlineno, code.co_name


def profile(robots: list[str], steps: int) -> dict:
    env = BatchedLocomotionEnv(robots, NUM_ENVS, task="flat", num_workers=0)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    bank = rng.uniform(-1, 1, (64, NUM_ENVS, env.action_dim))
    end = time.perf_counter() + 1.0
    i = 0
    while time.perf_counter() < end:  # warm-up
        env.step(bank[i % 64])
        i += 1
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    for i in range(steps):
        env.step(bank[i % 64])
    prof.disable()
    wall = time.perf_counter() - t0
    stats = pstats.Stats(prof).stats  # key -> (calls, primitive calls, tottime, cumtime, callers)
    n = steps * NUM_ENVS
    us = 1e6 / n
    total = stats[_key(BatchedLocomotionEnv.step)][3]
    sim_step = stats[_key(RobotSim.step)][3]
    mj_step = sum(v[2] for k, v in stats.items() if k[2].endswith(".mj_step>"))
    # the slot group (one per process) that steps the envs: its methods, found by name in batched.py
    here = batched_module.__file__
    group = {k[2]: k for k in stats if k[0] == here and k != _key(BatchedLocomotionEnv.step)}
    group_step = group["step"]

    def from_group_step(name: str) -> float:
        """cumtime of the slot group's ``name`` when called by its ``step``."""
        return stats[group[name]][4].get(group_step, (0, 0, 0.0, 0.0))[3] if name in group else 0.0

    state = from_group_step("_observe")  # the state read of stepped envs (a reset's is counted with the reset)
    reset = from_group_step("_reset_slot")
    sims = env.sims()
    state_us = timeit.timeit(lambda: [s.proprio() for s in sims], number=2000) / (2000 * len(sims)) * 1e6
    gather_us = (timeit.timeit(lambda: [s.extractor.state(s.data) for s in sims], number=2000)
                 / (2000 * len(sims)) * 1e6)
    env.close()
    buckets = {
        "mj_step": mj_step * us,
        "state_read": state * us,
        "reward_termination": (sim_step - mj_step) * us,
        "reset": reset * us,
        "batch_bookkeeping": (total - sim_step - state - reset) * us,
    }
    return {
        "env_steps": n,
        "profiled_us_per_env_step": total * us,
        "wall_us_per_env_step_with_profiler": wall * 1e6 / n,
        "buckets_us_per_env_step": buckets,
        "unprofiled_us_per_call": {"state_from_sensors": state_us, "feature_extractor_state": gather_us},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=1000, help="profiled batch steps (x 16 env steps)")
    ap.add_argument("--json", default=None, help="write the figures here")
    args = ap.parse_args()
    machine = start_machine_record()
    res = profile(unimal_robots(), args.steps)
    for k, v in res["buckets_us_per_env_step"].items():
        print(f"{k:<20} {v:7.1f} us / env step")
    print(f"{'profiled total':<20} {res['profiled_us_per_env_step']:7.1f} us / env step")
    u = res["unprofiled_us_per_call"]
    print(f"state read without profiler: sensors {u['state_from_sensors']:.1f} us, "
          f"FeatureExtractor.state {u['feature_extractor_state']:.1f} us per robot")
    payload = {
        "command": "python scripts/measurements/env_profile.py" + (f" --steps {args.steps}" if args.steps != 1000
                                                                    else "")
        + (f" --json {args.json}" if args.json else ""),
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
        "machine": end_machine_record(machine),
        "settings": {"num_envs": NUM_ENVS, "task": "flat", "num_workers": 0, "profiled_batch_steps": args.steps},
        **res,
    }
    if args.json:
        atomic_write_json(args.json, payload)
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
