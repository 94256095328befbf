"""Teacher collection speed (transitions/s) with 1 vs 2 torch threads beside the env worker processes.

``collect`` scopes its rollouts to one torch thread; the 2-thread case patches that scope out to
measure the behaviour before the fix. 16 robots x 4 envs, 1,000 transitions per robot."""

import contextlib
import glob
import shutil
import tempfile
import time

import torch

import hyperpolicy.distill.collect as collect_module
from hyperpolicy.rl.evaluate import load_run

if __name__ == "__main__":  # spawn-started env workers need the guard
    teacher = load_run("runs/bench_modumorph/runs/metamorph_star_s0")
    robots = (sorted(glob.glob("runs/bench_modumorph/robots/train/xml/*.xml"))
              + sorted(glob.glob("runs/bench_modumorph/robots/test/xml/*.xml")))[:16]
    scoped = collect_module.torch_threads
    for threads in (1, 2):
        out = tempfile.mkdtemp()
        shutil.rmtree(out)
        torch.set_num_threads(threads)
        collect_module.torch_threads = scoped if threads == 1 else (lambda n: contextlib.nullcontext())
        t0 = time.perf_counter()
        collect_module.collect(teacher, robots, 1000, out, robots_per_batch=16, progress=False, log=lambda s: None)
        print(f"torch threads {threads}: {len(robots) * 1000 / (time.perf_counter() - t0):.0f} transitions/s")
