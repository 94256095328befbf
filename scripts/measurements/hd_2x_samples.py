"""HyperDistill with twice the distillation samples: does more training close the held-out gap?

Distils the HyperDistill student on ``bench hyperdistill``'s 10x PD-robot data (``pd_10x``) with
600k samples (the benchmark's budget) and with 1.2M samples, batch 2048, seed 0, then measures the
imitation KL(teacher || student) on the benchmark's fresh teacher rollouts on the training robots
(``eval_train``) and on the held-out robots (``eval_heldout``). The distillation config is the one
``bench hyperdistill`` gives its students (``DistillConfig`` defaults otherwise); the KL is what
``hyperpolicy imitation`` prints.

Needs the outputs of ``hyperpolicy bench hyperdistill --json runs/bench_hyperdistill.json`` (which
needs ``bench modumorph``'s teacher) under ``--work``: about 2 h of benchmarks on 2 cores before the
two distillations (1.8M samples together). From the repository root:

    python scripts/measurements/hd_2x_samples.py --json docs/results/measurements/hd_2x_samples.json
"""

import argparse
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

from hyperpolicy.distill.config import DistillConfig
from hyperpolicy.distill.evaluate import imitation_kl
from hyperpolicy.distill.train import distill, load_student
from hyperpolicy.utils.io import atomic_write_json
from hyperpolicy.utils.machine import end_machine_record, start_machine_record

SAMPLES = (600_000, 1_200_000)  # bench hyperdistill's --samples, and twice that
BATCH = 2048


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", default="runs/bench_hyperdistill", help="bench hyperdistill's work dir")
    ap.add_argument("--json", default=None, help="write the figures here")
    ap.add_argument("--samples", default=",".join(map(str, SAMPLES)),
                    help="distillation budgets, the first one the reference (default %(default)s)")
    args = ap.parse_args()
    budgets = [int(x) for x in args.samples.split(",")]
    work = Path(args.work)
    data = {"pd": work / "data" / "pd_10x", "train": work / "data" / "eval_train",
            "heldout": work / "data" / "eval_heldout"}
    missing = [str(p) for p in data.values() if not p.is_dir()]
    if missing:
        sys.exit(f"hd_2x_samples: missing {', '.join(missing)}: run `hyperpolicy bench hyperdistill --json "
                 f"runs/bench_hyperdistill.json --work {args.work}` first")
    machine = start_machine_record()
    t0 = time.perf_counter()
    results = {}
    with tempfile.TemporaryDirectory(prefix="hd_2x_samples_") as tmp:
        for samples in budgets:
            name = f"{samples / budgets[0]:g}x"
            run = Path(tmp) / f"hd_{name}"
            cfg = DistillConfig(data=str(data["pd"]), student="hyperdistill", seed=0, total_samples=samples,
                                batch_size=BATCH, checkpoint_every=1000)
            print(f"distilling {name}: {samples:,} samples", flush=True)
            distill(cfg, run)
            student = load_student(run)
            row = {"total_samples": samples}
            for split in ("train", "heldout"):
                row[f"kl_{split}"] = imitation_kl(student, data[split])["mean_kl"]
            results[name] = row
            print(f"{name} ({samples:,} samples): imitation KL train {row['kl_train']:.4f}, "
                  f"held-out {row['kl_heldout']:.4f}", flush=True)
    payload = {
        "command": "python " + " ".join(sys.argv),
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
        "machine": end_machine_record(machine),
        "settings": {"data": {k: str(v) for k, v in data.items()}, "student": "hyperdistill", "batch_size": BATCH,
                     "seed": 0},
        "results": results,
        "minutes": (time.perf_counter() - t0) / 60,
    }
    if args.json:
        atomic_write_json(args.json, payload)
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
