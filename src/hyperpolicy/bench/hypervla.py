"""``hyperpolicy bench hypervla``: HyperVLA vs the monolithic VLA vs the base policy alone, closed loop on Meta-World.

One command, resumable, every step reusing what an earlier invocation finished (issue 11, section 6):

    # DATA   scripted-expert demonstrations (``demos collect``'s defaults: MT10, 20 per task, 64 px corner camera)
    #        in WORK/demos; the collector resumes and appends by itself
    # TRAIN  every method x seed with its ``cpu`` preset for the same step budget and batch into WORK/runs/M_sS:
    #        a finished run is reused, an interrupted one resumed from its last checkpoint (bit-identical)
    # EVAL   seen tasks from new seeds (MT1 seed 1000; the demonstrations used 0) with ``vla.evaluate``;
    #        results are kept in WORK/eval/M_sS.json and reused while run step and eval settings match
    # REPORT JSON + markdown table + PNG bar plot in --docs: success per task, mean, trainable parameters,
    #        parameters and FLOPs run per control step, HN calls per episode, training time

WORK/settings.json records what decides the data and the runs (tasks, demonstrations, image size, camera, steps,
batch size, policy overrides); a later invocation with other values is refused, naming the file and the fields.

Sizing, measured on this 2-core machine with a PPO job running beside it (OMP_NUM_THREADS=1, one thread, batch 64,
64 px, cpu presets, steps/s after the first few): hypervla 2.5, monolithic 2.2, base 4.5 steps/s, i.e. 1.08 s per
step of all three methods. The default 2,000 steps per run (~36 min for the three) plus the collection (~3 min,
the issue's 164 s) and 3 x 50 evaluation episodes (~10 min, two env workers) fit in about an hour.
"""

from __future__ import annotations

import json
import shlex
import shutil
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from hyperpolicy.utils.machine import end_machine_record, machine_markdown, start_machine_record

METHODS = ("hypervla", "monolithic", "base")
LABELS = {"hypervla": "HyperVLA", "monolithic": "monolithic VLA (MSE)", "base": "base policy alone"}
PRECISE_TASKS = ("reach-v3", "push-v3", "pick-place-v3", "peg-insert-side-v3")
"""The tasks whose goal is a 1-2 pixel dot at 64 px (the issue reports them apart from the large-object ones)."""
DEFAULT_STEPS = 2_000
SETTINGS_FILE = "settings.json"


class BenchSettingsError(ValueError):
    """The work folder was made with other settings (the message names the file and the fields)."""


def register(sub) -> None:
    p = sub.add_parser("hypervla", help="HyperVLA vs monolithic VLA vs base policy on Meta-World (~1 h on 2 cores)",
                       description="Collects (or reuses) demonstrations, trains (or reuses / resumes) every method "
                                   "with its cpu preset, evaluates closed loop on seen tasks from new seeds, and "
                                   "writes hypervla.md/.json/.png to --docs. A rerun continues where it stopped.")
    p.add_argument("--work", default="runs/bench_hypervla", help="demos, runs and eval results (default %(default)s)")
    p.add_argument("--docs", default="docs/results", help="markdown + JSON + PNG output folder (default %(default)s)")
    p.add_argument("--json", default=None, help="also write the results JSON here")
    p.add_argument("--tasks", default="mt10", help="mt10, mt50 or comma-separated v3 task names (default mt10)")
    p.add_argument("--episodes-per-task", type=int, default=20, help="demonstrations per task (default 20)")
    p.add_argument("--image-size", type=int, default=64)
    p.add_argument("--camera", default="corner")
    p.add_argument("--methods", default=",".join(METHODS), help=f"comma list of {list(METHODS)}")
    p.add_argument("--seeds", type=int, default=1, help="training seeds per method (default 1)")
    p.add_argument("--steps", type=int, default=DEFAULT_STEPS, help="gradient steps per run (default %(default)s)")
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--policy-overrides", default=None, metavar="JSON",
                   help='JSON object: {"all": {field: value}, "hypervla": {...}, ...}: policy config fields changed '
                        "from the cpu presets (\"all\" applies to every method)")
    p.add_argument("--eval-episodes", type=int, default=5, help="evaluation episodes per task (default 5)")
    p.add_argument("--eval-seed", type=int, default=1000, help="MT1 seed of the evaluation layouts (default 1000)")
    p.add_argument("--eval-max-steps", type=int, default=None, help="evaluation episode limit (default: the data's)")
    p.add_argument("--workers", type=int, default=0, help="evaluation env workers (0: one per usable core)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run)


# ---------------------------------------------------------------------------------------------- settings


def parse_overrides(text: str | None, methods: list[str]) -> dict[str, dict[str, Any]]:
    """``--policy-overrides`` -> {method: overrides} (``all`` merged under each method's own)."""
    if not text:
        return {m: {} for m in methods}
    try:
        raw = json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"--policy-overrides: not valid JSON ({e})") from None
    if not isinstance(raw, dict) or not all(isinstance(v, dict) for v in raw.values()):
        raise ValueError('--policy-overrides: expected a JSON object {"all"|method: {field: value}}')
    unknown = sorted(set(raw) - {"all", *METHODS})
    if unknown:
        raise ValueError(f"--policy-overrides: unknown key(s) {unknown}; expected 'all' or one of {list(METHODS)}")
    out = {m: {**raw.get("all", {}), **raw.get(m, {})} for m in methods}
    from hyperpolicy.vla.policies import make_config

    for m, fields in out.items():  # checked before WORK/settings.json records them
        try:
            make_config(m, "cpu", **fields)
        except (TypeError, ValueError) as e:
            raise ValueError(f"--policy-overrides: {m}: {e}") from None
    return out


def check_settings(work: Path, settings: dict[str, Any]) -> None:
    """Write WORK/settings.json, or check that it holds ``settings`` (refusal names the file and the fields)."""
    from hyperpolicy.utils.io import atomic_write_json

    path = work / SETTINGS_FILE
    if path.exists():
        try:
            old = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise BenchSettingsError(f"{path}: not a readable JSON file ({e})") from None
        old_runs = old.get("policy_overrides", {})
        diff = {k: (old.get(k), v) for k, v in settings.items() if k != "policy_overrides" and old.get(k) != v}
        for m, v in settings["policy_overrides"].items():  # methods not run before may be added
            if m in old_runs and old_runs[m] != v:
                diff[f"policy_overrides.{m}"] = (old_runs[m], v)
        if diff:
            fields = "; ".join(f"{k}: {json.dumps(a)} there, {json.dumps(b)} now" for k, (a, b) in diff.items())
            raise BenchSettingsError(f"{path}: the work folder was made with other settings ({fields}); use "
                                     f"another --work or the same settings")
        settings = {**settings, "policy_overrides": {**old_runs, **settings["policy_overrides"]}}
    work.mkdir(parents=True, exist_ok=True)
    atomic_write_json(path, settings)


# ---------------------------------------------------------------------------------------------- the steps


def collect(work: Path, args, tasks: tuple[str, ...]) -> Path:
    """WORK/demos with ``episodes_per_task`` demonstrations of every task (collected, resumed or reused)."""
    from hyperpolicy.data.collect import CollectConfig, collect_metaworld

    out = work / "demos"
    report = collect_metaworld(CollectConfig(tasks=tasks, episodes_per_task=args.episodes_per_task, out=out,
                                             image_size=args.image_size, camera=args.camera,
                                             progress=not args.no_progress))
    if report.episodes:
        print(f"[bench] collected {report.episodes} demonstrations in {report.seconds:.0f} s")
    else:
        print(f"[bench] {out}: demonstrations already collected, reusing them")
    return out


def train_or_resume(policy: str, data: Path, overrides: dict, seed: int, args, out: Path, text) -> tuple[Path, float]:
    """Reuse a finished run, resume an unfinished one, restart one that stopped before its first checkpoint.
    Returns the run and the seconds this call trained."""
    from hyperpolicy.runs import RunDir
    from hyperpolicy.vla.train import VLATrainConfig, train

    rd = RunDir(out)
    if rd.is_complete():
        print(f"[bench] {out}: already trained ({rd.last_state()['step']} steps), reusing it")
        return out, 0.0
    cfg = VLATrainConfig.preset_config("cpu", data=str(data), policy=policy, policy_overrides=overrides, seed=seed,
                                       steps=args.steps, batch_size=args.batch_size,
                                       warmup_steps=min(200, max(1, args.steps // 10)),
                                       checkpoint_every=max(1, min(200, args.steps)), progress=not args.no_progress)
    t0 = time.perf_counter()
    if rd.last_checkpoint() is not None:
        print(f"[bench] {out}: resuming at step {rd.last_state()['step']}")
        train(cfg, out, resume=True, text=text)
    else:
        if rd.exists():  # interrupted before its first checkpoint
            shutil.rmtree(out)
        train(cfg, out, text=text)
    return out, time.perf_counter() - t0


def step_cost(run) -> dict[str, Any]:
    """Trainable parameters, parameters run per control step and FLOPs per step (torch's FlopCounterMode, batch 1,
    the instruction's text tokens cached as in deployment), and for HyperVLA the one HN call per episode."""
    import torch

    from hyperpolicy import keys
    from hyperpolicy.envs.manipulation.instructions import instruction
    from hyperpolicy.nn.flops import count_params, measured_flops

    policy = run.policy
    pc = policy.config
    frame = torch.rand(1, 3, pc.image_size, pc.image_size)
    state = torch.zeros(1, pc.state_dim)
    text = instruction(run.info["env"]["env_names"][0])
    frozen_text = count_params(policy.text.model) if getattr(policy, "text", None) is not None else 0
    out = {"trainable_params": count_params(policy, trainable_only=True), "frozen_text_params": frozen_text}
    for p in policy.parameters():  # FlopCounterMode's module hooks fail on leaves that require grad under inference
        p.requires_grad_(False)
    if hasattr(policy, "generate"):
        policy.generate(text, frame)  # fills the text cache
        specialist = policy.generate(text, frame)
        out["step_params"] = count_params(policy.vision) + specialist.num_params
        out["step_flops"] = measured_flops(lambda: specialist(frame, state))
        out["generation_flops"] = measured_flops(lambda: policy.generate(text, frame))
        out["generated_params"] = specialist.num_params
        out["hn_calls_per_episode"] = 1
    else:
        batch = {pc.image_key: frame, keys.context_key(pc.image_key): frame, keys.OBS_STATE: state,
                 keys.INSTRUCTION: [text]}
        policy.predict_action_chunk(batch)  # fills the text cache
        out["step_params"] = count_params(policy)  # the text encoder is not among the policy's parameters
        out["step_flops"] = measured_flops(lambda: policy.predict_action_chunk(batch))
        out["hn_calls_per_episode"] = 0
    return out


def evaluate(run_dir: Path, args, tasks: tuple[str, ...], work: Path, text) -> dict[str, Any]:
    """Closed-loop success per task of one run (reused from WORK/eval while the run and the settings match)."""
    from hyperpolicy.utils.io import atomic_write_json
    from hyperpolicy.vla.evaluate import VLAEvalConfig, evaluate_vla
    from hyperpolicy.vla.train import load_vla_run

    cfg = VLAEvalConfig(tasks=tasks, episodes_per_task=args.eval_episodes, seed=args.eval_seed, workers=args.workers,
                        max_episode_steps=args.eval_max_steps, progress=not args.no_progress)
    run = load_vla_run(run_dir, text=text)
    cache = work / "eval" / f"{run_dir.name}.json"
    from hyperpolicy.runs import RunDir

    ckpt = RunDir(run_dir).last_checkpoint()  # a run trained anew (same step count) is evaluated anew
    key = {"eval": cfg.to_dict() | {"progress": None, "workers": None}, "step": run.step,
           "checkpoint": [ckpt.name, ckpt.stat().st_mtime_ns] if ckpt is not None else None}
    if cache.exists():
        try:
            saved = json.loads(cache.read_text())
        except (OSError, json.JSONDecodeError):
            saved = {}
        if saved.get("key") == json.loads(json.dumps(key)):
            print(f"[bench] {cache}: already evaluated, reusing it")
            return saved["result"]
    result = evaluate_vla(run_dir, cfg, run=run if cfg.workers == 1 else None)
    result["cost"] = step_cost(run)
    atomic_write_json(cache, {"key": key, "result": result})
    return result


# ---------------------------------------------------------------------------------------------- the benchmark


def run(args) -> int:
    from hyperpolicy.envs.manipulation.metaworld_env import resolve_tasks
    from hyperpolicy.runs import RunDir
    from hyperpolicy.utils.io import atomic_write_json, atomic_write_text
    from hyperpolicy.vla.encoders import TextEncoder

    t_start = time.perf_counter()
    machine = start_machine_record()
    work, docs = Path(args.work), Path(args.docs)
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    unknown = [m for m in methods if m not in METHODS]
    if unknown or not methods:
        raise ValueError(f"--methods: unknown {unknown}; choose from {list(METHODS)}")
    for flag, value in (("--seeds", args.seeds), ("--steps", args.steps), ("--eval-episodes", args.eval_episodes),
                        ("--episodes-per-task", args.episodes_per_task), ("--batch-size", args.batch_size)):
        if value < 1:
            raise ValueError(f"{flag} must be >= 1, got {value}")
    tasks = resolve_tasks(args.tasks)
    overrides = parse_overrides(args.policy_overrides, methods)
    check_settings(work, {"tasks": list(tasks), "episodes_per_task": args.episodes_per_task,
                          "image_size": args.image_size, "camera": args.camera, "steps": args.steps,
                          "batch_size": args.batch_size, "policy_overrides": overrides})
    # ---- DATA
    data = collect(work, args, tasks)
    timings_path = work / "train_seconds.json"
    timings = json.loads(timings_path.read_text()) if timings_path.exists() else {}
    texts: dict[str, TextEncoder] = {}
    results: dict[str, dict[str, Any]] = {m: {"seeds": {}} for m in methods}
    for method in methods:
        for seed in range(args.seeds):
            name = f"{method}_s{seed}"
            # ---- TRAIN
            text_name = overrides[method].get("text_encoder", "minilm")
            text = texts.get(text_name) if method != "base" else None
            if method != "base" and text is None:
                text = texts[text_name] = TextEncoder(text_name)
            run_dir = work / "runs" / name
            reused, t0 = RunDir(run_dir).is_complete(), time.perf_counter()
            try:
                train_or_resume(method, data, overrides[method], seed, args, run_dir, text)
            finally:  # an interrupted call's training time counts too (the run resumes from its checkpoint)
                if not reused:
                    timings[name] = timings.get(name, 0.0) + time.perf_counter() - t0
                    atomic_write_json(timings_path, timings)
            # ---- EVAL
            ev = evaluate(run_dir, args, tasks, work, text)
            rd = RunDir(run_dir)
            raw = rd.read_config()
            rows = rd.read_metrics()
            sps = [r["samples_per_s"] for r in rows if "samples_per_s" in r]
            results[method]["seeds"][str(seed)] = {
                "run": str(run_dir), "config": {k: v for k, v in raw.items() if k != "env"},
                "train_seconds": timings[name], "train_samples_per_s": float(np.median(sps)) if sps else None,
                "steps": ev["step"], "success": {t: r["success"] for t, r in ev["tasks"].items()},
                "mean_success": ev["mean_success"], "eval_seconds": ev["seconds"], "cost": ev["cost"]}
            print(f"[bench] {name}: mean success {ev['mean_success']:.2f} (" +
                  ", ".join(f"{t} {r['success']:.2f}" for t, r in ev["tasks"].items()) + ")")
    # ---- REPORT
    for res in results.values():
        seeds = list(res["seeds"].values())
        res["success"] = {t: float(np.mean([s["success"][t] for s in seeds])) for t in tasks}
        res["mean_success"] = float(np.mean([s["mean_success"] for s in seeds]))
        res["mean_success_std"] = float(np.std([s["mean_success"] for s in seeds]))
        for group, members in (("precise", [t for t in tasks if t in PRECISE_TASKS]),
                               ("large_object", [t for t in tasks if t not in PRECISE_TASKS])):
            res[f"mean_success_{group}"] = float(np.mean([res["success"][t] for t in members])) if members else None
        res["cost"] = seeds[0]["cost"]
    payload = {
        "command": command_line(args),
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
        "machine": end_machine_record(machine),
        "settings": {"tasks": list(tasks), "episodes_per_task": args.episodes_per_task, "image_size": args.image_size,
                     "camera": args.camera, "steps": args.steps, "batch_size": args.batch_size, "seeds": args.seeds,
                     "preset": "cpu", "policy_overrides": overrides, "eval_episodes_per_task": args.eval_episodes,
                     "eval_seed": args.eval_seed, "eval_max_steps": args.eval_max_steps, "action_mode": "first"},
        "methods": results,
        "minutes_this_invocation": (time.perf_counter() - t_start) / 60,
    }
    docs.mkdir(parents=True, exist_ok=True)
    plot(payload, methods, list(tasks), docs / "hypervla.png")
    atomic_write_text(docs / "hypervla.md", markdown(payload, methods, list(tasks)))
    atomic_write_json(docs / "hypervla.json", payload)
    if args.json:
        atomic_write_json(args.json, payload)
    print(f"[bench] wrote {docs / 'hypervla.md'}, {docs / 'hypervla.json'}, {docs / 'hypervla.png'} "
          f"in {payload['minutes_this_invocation']:.1f} min")
    return 0


# ---------------------------------------------------------------------------------------------- the report


def command_line(args) -> str:
    """The invocation, every option spelled out (flags that are off and options left unset omitted)."""
    parts = ["hyperpolicy", "bench", "hypervla"]
    for k, v in vars(args).items():
        if k in ("func", "command", "bench") or v is None or v is False:
            continue
        parts.append(f"--{k.replace('_', '-')}")
        if v is not True:
            parts.append(shlex.quote(str(v)))
    return " ".join(parts)


def _count(n: int | None) -> str:
    if n is None:
        return "–"
    for unit, scale in (("G", 1e9), ("M", 1e6), ("k", 1e3)):
        if n >= scale:
            return f"{n / scale:.2f}{unit}"
    return str(n)


def markdown(p: dict, methods: list[str], tasks: list[str]) -> str:
    s, res = p["settings"], p["methods"]
    fmt = lambda v: "–" if v is None else f"{v:.2f}"  # noqa: E731
    lines = [
        "# HyperVLA vs the monolithic VLA vs the base policy (Meta-World, closed loop)", "",
        f"Produced by `{p['command']}` on {p['date']}.", "",
        f"Machine: {machine_markdown(p['machine'])}.", "",
        f"{len(tasks)} tasks, {s['episodes_per_task']} scripted demonstrations per task ({s['image_size']} px, "
        f"{s['camera']} camera, proprio), {s['steps']:,} gradient steps of batch {s['batch_size']} per run for every "
        f"method (`cpu` presets), {s['seeds']} seed(s). Evaluation: seen tasks from new layouts (MT1 seed "
        f"{s['eval_seed']}; the demonstrations used 0), {s['eval_episodes_per_task']} episodes per task, first action "
        "of each predicted chunk; success per task, mean over seeds.", "",
        "| task | " + " | ".join(LABELS[m] for m in methods) + " |",
        "| --- | " + " | ".join("---:" for _ in methods) + " |",
    ]
    for t in tasks:
        lines.append(f"| {t} | " + " | ".join(fmt(res[m]["success"][t]) for m in methods) + " |")
    lines.append("| **mean** | " + " | ".join(f"**{res[m]['mean_success']:.2f}**" for m in methods) + " |")
    if any(t in PRECISE_TASKS for t in tasks) and any(t not in PRECISE_TASKS for t in tasks):
        lines.append("| mean, large-object tasks | " + " | ".join(fmt(res[m]["mean_success_large_object"])
                                                           for m in methods) + " |")
        lines.append("| mean, precise-position tasks | " + " | ".join(fmt(res[m]["mean_success_precise"])
                                                               for m in methods) + " |")
    lines += ["", "| method | trainable params | params run per step | FLOPs per step | HN calls per episode | "
              "training time | training samples/s |", "| --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for m in methods:
        c = res[m]["cost"]
        seeds = list(res[m]["seeds"].values())
        sps = [x["train_samples_per_s"] for x in seeds if x["train_samples_per_s"]]
        hn = "1 (generates {} params)".format(_count(c["generated_params"])) if c["hn_calls_per_episode"] else "–"
        lines.append(f"| {LABELS[m]} | {_count(c['trainable_params'])} | {_count(c['step_params'])} | "
                     f"{_count(c['step_flops'])} | {hn} | "
                     f"{np.mean([x['train_seconds'] for x in seeds]) / 60:.1f} min | "
                     f"{np.mean(sps) if sps else float('nan'):.0f} |")
    lines += ["", "Params run per step exclude the frozen text encoder (its tokens are cached per instruction). "
              "HyperVLA's hypernetwork runs once per episode, at reset, from the instruction and the first frame "
              "(" + (f"{_count(res['hypervla']['cost']['generation_flops'])} FLOPs" if "hypervla" in res else "")
              + "); every later step runs only the shared vision encoder and the generated head. FLOPs: "
              "`torch.utils.flop_counter` at batch 1 (matmuls and convolutions). Training time: this machine, "
              "summed over resumed invocations.", "", "![success per task](hypervla.png)", ""]
    return "\n".join(lines) + "\n"


def plot(p: dict, methods: list[str], tasks: list[str], path: Path) -> None:
    """Grouped bars: success per task and the mean, one colour per method."""
    from matplotlib.figure import Figure

    names = [*tasks, "mean"]
    fig = Figure(figsize=(max(6.0, 0.9 * len(names) + 2), 3.8))
    ax = fig.add_subplot()
    width = 0.8 / len(methods)
    x = np.arange(len(names))
    for i, m in enumerate(methods):
        r = p["methods"][m]
        ax.bar(x + (i - (len(methods) - 1) / 2) * width, [r["success"][t] for t in tasks] + [r["mean_success"]],
               width, label=LABELS[m])
    ax.set_xticks(x, [n.removesuffix("-v3") for n in names], rotation=35, ha="right", fontsize=8)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success")
    ax.set_title(f"Meta-World, seen tasks from new seeds ({p['settings']['steps']:,} steps per run)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    tmp.replace(path)
