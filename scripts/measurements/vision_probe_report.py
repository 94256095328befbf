# ruff: noqa: E501, E402  (a one-off report script: long table strings, imports after the repo path)
"""Assemble docs/results/vision_probe.{json,md} from the encoder folders and their probe JSONs (issue 25 section 1).

Run from the scratch folder that holds ``pv/`` (the datasets and encoders of the commands the page lists):

    cd SCRATCH && python REPO/scripts/measurements/vision_probe_report.py
"""

import json
import platform
import re
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[2]  # run from the scratch folder that holds pv/
from hyperpolicy.vla.pretrain import git_commit


def relative(text: str) -> str:
    """Paths under the scratch folder's pv/, written relative to it (the probe JSONs record absolute ones)."""
    return re.sub(r"[^\s\"']*/pv/", "pv/", text)


RUNS = [  # name, encoder folder, probe json, collect commands (the datasets), note
    (
        "cnn 64 px, 10 layouts/task",
        "pv/enc_cnn64_3k",
        "pv/enc_cnn64_3k.probe.json",
        "64 px, 100 MT10 episodes (seed 0)",
    ),
    (
        "cnn 64 px, 18 layouts/task (seeds 0 + 2)",
        "pv/enc_cnn64_3k_2seeds",
        "pv/enc_cnn64_3k_2seeds.probe.json",
        "64 px, 200 MT10 episodes (seeds 0 and 2)",
    ),
    (
        "cnn 128 px, 10 layouts/task",
        "pv/enc_cnn128_3k",
        "pv/enc_cnn128_3k.probe.json",
        "128 px, 100 MT10 episodes (seed 0)",
    ),
    (
        "cnn 64 px, 20 layouts/task, 4,000 steps (the benchmark's encoder)",
        "pv/enc_bench",
        "pv/enc_bench.probe.json",
        "64 px, 200 MT10 episodes (seed 0): the policies' training data of bench hypervla --cache-features; trained "
        "from the repository root as runs/pixels/encoder, copied to pv/enc_bench",
    ),
]
COLLECT = [
    "hyperpolicy demos collect --suite metaworld --tasks mt10 --episodes-per-task 10 --image-size 64 --out pv/mt10_seed0 --seed 0",
    "hyperpolicy demos collect --suite metaworld --tasks mt10 --episodes-per-task 10 --image-size 64 --out pv/mt10_seed2 --seed 2",
    "hyperpolicy demos collect --suite metaworld --tasks mt10 --episodes-per-task 5 --image-size 64 --out pv/mt10_seed1 --seed 1",
    "hyperpolicy demos collect --suite metaworld --tasks mt10 --episodes-per-task 10 --image-size 128 --out pv/mt10_seed0_128 --seed 0",
    "hyperpolicy demos collect --suite metaworld --tasks mt10 --episodes-per-task 5 --image-size 128 --out pv/mt10_seed1_128 --seed 1",
    "hyperpolicy demos collect --tasks mt10 --episodes-per-task 20 --out runs/wording/demos --workers 1 (from the repository root; seed 0, 64 px)",
]
out = {
    "issue": 25,
    "what": "linear probe of the pretrained vision encoder (vla pretrain-vision) on layouts it never saw",
    "date": datetime.now(UTC).isoformat(timespec="seconds"),
    "commit": git_commit(),
    "machine": f"AMD EPYC, 2 logical cores shared with other training jobs, no GPU; 1 torch thread (OMP_NUM_THREADS=1); "
    f"{platform.platform()}, Python {platform.python_version()}, numpy {np.__version__}, torch {torch.__version__}",
    "collect": COLLECT,
    "runs": [],
}
for name, enc, probe, data in RUNS:
    if not Path(probe).is_file():
        continue
    cfg = json.loads((Path(enc) / "config.json").read_text())
    pre = cfg["pretraining"]
    p = json.loads(Path(probe).read_text())
    out["runs"].append(
        {
            "name": name,
            "data": data,
            "pretrain_command": relative(re.sub(r"\S*\.venv/bin/", "", pre["command"])),
            "probe_command": f"hyperpolicy vla probe-vision --encoder {enc} --data {relative(' '.join(p['data']))} --random-baseline --json OUT",
            "architecture": {k: cfg[k] for k in ("vision", "image_size", "cnn_channels", "dim", "num_tokens")},
            "steps": pre["steps"],
            "batch_size": pre["config"]["batch_size"],
            "final_train_loss": pre["final_loss"],
            "seconds": pre["seconds"],
            "train_frames": sum(d["frames"] for d in pre["data"]),
            "train_layouts": len(pre["layouts"]),
            "tasks": pre["tasks"],
            "probe": p,
        }
    )
out["command"] = " && ".join(
    [
        "cd SCRATCH",
        *COLLECT,
        *[r["pretrain_command"] for r in out["runs"]],
        *[r["probe_command"].replace("OUT", r["probe"].get("encoder", "ENC") + ".probe.json") for r in out["runs"]],
    ]
)
text = relative(json.dumps(out, indent=2) + "\n")
Path(str(REPO / "docs/results") + "/vision_probe.json").write_text(text)
out = json.loads(text)

L = [
    "# Vision encoder probe: what the pretrained Meta-World encoder knows about unseen layouts (issue 25, section 1)",
    "",
    f"Produced on {out['date']} with the working tree of issue 25 (vla/pretrain.py, not yet committed) on top of commit `{out['commit']}`. Machine: {out['machine']}.",
    "",
    "Commands were run in a scratch folder holding `pv/` (paths below are relative to it), with OMP_NUM_THREADS=1. "
    "Data (scripted experts, corner camera; `hyperpolicy demos collect`): "
    + "; ".join(f"`{c}`" for c in COLLECT)
    + ".",
    "",
    "Each encoder is the policies' default CNN (4 stride-2 convs, 32-64-128-128 channels, pooled feature D = 128), "
    "trained by `hyperpolicy vla pretrain-vision` (3,000 steps of batch 64, the benchmark's encoder 4,000; AdamW 1e-3, colour jitter, no shift) to "
    "regress the frames' simulator state from MT10 training data only. The probe is a ridge regression (closed form, "
    "regularisation by 5-fold cross-validation over episodes) from the frozen features to xyz, fitted on alternate "
    "episodes of each task of seed 1 and scored on the others; episodes whose (task, variant) layout the encoder was "
    "trained on are left out. R² is over all test frames (across tasks); *within task* is R² around each task's own "
    "mean (what the features add to knowing the task; negative: worse than that mean). Errors are mean Euclidean "
    "distances in cm. `random init` is the same probe on a randomly initialised encoder of the same architecture.",
    "",
]
L += [
    "| encoder | features | probe episodes (fit / test) | object R² | object within task | object cm | goal R² | goal within task | goal cm | hand R² | hand cm |",
    "| --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
]
for r in out["runs"]:
    for which in ("pretrained", "random_init"):
        for f in ("pooled", "tokens"):
            q = r["probe"]["features"][which][f]
            g = q["groups"]
            L.append(
                f"| {r['name']}{'' if which == 'pretrained' else ', random init'} | {f} | {q['fit_episodes']} / {q['test_episodes']} | "
                f"{g['object']['r2']:.3f} | {g['object']['r2_within_task']:.2f} | {g['object']['err_cm_mean']:.1f} | "
                f"{g['goal']['r2']:.3f} | {g['goal']['r2_within_task']:.2f} | {g['goal']['err_cm_mean']:.1f} | "
                f"{g['hand']['r2']:.3f} | {g['hand']['err_cm_mean']:.1f} |"
            )
L += [
    "",
    "Per task (pooled features of each pretrained encoder): probe error / the targets' mean distance to their task's "
    "mean (the spread a per-task constant would leave), in cm.",
    "",
]
names = [r["name"] for r in out["runs"]]
L += [
    "| task | " + " | ".join(f"object, {n} | goal, {n}" for n in names) + " |",
    "| --- |" + " ---: | ---: |" * len(names),
]
for t in out["runs"][0]["tasks"]:
    cells = []
    for r in out["runs"]:
        g = r["probe"]["features"]["pretrained"]["pooled"]["groups"]
        o, go = g["object"]["per_task"].get(t), g["goal"]["per_task"].get(t)
        cells += [
            f"{o['err_cm_mean']:.1f} / {o['spread_cm_mean']:.1f}" if o else "-",
            f"{go['err_cm_mean']:.1f} / {go['spread_cm_mean']:.1f}" if go else "-",
        ]
    L.append(f"| {t} | " + " | ".join(cells) + " |")
L += [
    "",
    "Reading (1 encoder seed per row, 15-17 test episodes: no interval; treat differences of a few hundredths as noise):",
    "",
    "- Target of issue 25 (object and goal xyz R² >= 0.95 on unseen layouts): the 64-px encoder's pooled feature reaches "
    "object 0.977 (2.5 cm) and goal 0.942 / 0.947 (3.8 / 4.1 cm): object met, goal just missed.",
    "- Most of that R² is knowing the task: a randomly initialised encoder already gets 0.63 / 0.45 across tasks. Around "
    "each task's own mean, the object is localised (R² 0.88-0.90, against -1.5 for random features), the goal is "
    "not (negative): reach's goal is off by 6.5-9.8 cm while reach goals lie 2.6 cm from their mean, pick-place's by "
    "4.6-5.2 against 4.4. At 64 px the goal marker of the precise-position tasks is not read out; with 10-18 layouts "
    "per task the encoder can fit each training goal instead (training loss 0.001-0.002 of the standardised variance).",
    "- Where a task's goal is fixed (spread 0.0), one linear map shared by all tasks still errs by 3-6 cm: part of the goal "
    "error is the probe's (one ridge for ten tasks), not only the features'.",
    "- 18 instead of 10 layouts per task (seeds 0 + 2): the same pooled R²; the flattened tokens, which the policies' "
    "heads read, improve (object 0.74 -> 0.93, goal 0.87 -> 0.92).",
    "- The benchmark's encoder (trained on the 20 demonstrations per task that the policies of `bench hypervla "
    "--cache-features` train on, 4,000 steps): object 0.976 (2.5 cm), goal 0.939 (3.3 cm), the same as the others; "
    "its flattened tokens are weaker than its pooled feature (object 0.90, goal 0.85).",
    "- 128 px with the same 4-conv CNN (an 8 x 8 map, mean-pooled) is worse after the same 3,000 steps (0.935 / 0.875; "
    "training loss 0.0039 against 0.0013, still falling). This is not yet a fair test of resolution: a 5th conv, "
    "longer training or a crop around the workspace were not tried.",
    "",
]
L += ["", "Commands:", ""] + [
    f"- {r['name']}: `{r['pretrain_command']}`; probe: `{r['probe_command']}` "
    f"({r['train_frames']:,} frames, {r['train_layouts']} layouts, {r['seconds']:.0f} s of training, final "
    f"training loss {r['final_train_loss']:.4f} on standardised targets)"
    for r in out["runs"]
]
Path(str(REPO / "docs/results") + "/vision_probe.md").write_text(("\n".join(L) + "\n").replace("pv/", "pv/"))
print("\n".join(L))
