"""``hyperpolicy bench hyperlora``: adapt a pretrained monolithic VLA to new Meta-World tasks with HyperLoRA,
MT-LoRA and ST-LoRA from K demonstrations per task (thesis ch. 9, Table 9.1; issue 12, section 6).

One command, resumable, every step reusing what an earlier invocation finished:

    # SPLIT  source / adaptation / unseen tasks from the committed split (``envs.manipulation.splits``:
    #        MT10; reliable-expert tasks outside MT10; held-out ones), or --split FILE
    # DATA   WORK/demos/source (source tasks x --source-episodes) and WORK/demos/target (adaptation tasks x max K),
    #        ``demos collect`` with --collect-workers processes; the collector resumes and appends by itself
    # SOURCE the monolithic VLA pretrained on the source tasks: --source RUN reuses one (e.g. bench hypervla's
    #        monolithic run), else WORK/runs/source is trained (or reused / resumed) with its cpu preset
    # ADAPT  method x K x seed -> WORK/runs/<method>_k<K>_s<seed>: ``vla train --policy <method> --pretrained
    #        SOURCE --episodes-per-task K`` (the one BC loop; finished runs reused, interrupted ones resumed);
#        full-ft, the reference row: ``vla train --policy monolithic --init-from SOURCE`` (every weight trained,
#        at --full-ft-lr)
    # EVAL   closed loop, new layouts (MT1 seed --eval-seed): adaptation tasks; unseen tasks zero-shot (HyperLoRA
    #        generates adapters from the new instruction, MT-LoRA applies its shared adapter; ST-LoRA has no
    #        adapter for them: n/a); source tasks after adaptation (forgetting; ST-LoRA: n/a); the source VLA
    #        itself on all three groups as the reference. Results cached in WORK/eval/<run>__<group>.json
    # REPORT docs/results/hyperlora.{json,md,png}: success by K (adaptation, unseen, source), each with its 95 %
    #        interval (``*_ci``: a bootstrap over seeds and the episodes of each task, ``utils.stats``), trainable
    #        parameters and adapter memory for T tasks, the targets judged on the intervals (met / missed / tie)
    #        (--name picks the file stem)

Intervals that can rank methods need episodes: ``--eval-episodes 10`` (issue 25) rather than the default 1, which
keeps the runtimes measured below (with 1 episode per task an interval holds the spread over seeds alone).
``--side-eval-episodes N`` gives the unseen and forgetting groups their own (smaller) count. Evaluation is what
costs on a CPU: a rendered 64 px Meta-World frame takes ~10 ms on llvmpipe (physics 0.2 ms, the policy ~5 ms), so an
episode that fails takes ~3 s, and 10 episodes of 27 adaptation tasks ~13 min per run.

Spreading one benchmark over processes or machines: ``--only source,hyperlora_k1_s0,...`` runs just those jobs
(``source``: the source's evaluation; ``<method>_k<K>_s<seed>``: one adaptation run and its evaluations), in order,
on the shared --work, and writes no page; several such invocations with the same settings (one per core, one per
node) share the data, runs and evaluation caches. Then one invocation without ``--only`` writes the page, or with
``--finished-only`` the page from the runs finished so far (trained nothing; each row counts its seeds).

``--obs state`` swaps the camera frame for the simulator's 39-D state (``VLAConfig.obs``, as bench hypervla): the
source VLA is pretrained on it and every adapted method inherits it from its base (the demonstrations always record
the state); the frozen base includes the state encoder.

WORK/settings.json records what decides the data and the runs; a later invocation with other values is refused,
naming the file and the fields (bench hypervla's rule).

Evaluation runs in this process by default (``--workers 1``) on one env per task made once for every run (making a
Meta-World env takes ~4 s on this machine; an episode does not depend on the env's history).

Measured with ``--obs state`` (docs/results/hyperlora_state.md, 2026-12-20, beside three other jobs on 2 cores):
with ``--source`` reused, the invocation took 45 min: 308 s collecting 27 x 10 target demonstrations, the rest for
24 adaptation runs (4 methods x K in {1, 5, 10} x 2 seeds, 300 steps of batch 32), each evaluated on 46 tasks.
With images (docs/results/hyperlora.md, 2026-12-21, nothing else running; ``--source`` reused, a 6,000-step image
monolithic VLA that took 57 min beside other runs): 1 seed of hyperlora, mt-lora, st-lora (9 runs) took 33.5 min,
~4.5 min per run evaluated on 41 tasks (75 s of it training); seed 1's 9 runs took 37.2 min more (partly beside
the quickstart), so the default 2 seeds take about 70 min plus the source.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hyperpolicy.bench.common import (
    INTERVAL_NOTE,
    STD_NOTE,
    BenchConfig,
    BenchRun,
    BenchSettingsError,
    add_bench,
    as_interval,
    bench_config,
    collect_demos,
    difference,
    episode_outcomes,
    episode_stack,
    evaluate_cached,
    fmt_interval,
    interval,
    interval_settings,
    page_header,
    parse_choices,
    parse_groups,
    parse_int_list,
    save_figure,
    timed_training,
    train_vla,
    verdict_markdown,
)

METHODS = ("hyperlora", "mt-lora", "st-lora", "full-ft")
FULL_FT = "full-ft"
"""The reference row: every weight of the source VLA trained (``vla train --policy monolithic --init-from SOURCE``)."""
VARIANT_LABELS = {FULL_FT: "full fine-tuning", "source": "source VLA (no adaptation)"}
"""This bench's own rows, of the source's monolithic VLA: their label (a method not listed: its policy's ``label``)."""
GROUPS = ("adaptation", "unseen", "source")
GROUP_LABELS = {"adaptation": "adaptation tasks", "unseen": "unseen tasks (zero-shot)",
                "source": "source tasks (forgetting)"}
MEMORY_TASKS = (10, 30, 100)
"""Numbers of tasks T for the adapter-memory column (plus the split's adaptation tasks)."""


def method_policy(method: str) -> str:
    """The VLA policy a method trains (full fine-tuning: the source's monolithic VLA)."""
    return "monolithic" if method == FULL_FT else method


def label(method: str) -> str:
    """A row's label: the method's policy's ``label``, or this bench's own (``VARIANT_LABELS``)."""
    from hyperpolicy.vla.policies import policy_class

    return VARIANT_LABELS[method] if method in VARIANT_LABELS else policy_class(method_policy(method)).label


def zero_shot(method: str) -> bool:
    """Whether a method can act on a task it has no data for: its policy's ``zero_shot`` (ST-LoRA holds one adapter
    per training task, nothing for another; full fine-tuning is the monolithic VLA, which reads any instruction)."""
    from hyperpolicy.vla.policies import policy_class

    return policy_class(method_policy(method)).zero_shot


@dataclass(kw_only=True)
class HyperLoRABenchConfig(BenchConfig):
    """``bench hyperlora``'s flags."""

    work: str = "runs/bench_hyperlora"
    """demos, runs and eval results"""
    docs: str = "docs/results"
    """markdown + JSON + PNG output folder"""
    json: str | None = None
    """also write the results JSON here"""
    name: str = "hyperlora"
    """file stem of the results in --docs"""
    split: str = "hyperlora"
    """task split: a committed name (hyperlora: splits/hyperlora.json) or a JSON file"""
    max_adaptation_tasks: int | None = None
    """use only the first N adaptation tasks"""
    max_unseen_tasks: int | None = None
    """use only the first N unseen tasks"""
    forgetting_tasks: int = 5
    """source tasks evaluated after adaptation (the first N)"""
    source: str | None = None
    """reuse this monolithic VLA run as the source (default: train WORK/runs/source)"""
    source_episodes: int = 20
    """demonstrations per source task"""
    source_steps: int = 2_000
    """pretraining steps"""
    shots: str = "1,5,10"
    """K values: demonstrations per adaptation task"""
    methods: str = ",".join(METHODS)
    """comma list of hyperlora, mt-lora, st-lora, full-ft"""
    seeds: int = 2
    """adaptation seeds per method and K"""
    steps: int = 300
    """adaptation steps per run"""
    batch_size: int = 32
    """adaptation batch size"""
    lr: float = 1e-3
    """adaptation peak learning rate"""
    full_ft_lr: float = 3e-4
    """peak learning rate of full fine-tuning (the source's pretraining LR)"""
    ema_decay: float = 0.99
    """EMA decay of the adaptation runs, whose EMA weights are evaluated (0.99^300 = 5 % of the step-1 weights left
    after 300 steps; the preset's 0.999 for 2,000-step training would leave 74 %, i.e. mostly the unadapted base)"""
    image_size: int = 64
    """camera image size (px)"""
    camera: str = "corner"
    """Meta-World camera"""
    obs: str = "image"
    """image: camera frame + proprio; state: the simulator's full state instead of the frame"""
    policy_overrides: str | None = None
    """JSON object {"source"|"all"|method: {field: value}}: policy config fields changed from the cpu presets ("all":
    every adapted method)"""
    eval_episodes: int = 1
    """evaluation episodes per task"""
    side_eval_episodes: int | None = None
    """evaluation episodes per task of the unseen (zero-shot) and forgetting groups (None: --eval-episodes); fewer
    than the adaptation tasks' keeps a ranking run affordable on a CPU, where a rendered episode costs ~3 s"""
    eval_seed: int = 1000
    """MT1 seed of the evaluation layouts"""
    eval_max_steps: int = 200
    """evaluation episode limit"""
    workers: int = 1
    """evaluation env workers (1: in this process, every task's env made once for all runs; 0: one per usable core,
    each evaluation making its own)"""
    collect_workers: int = 2
    """demonstration collection processes"""
    no_progress: bool = False
    """no progress bars"""
    only: str | None = None
    """comma list of jobs to run, in this order, writing no page: ``source`` (the source VLA's evaluation) and
    ``<method>_k<K>_s<seed>`` (one adaptation run and its evaluation); one invocation per core or per machine on the
    same --work, then one without --only writes the page"""
    finished_only: bool = False
    """train nothing: the page from the finished runs (an unfinished or missing run is left out; each row says how
    many seeds it has)"""

    def __post_init__(self) -> None:
        parse_choices(self.methods, METHODS, "--methods", required=True)
        parse_int_list(self.shots, "--shots")
        self.at_least(1, "seeds", "steps", "eval_episodes", "source_episodes", "batch_size", "source_steps",
                      "collect_workers")
        if not 0 <= self.ema_decay < 1:
            raise ValueError(f"--ema-decay must be in [0, 1), got {self.ema_decay}")
        self.at_least(0, "forgetting_tasks")
        self.at_least(1, "side_eval_episodes")
        if not self.name or Path(self.name).name != self.name or self.name.startswith("."):
            raise ValueError(f"--name: expected a plain file stem (no folders), got {self.name!r}")


def register(sub) -> None:
    add_bench(sub, "hyperlora", HyperLoRABenchConfig, run,
              extra={"obs": {"choices": ["image", "state"]}, "source": {"metavar": "RUN"},
                     "policy_overrides": {"metavar": "JSON"}},
              help="HyperLoRA vs MT-LoRA vs ST-LoRA adapting a monolithic VLA (~2 h on 2 cores)",
              description="Pretrains (or reuses) a monolithic VLA on the source tasks, adapts it with each method "
                          "from K demonstrations per adaptation task, evaluates closed loop on the adaptation, unseen "
                          "and source tasks, and writes NAME.md/.json/.png to --docs. A rerun continues where it "
                          "stopped.")


# ---------------------------------------------------------------------------------------------- settings


def parse_overrides(text: str | None, methods: list[str], obs: str = "image") -> dict[str, dict[str, Any]]:
    """``--policy-overrides`` (+ ``--obs``) -> {"source": ..., method: ...} ("all" merged under each adapted
    method's own; ``obs: state`` under every one: an adapted method must match its base's)."""
    raw = parse_groups(text, ("source", "all", *METHODS), "--policy-overrides")
    from hyperpolicy.vla.policies import make_config

    obs_field = {"obs": "state"} if obs == "state" else {}
    source = {**obs_field, **raw.get("source", {})}
    try:
        make_config("monolithic", "cpu", **source)
    except (TypeError, ValueError) as e:
        raise ValueError(f"--policy-overrides: source: {e}") from None
    return {"source": source, **{m: {**obs_field, **raw.get("all", {}), **raw.get(m, {})} for m in methods}}


def task_groups(args) -> dict[str, tuple[str, ...]]:
    """{"adaptation", "unseen", "source" (the pretraining tasks), "forgetting"} task lists."""
    from hyperpolicy.envs.manipulation.splits import load_split

    split = load_split(args.split)
    out = {"adaptation": split.adaptation[:args.max_adaptation_tasks],
           "unseen": split.unseen[:args.max_unseen_tasks], "source": split.source}
    out["forgetting"] = split.source[:args.forgetting_tasks]
    return out


# ---------------------------------------------------------------------------------------------- the steps


def evaluate(run_dir: Path, group: str, tasks: tuple[str, ...], args, work: Path, run, envs: dict
             ) -> dict[str, Any]:
    """Closed-loop success per task of one run on one task group (cached in WORK/eval while run and settings
    match); with one worker in this process, on the envs of ``envs`` (made once for all runs). The unseen and
    forgetting groups run ``--side-eval-episodes`` per task when it is set."""
    if group != "adaptation" and args.side_eval_episodes is not None:
        args = dataclasses.replace(args, eval_episodes=args.side_eval_episodes)
    return evaluate_cached(work / "eval" / f"{run_dir.name}__{group}.json", run_dir, run, tasks, args, envs=envs,
                           quiet=True, key={"run": str(run_dir)})


def cost(policy, n_adaptation: int) -> dict[str, Any]:
    """Trainable parameters (``parameter_report``) and adapter bytes for T tasks; for full fine-tuning (no
    adapters) every parameter, and the bytes of the one fine-tuned copy that serves every task."""
    tasks = sorted({n_adaptation, *MEMORY_TASKS})
    if not hasattr(policy, "parameter_report"):
        params = list(policy.parameters())
        total, trainable = sum(p.numel() for p in params), sum(p.numel() for p in params if p.requires_grad)
        nbytes = sum(p.numel() * p.element_size() for p in params)
        return {"total_params": total, "trainable_params": trainable, "adapter_params": None,
                "trainable_by_module": None, "adapter_numel_per_task": None,
                "adapter_bytes": {str(t): nbytes for t in tasks}, "rank": None}
    report = policy.parameter_report()
    return {"total_params": report.total, "trainable_params": report.trainable, "adapter_params": report.adapters,
            "trainable_by_module": report.by_module, "adapter_numel_per_task": policy.adapter_numel,
            "adapter_bytes": {str(t): policy.adapter_bytes(t) for t in tasks}, "rank": policy.config.rank}


def adapt_and_evaluate(method: str, k: int, seed: int, args, work: Path, source_run: Path, target: Path, text,
                       eval_groups: dict[str, tuple[str, ...]], envs: dict) -> tuple[dict[str, Any], Any]:
    """One ADAPT + EVAL job: run WORK/runs/<method>_k<K>_s<seed> trained (or reused / resumed) from ``source_run`` on
    K demonstrations per task of ``target``, then evaluated on every group it can act on (cached). Returns its
    entry: {run, steps, train_seconds, <group>, <group>_tasks, <group>_episodes} (a group it has no adapter for:
    None) and the loaded run."""
    from hyperpolicy.vla.train import VLATrainConfig, load_vla_run

    name = f"{method}_k{k}_s{seed}"
    run_dir = work / "runs" / name
    start = ({"policy": "monolithic", "init_from": str(source_run), "lr": args.full_ft_lr}
             if method == FULL_FT else {"policy": method, "pretrained": str(source_run), "lr": args.lr})
    cfg = VLATrainConfig.preset_config(
        "cpu", data=str(target), **start,
        policy_overrides=parse_overrides(args.policy_overrides, [method], args.obs)[method], episodes_per_task=k,
        seed=seed, steps=args.steps, batch_size=args.batch_size, warmup_steps=min(50, max(1, args.steps // 10)),
        ema_decay=args.ema_decay, checkpoint_every=max(1, min(100, args.steps)), keep_checkpoints=1,
        progress=not args.no_progress)
    timings = timed_training(work / "train_seconds.json", name, run_dir, train_vla, cfg, run_dir, text)
    run = load_vla_run(run_dir, text=text)
    entry: dict[str, Any] = {"run": str(run_dir), "steps": run.step, "train_seconds": timings.get(name)}
    for g, tasks in eval_groups.items():
        if not tasks or (g != "adaptation" and not zero_shot(method)):
            entry[g] = None
            continue
        ev = evaluate(run_dir, g, tasks, args, work, run, envs)
        entry[g] = ev["mean_success"]
        entry[f"{g}_tasks"] = {t: r["success"] for t, r in ev["tasks"].items()}
        entry[f"{g}_episodes"], derived = episode_outcomes(ev)  # the intervals' units
        if derived:
            entry["episodes_derived"] = True  # rate x episodes: no per-episode outcomes
    return entry, run


# ---------------------------------------------------------------------------------------------- the benchmark


def run(args) -> int:
    from hyperpolicy.runs import RunDir
    from hyperpolicy.vla.train import VLATrainConfig, load_vla_run

    args = bench_config(args, HyperLoRABenchConfig)
    bench = BenchRun("hyperlora", args)
    work, docs = Path(args.work), Path(args.docs)
    methods = parse_choices(args.methods, METHODS, "--methods", required=True)
    shots = parse_int_list(args.shots, "--shots")
    plan = jobs(args.only, methods, shots, args.seeds)
    # ---- SPLIT
    groups = task_groups(args)
    overrides = parse_overrides(args.policy_overrides, methods, args.obs)
    source_run = Path(args.source) if args.source else work / "runs" / "source"
    bench.guard({"split": {k: list(v) for k, v in groups.items() if k != "forgetting"},
                 "shots": shots, "source": str(args.source) if args.source else None,
                 "source_episodes": args.source_episodes, "source_steps": args.source_steps,
                 "image_size": args.image_size, "camera": args.camera, "obs": args.obs, "steps": args.steps,
                 "batch_size": args.batch_size, "lr": args.lr, "ema_decay": args.ema_decay,
                 "policy_overrides": overrides, **({"full_ft_lr": args.full_ft_lr} if FULL_FT in methods else {})},
                extendable=("policy_overrides",))
    timings_path = work / "train_seconds.json"

    # ---- DATA + SOURCE
    if args.source:
        raw = RunDir(source_run).require_kind("vla", "a VLA run (--source)")
        if raw.get("policy") != "monolithic":
            raise BenchSettingsError(f"{RunDir(source_run).config_path}: policy is {raw.get('policy')!r}; --source "
                                     f"needs a 'monolithic' VLA run")
        src_obs = (raw.get("policy_config") or {}).get("obs", "image")
        if src_obs != args.obs:
            raise BenchSettingsError(f"{RunDir(source_run).config_path}: policy_config.obs is {src_obs!r}, but --obs "
                                     f"is {args.obs!r}; adapt a source VLA trained on the same observations")
        if not RunDir(source_run).is_complete():
            print(f"[bench] {source_run}: not finished; adapting its newest checkpoint")
    else:
        src_data = collect_demos(work / "demos" / "source", groups["source"], args.source_episodes, args,
                                 args.collect_workers)
        src_cfg = VLATrainConfig.preset_config(
            "cpu", data=str(src_data), policy="monolithic", policy_overrides=overrides["source"],
            steps=args.source_steps, batch_size=64 if args.source_steps >= 200 else args.batch_size,
            warmup_steps=min(200, max(1, args.source_steps // 10)),
            checkpoint_every=max(1, min(200, args.source_steps)), progress=not args.no_progress)
        timed_training(timings_path, "source", source_run, train_vla, src_cfg, source_run, None)
    source = load_vla_run(source_run)
    text = source.policy.text
    target = collect_demos(work / "demos" / "target", groups["adaptation"], max(shots), args, args.collect_workers)

    results: dict[str, Any] = {"source": {"run": str(source_run), "step": source.step}}
    envs: dict = {}  # Meta-World envs made once and shared by every in-process evaluation
    try:
        eval_groups = {"adaptation": groups["adaptation"], "unseen": groups["unseen"], "source": groups["forgetting"]}
        # ---- EVAL of the source VLA (the reference: no adaptation)
        for g, tasks in eval_groups.items():
            if tasks and (args.only is None or "source" in (i.strip() for i in args.only.split(","))):
                ev = evaluate(source_run, g, tasks, args, work, source, envs)
                results["source"][g] = ev["mean_success"]
                results["source"][f"{g}_episodes"], _ = episode_outcomes(ev)
                results["source"][f"{g}_ci"] = interval(episode_sample([results["source"]], g), ev["mean_success"])
        # ---- ADAPT + EVAL
        for method, k, seed in plan:
            res = results.setdefault(method, {"runs": {}})
            name = f"{method}_k{k}_s{seed}"
            if args.finished_only and not RunDir(work / "runs" / name).is_complete():
                print(f"[bench] {name}: not finished, left out (--finished-only)")
                continue
            entry, run = adapt_and_evaluate(method, k, seed, args, work, source_run, target, text, eval_groups, envs)
            res["runs"][name] = entry
            if "cost" not in res:
                res["cost"] = cost(run.policy, len(groups["adaptation"]))
            print(f"[bench] {name}: adaptation {entry['adaptation']:.2f}, unseen "
                  f"{_fmt(entry['unseen'])}, source {_fmt(entry['source'])}")
    finally:
        for env in envs.values():
            env.close()
    if args.only is not None:
        print("[bench] --only: the jobs are done; an invocation without --only writes the page")
        return 0
    methods = [m for m in methods if results.get(m, {}).get("runs")]
    if not methods:
        raise BenchSettingsError("--finished-only: no adaptation run is finished in "
                                 f"{work / 'runs'}; nothing to report")
    for method in methods:
        res = results[method]
        for k in shots:
            runs = _k_runs(res, k)
            if not runs:
                res[f"k{k}"] = None
                continue
            res[f"k{k}"] = {g: _mean([r[g] for r in runs]) for g in GROUPS}
            res[f"k{k}"]["adaptation_std"] = float(np.std([r["adaptation"] for r in runs]))
            res[f"k{k}"]["seeds"] = len(runs)
            for g in GROUPS:  # 95 % intervals: a bootstrap over the K's seeds and the episodes of each task
                res[f"k{k}"][f"{g}_ci"] = interval(episode_sample(runs, g), res[f"k{k}"][g])
    # ---- REPORT
    payload = {
        **bench.stamp(),
        "settings": {"split": args.split, "tasks": {k: list(v) for k, v in groups.items()}, "shots": shots,
                     "seeds": args.seeds, "steps": args.steps, "batch_size": args.batch_size, "lr": args.lr,
                     "ema_decay": args.ema_decay, "full_ft_lr": args.full_ft_lr,
                     "source_steps": args.source_steps, "source_episodes": args.source_episodes,
                     "image_size": args.image_size, "camera": args.camera, "obs": args.obs, "preset": "cpu",
                     "policy_overrides": overrides, "eval_episodes_per_task": args.eval_episodes,
                     "side_eval_episodes_per_task": args.side_eval_episodes or args.eval_episodes,
                     "eval_seed": args.eval_seed, "eval_max_steps": args.eval_max_steps, "action_mode": "first"},
        "methods": methods,
        "results": results,
        "targets": targets(results, methods, shots),
        "intervals": interval_settings(),
        "minutes_this_invocation": bench.minutes,
    }
    name = docs / args.name
    bench.write(payload, json=[f"{name}.json", args.json], plots={f"{name}.png": plot},
                page=(f"{name}.md", lambda p: markdown(p, args.name)))
    return 0


def jobs(only: str | None, methods: list[str], shots: list[int], seeds: int) -> list[tuple[str, int, int]]:
    """The adaptation jobs (method, K, seed) to run, in order: every method x K x seed, or ``--only``'s (``source``
    is the source's evaluation, not a job here); an unknown job, or one outside --methods, --shots or --seeds, is
    refused, naming it."""
    if only is None:
        return [(m, k, s) for m in methods for k in shots for s in range(seeds)]
    out = []
    for item in (i.strip() for i in only.split(",")):
        if item == "source":
            continue
        method, _, rest = item.rpartition("_k")
        k, _, seed = rest.partition("_s")
        if method not in methods or not k.isdigit() or int(k) not in shots or not seed.isdigit() \
                or int(seed) >= seeds:
            raise ValueError(f"--only: {item!r} is not a job of this invocation (expected 'source' or "
                             f"<method>_k<K>_s<seed> with a method of --methods {','.join(methods)}, K of --shots "
                             f"{','.join(map(str, shots))} and seed < --seeds {seeds})")
        out.append((method, int(k), int(seed)))
    if not out and "source" not in only.split(","):
        raise ValueError("--only: no job given")
    return out


def _mean(values: list[float | None]) -> float | None:
    vals = [v for v in values if v is not None]
    return float(np.mean(vals)) if vals else None


def _fmt(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.2f}"


def _cell(r: dict[str, Any], g: str) -> str:
    """``r[g]`` with its interval ``r[g + '_ci']`` where there is one (n/a without a value)."""
    return "n/a" if r.get(g) is None else fmt_interval(r[g], r.get(f"{g}_ci"))


def episode_sample(runs: list[dict[str, Any]], group: str) -> np.ndarray | None:
    """The runs' (seeds') per-episode outcomes on ``group``, ``(S, T, E)``; None where a run lacks them (ST-LoRA
    off its adaptation tasks, a JSON from before the intervals) or their counts differ."""
    if not runs or any(r.get(f"{group}_episodes") is None for r in runs):
        return None
    return episode_stack(lambda: [list(r[f"{group}_episodes"].values()) for r in runs])


def _k_runs(res: dict[str, Any], k: int) -> list[dict[str, Any]]:
    return [r for n, r in res["runs"].items() if f"_k{k}_" in n]


def judge(results: dict, a: str, b: str, k: int, scale: float = 1.0) -> dict[str, Any]:
    """"a >= scale x b" on the adaptation tasks at K = ``k``, judged on the 95 % interval of a - scale x b (episodes
    paired by evaluation layout, seeds independent): met when the interval lies at or above 0 (``scale`` 1: above
    0, a comparison), missed when below 0, else a tie. Without per-episode outcomes, on the means alone (a
    zero-width interval)."""
    from hyperpolicy.utils.stats import difference_verdict, threshold_verdict

    va, vb = results[a][f"k{k}"]["adaptation"], results[b][f"k{k}"]["adaptation"]
    sa, sb = episode_sample(_k_runs(results[a], k), "adaptation"), episode_sample(_k_runs(results[b], k), "adaptation")
    diff, ci = difference(va, vb, sa, sb, scale=scale)
    iv = as_interval(diff, ci)
    verdict = difference_verdict(iv) if scale == 1.0 else threshold_verdict(iv, 0.0)
    return {a: va, b: vb, "scale": scale, "difference": diff, "difference_ci": ci, "verdict": verdict}


def targets(results: dict, methods: list[str], shots: list[int]) -> dict[str, Any]:
    """The issue's targets, computed from the numbers (absent where a method was not run). The boolean fields are
    True only where the 95 % interval says the target is met; ``judged`` holds, per target, the numbers, the interval
    of the difference and the verdict ("met", "missed" or "tie": see ``judge``). "HyperLoRA >= MT-LoRA" is judged on
    HyperLoRA - MT-LoRA (above 0: met), "within 10 % of ST-LoRA" on HyperLoRA - 0.9 ST-LoRA (lower bound >= 0:
    met) at every K (all met: met; one missed: missed)."""
    from hyperpolicy.utils.stats import all_verdict

    out: dict[str, Any] = {}
    judged: dict[str, Any] = {}
    def ran(k: int, *ms: str) -> bool:  # every method has a finished run at K
        return all(results[m].get(f"k{k}") is not None for m in ms)

    if "hyperlora" in methods and "mt-lora" in methods:
        for k in (1, 5):
            if k in shots and ran(k, "hyperlora", "mt-lora"):
                judged[f"hyperlora_ge_mt_lora_k{k}"] = j = judge(results, "hyperlora", "mt-lora", k)
                out[f"hyperlora_ge_mt_lora_k{k}"] = j["verdict"] == "met"
    if "hyperlora" in methods and "st-lora" in methods:
        verdicts = []
        for k in (k for k in shots if ran(k, "hyperlora", "st-lora")):
            judged[f"hyperlora_within_10pct_of_st_lora_k{k}"] = j = judge(results, "hyperlora", "st-lora", k, 0.9)
            verdicts.append(j["verdict"])
        # a K without runs of both (--finished-only): "every K" can be missed at the others, not met (None)
        verdict = (all_verdict(verdicts) if verdicts and (len(verdicts) == len(shots) or "missed" in verdicts)
                   else None)
        judged["hyperlora_within_10pct_of_st_lora_every_k"] = {"verdict": verdict}
        out["hyperlora_within_10pct_of_st_lora_every_k"] = verdict == "met"
        ch, cs = results["hyperlora"]["cost"]["adapter_bytes"], results["st-lora"]["cost"]["adapter_bytes"]
        out["adapter_memory_ratio_hyperlora_to_st_lora"] = {t: ch[t] / cs[t] for t in ch}
    if judged:
        out["judged"] = judged
    return out


# ---------------------------------------------------------------------------------------------- the report


def _bytes(n: int) -> str:
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= scale:
            return f"{n / scale:.2f} {unit}"
    return f"{n} B"


def markdown(p: dict, name: str = "hyperlora") -> str:
    s, res, methods = p["settings"], p["results"], p["methods"]
    tasks = s["tasks"]
    src = res["source"]
    side_n = s.get("side_eval_episodes_per_task", s["eval_episodes_per_task"])
    side = "" if side_n == s["eval_episodes_per_task"] else f" ({side_n} episode(s) per task for these two groups)"
    obs = ("the simulator's 39-D state instead of the camera frame" if s.get("obs") == "state" else
           f"{s['image_size']} px {s['camera']} camera frame") + " + proprio"
    lines = [
        *page_header("HyperLoRA vs MT-LoRA vs ST-LoRA: adapting a pretrained monolithic VLA (Meta-World, closed "
                     "loop)", p),
        f"Observations: {obs}.", "",
        f"Source: the monolithic VLA (`cpu` preset) pretrained on {len(tasks['source'])} tasks "
        f"({src['step']:,} steps; `{src['run']}`). Adaptation: {len(tasks['adaptation'])} tasks outside MT10 with "
        f"reliable scripted experts (split `{s['split']}`), K demonstrations each, {s['steps']:,} steps of batch "
        f"{s['batch_size']} per run (LR {s['lr']:g}, EMA decay {s.get('ema_decay', 0.999):g}, the EMA weights "
        f"evaluated), {s['seeds']} seed(s); the base (its image or state encoder "
        f"included) is frozen, adapters (or "
        f"HyperLoRA's hypernetwork) and the action head are trained. Evaluation: new layouts (MT1 seed "
        f"{s['eval_seed']}), {s['eval_episodes_per_task']} episode(s) per task, at most {s['eval_max_steps']} steps, "
        f"first action of each chunk; {len(tasks['unseen'])} unseen tasks zero-shot, the first "
        f"{len(tasks['forgetting'])} source tasks for forgetting{side}. Mean success over tasks, then "
        f"seeds; ± is the std over seeds ({STD_NOTE})."
        + (f" {INTERVAL_NOTE}." if p.get("intervals") else "")
        + (" With 1 episode per task an interval holds the spread over seeds alone." if p.get("intervals") and
           s["eval_episodes_per_task"] == 1 else ""), "",
        "| method | K | " + " | ".join(GROUP_LABELS[g] for g in GROUPS) + " | seeds |",
        "| --- | ---: | " + " | ".join("---:" for _ in GROUPS) + " | ---: |",
        f"| {label('source')} | 0 | " + " | ".join(_cell(src, g) for g in GROUPS) + " | – |",
    ]
    for m in methods:
        for k in s["shots"]:
            r = res[m][f"k{k}"]
            if r is None:  # --finished-only: no finished run at this K
                continue
            lines.append(f"| {label(m)} | {k} | {_cell(r, 'adaptation')} ± {r['adaptation_std']:.2f} | "
                         f"{_cell(r, 'unseen')} | {_cell(r, 'source')} | {r.get('seeds', s['seeds'])} |")
    mem_tasks = list(res[methods[0]]["cost"]["adapter_bytes"])
    lines += ["", "| method | rank | trainable params | adapter params per task | " +
              " | ".join(f"adapter memory, T = {t}" for t in mem_tasks) + " |",
              "| --- | ---: | ---: | ---: | " + " | ".join("---:" for _ in mem_tasks) + " |"]
    for m in methods:
        c = res[m]["cost"]
        per_task = "all weights" if c["adapter_numel_per_task"] is None else f"{c['adapter_numel_per_task']:,}"
        lines.append(f"| {label(m)} | {c['rank'] or '–'} | {c['trainable_params']:,} | {per_task} | "
                     + " | ".join(_bytes(c["adapter_bytes"][t]) for t in mem_tasks) + " |")
    lines += ["", "Adapter memory is what serving T tasks stores besides the frozen base and the action head "
              "(float32): HyperLoRA its hypernetwork (constant in T), MT-LoRA its one adapter, ST-LoRA one adapter "
              "per task. ST-LoRA has no adapter for unseen or source tasks (n/a)." +
              (" Full fine-tuning trains every weight of the source VLA and stores one fine-tuned copy of the "
               f"whole model for all tasks (its peak LR {s['full_ft_lr']:g})." if FULL_FT in methods else "")]
    t = p["targets"]
    judged = t.get("judged", {})

    def verdict(key: str) -> str:  # the interval's verdict; a JSON from before the intervals: its boolean
        if key in judged:
            j = judged[key]
            diff = "" if "difference" not in j else f" ({fmt_interval(j['difference'], j['difference_ci'])})"
            return verdict_markdown(j["verdict"]).split(" (")[0].replace("**", "") + diff
        return "met" if t[key] else "missed"

    checks = []
    for k in (1, 5):
        if f"hyperlora_ge_mt_lora_k{k}" in t:
            checks.append(f"HyperLoRA ≥ MT-LoRA at K = {k} on the adaptation tasks, HyperLoRA - MT-LoRA: "
                          f"{verdict(f'hyperlora_ge_mt_lora_k{k}')}")
    if "hyperlora_within_10pct_of_st_lora_every_k" in t:
        per_k = [f"K = {k}: {verdict(f'hyperlora_within_10pct_of_st_lora_k{k}')}" for k in s["shots"]
                 if f"hyperlora_within_10pct_of_st_lora_k{k}" in judged]
        checks.append("HyperLoRA within 10 % of ST-LoRA at every K, HyperLoRA - 0.9 ST-LoRA: "
                      f"{verdict('hyperlora_within_10pct_of_st_lora_every_k')}"
                      + (f" ({', '.join(per_k)})" if per_k else ""))
    if not src.get("source"):  # the source VLA solves none of its own tasks: nothing was learned to adapt
        lines += ["", "Targets (issue 12): not judged. The source VLA succeeds on none of its own tasks at this "
                  "scale, so this run measures nothing about adaptation (a smoke-scale run; ties between methods "
                  "here mean nothing)."]
    elif checks:
        lines += ["", "Targets (issue 12): " + "; ".join(checks) + "."]
    lines += ["", f"![success by K]({name}.png)", ""]
    return "\n".join(lines) + "\n"


def plot(p: dict, path: Path) -> None:
    """Success against K, one panel per task group, one line per method (the source VLA as a dashed line)."""
    from matplotlib.figure import Figure

    s, res = p["settings"], p["results"]
    fig = Figure(figsize=(10.5, 3.4))
    for i, g in enumerate(GROUPS):
        ax = fig.add_subplot(1, 3, i + 1)
        for m in p["methods"]:
            ys = [(res[m][f"k{k}"] or {}).get(g) for k in s["shots"]]
            if all(y is None for y in ys):
                continue
            ax.plot(s["shots"], [np.nan if y is None else y for y in ys], marker="o", label=label(m))
        if res["source"].get(g) is not None:
            ax.axhline(res["source"][g], ls="--", color="grey", label=label("source"))
        ax.set_xscale("log")
        ax.set_xticks(s["shots"], [str(k) for k in s["shots"]])
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlabel("K demonstrations per adaptation task")
        ax.set_title(GROUP_LABELS[g], fontsize=9)
        if i == 0:
            ax.set_ylabel("success")
            ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)
