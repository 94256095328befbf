"""Distillation with the HyperDistill HN context normalisation on and off (8 robots x 2,000 transitions)."""

import glob
import json
import tempfile
from pathlib import Path

from hyperpolicy.distill.collect import collect
from hyperpolicy.distill.config import DistillConfig
from hyperpolicy.distill.evaluate import evaluate_student
from hyperpolicy.distill.train import distill, load_student
from hyperpolicy.rl.evaluate import load_run

if __name__ == "__main__":
    robots = sorted(glob.glob("runs/bench_modumorph/robots/train/xml/*.xml"))[:8]
    work = Path(tempfile.mkdtemp())
    data = collect(load_run("runs/bench_modumorph/runs/metamorph_star_s0"), robots, 2000, work / "data",
                   progress=False, log=lambda s: None)
    for name, norm in (("on", True), ("off", False)):
        cfg = DistillConfig(data=str(data), epochs=6, batch_size=1024, student_overrides={"context_norm": norm})
        run = distill(cfg, work / name, log=lambda s: None)
        losses = [round(json.loads(line)["loss"], 4) for line in (run / "metrics.jsonl").read_text().splitlines()]
        ret = evaluate_student(load_student(run), robots)["mean_return"]
        print(f"context_norm {name}: loss per epoch {losses}, return {ret:.1f}")
