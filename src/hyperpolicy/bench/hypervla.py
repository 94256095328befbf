"""``hyperpolicy bench hypervla``: HyperVLA vs the monolithic VLA vs the base policy alone (and the task-embedding
CNN, the plain BC a user would pick instead), closed loop on Meta-World.

One command, resumable, every step reusing what an earlier invocation finished (issue 11, section 6):

    # DATA   scripted-expert demonstrations (``demos collect``: MT10, --episodes-per-task, 64 px corner camera) in
    #        WORK/demos (the collector resumes and appends by itself), or an existing dataset (--demos)
    # TRAIN  every variant x seed for the same step budget and batch into WORK/runs/V_sS: the three methods with
    #        --seeds seeds, the HyperVLA ablations (--ablations) with one; a finished run is reused, an interrupted
    #        one resumed from its last checkpoint (bit-identical)
    # EVAL   seen tasks from new seeds (MT1 seed 1000; the demonstrations used 0) with ``vla.evaluate``, and again
    #        with unseen paraphrases for the policies that read the instruction; kept in WORK/eval and reused while
    #        run step and eval settings match
    # COST   per variant: trainable parameters, parameters and FLOPs run per control step, batch-1 latency per
    #        step (torch eager and onnxruntime), HyperVLA's one HN call per episode (FLOPs, latency)
    # REPORT after every evaluated run: JSON + markdown tables + PNG plots in --docs (--name.json/.md/*.png):
    #        success per task, mean, large-object / precise-position means, paraphrases, the cost table, the
    #        issue's targets (met or missed, from these numbers)

``--obs state`` swaps the camera frame for the simulator's full 39-D state (``VLAConfig.obs``): the fast check.
WORK/settings.json records what decides the data and the runs (tasks, demonstrations, image size, camera, obs,
steps, batch size, preset, policy overrides); a later invocation with other values is refused, naming the file and
the fields.

Presets (``--preset``): ``cpu`` (the policies' cpu sizes; defaults 2,000 steps of batch 64, 1 seed, 20
demonstrations per task, 5 evaluation episodes per task), ``rank`` (the cpu preset's models, data and runs with the
protocol of a benchmark that can rank methods, issue 25: 3 seeds and 10 evaluation episodes per task, i.e. 100
episodes per seed on MT10) and ``thesis`` (the thesis' model sizes and protocol: 100,000 steps of batch 256, 2
seeds, 50 demonstrations per task, 20 evaluation episodes; a GPU job). Flags given explicitly override the preset's
values. ``rank`` trains the same runs as ``cpu`` (its work folder can grow a ``cpu`` one by seeds 1 and 2); its
cost is an estimate, not a measurement: from the per-run times of docs/results/hypervla.json (2026-12-20, 6,000
steps, 5 episodes), about 22 min of training and 40 min of evaluation (paraphrases included) per seed of the four
methods at 2,000 steps and 10 episodes, so about 3 h for 3 seeds on this machine, plus the demonstrations.

Intervals: every mean success carries a 95 % interval, a hierarchical bootstrap over seeds and the episodes of each
task (``utils.stats``; the episodes' outcomes are ``vla.evaluate``'s per-episode ``successes``), and every target
that compares methods or a threshold is judged on its interval: met, missed or a tie (``targets``).

Sizing on this 2-core machine, one thread, a training job beside it (batch 64, 64 px, cpu presets): see
docs/results/hypervla.md for the measured training samples/s of each method.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hyperpolicy.bench.common import (
    INTERVAL_NOTE,
    BenchConfig,
    BenchRun,
    add_bench,
    as_interval,
    bench_config,
    cached_json,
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
    save_figure,
    timed_training,
    train_vla,
    verdict_markdown,
)

METHODS = ("hypervla", "monolithic", "base", "task_cnn")
ABLATIONS: dict[str, tuple[str, dict[str, Any]]] = {
    "hv_no_norm": ("hypervla", {"normalize_context": False}),
    "hv_diffusion": ("hypervla", {"head": "diffusion"}),
    "hv_no_image": ("hypervla", {"hn_first_image": False}),
    "hv_frozen_vision": ("hypervla", {"freeze_vision": True}),
    "hv_text_noise": ("hypervla", {"text_noise": 0.5}),
}
"""Ablation variant -> (policy, config fields changed): the issue's four HyperVLA ablations, one seed each, and
issue 25's instruction-robustness try (noise on the frozen instruction tokens in training)."""
VARIANT_LABELS = {"hv_no_norm": "{}, no context norm.", "hv_diffusion": "{}, diffusion head",
                  "hv_no_image": "{}, HN without first image", "hv_frozen_vision": "{}, frozen vision",
                  "hv_text_noise": "{}, text noise 0.5"}
"""This bench's variants of a policy: their row label, ``{}`` the policy's ``label`` (a method not listed: its
policy's label alone)."""
PRECISE_TASKS = ("reach-v3", "push-v3", "pick-place-v3", "peg-insert-side-v3")
"""The tasks whose goal is a 1-2 pixel dot at 64 px (the issue reports them apart from the large-object ones)."""
BENCH_PRESETS: dict[str, dict[str, Any]] = {
    "cpu": {"steps": 2_000, "batch_size": 64, "seeds": 1, "episodes_per_task": 20, "eval_episodes": 5},
    "rank": {"steps": 2_000, "batch_size": 64, "seeds": 3, "episodes_per_task": 20, "eval_episodes": 10},
    "thesis": {"steps": 100_000, "batch_size": 256, "seeds": 2, "episodes_per_task": 50, "eval_episodes": 20},
}
"""Bench preset -> defaults of the flags left unset (the model sizes come from the policies' preset
``POLICY_PRESETS[name]``)."""
POLICY_PRESETS = {"cpu": "cpu", "rank": "cpu", "thesis": "thesis"}
"""Bench preset -> the policies' preset (model sizes, training config) its runs use."""
DEFAULT_STEPS = BENCH_PRESETS["cpu"]["steps"]
TARGET_SUCCESS = 0.85
"""Issue 25's target: HyperVLA's mean success on seen tasks from new layouts (state BC: 0.88; issue 11 asked 0.70)."""
TARGET_LATENCY_RATIO = 0.2
"""Issue 11's target: HyperVLA's per-step latency at most this fraction of the monolithic VLA's."""
TARGET_PRECISE = 0.6
"""Issue 25's target: HyperVLA's mean success on the precise-position tasks."""
TARGET_PARAPHRASE_DROP = 0.10
"""Issue 25's target: HyperVLA's drop from canonical instructions to unseen paraphrases, at most this."""


def variant_policy(variant: str) -> str:
    return ABLATIONS[variant][0] if variant in ABLATIONS else variant


def label(variant: str) -> str:
    """A variant's row label: its policy's ``label``, in this bench's variant of it (``VARIANT_LABELS``)."""
    from hyperpolicy.vla.policies import policy_class

    return VARIANT_LABELS.get(variant, "{}").format(policy_class(variant_policy(variant)).label)


@dataclass(kw_only=True)
class HyperVLABenchConfig(BenchConfig):
    """``bench hypervla``'s flags; the ones left None take the ``--preset``'s values (``BENCH_PRESETS``)."""

    work: str = "runs/bench_hypervla"
    """demos, runs and eval results"""
    docs: str = "docs/results"
    """markdown + JSON + PNG output folder"""
    name: str = "hypervla"
    """basename of the files written to --docs"""
    json: str | None = None
    """also write the results JSON here"""
    preset: str = "cpu"
    """model sizes and protocol defaults: cpu (this machine), rank (cpu models; 3 seeds, 10 evaluation episodes per
    task: intervals that can rank, ~3 h here, estimated) or thesis (the issue's full protocol, a GPU job)"""
    demos: str | None = None
    """use this existing dataset instead of collecting into WORK/demos"""
    tasks: str = "mt10"
    """mt10, mt50 or comma-separated v3 task names"""
    episodes_per_task: int | None = None
    """demonstrations per task (preset: cpu 20)"""
    image_size: int = 64
    """camera image size (px)"""
    camera: str = "corner"
    """Meta-World camera"""
    obs: str = "image"
    """image: camera frame + proprio; state: the simulator's full state instead of the frame"""
    methods: str = ",".join(METHODS)
    """comma list of hypervla, monolithic, base, task_cnn"""
    ablations: str = ""
    """comma list of hv_no_norm, hv_diffusion, hv_no_image, hv_frozen_vision, hv_text_noise or 'all' (one seed
    each)"""
    seeds: int | None = None
    """training seeds per method (preset: cpu 1)"""
    steps: int | None = None
    """gradient steps per run (preset: cpu 2,000)"""
    batch_size: int | None = None
    """batch size (preset: cpu 64)"""
    policy_overrides: str | None = None
    """JSON object: {"all": {field: value}, "hypervla": {...}, ...}: policy config fields changed from the presets
    ("all" applies to every method)"""
    cache_features: bool = False
    """train on the cached features of a frozen encoder (``vla train --cache-features``; --policy-overrides must
    freeze the vision backbone and turn augmentation off, e.g. with a pretrained vision_dir)"""
    eval_episodes: int | None = None
    """evaluation episodes per task (preset: cpu 5)"""
    eval_seed: int = 1000
    """MT1 seed of the evaluation layouts"""
    eval_max_steps: int | None = None
    """evaluation episode limit (default: the data's)"""
    no_paraphrases: bool = False
    """skip the evaluation with unseen paraphrases"""
    no_latency: bool = False
    """skip the latency measurements (FLOPs are counted)"""
    workers: int = 0
    """evaluation env workers (0: one per usable core)"""
    no_progress: bool = False
    """no progress bars"""
    finished_only: bool = False
    """train nothing: write the page from the runs of WORK that finished training (evaluating those not yet
    evaluated); the others are left out and the page names them"""

    def __post_init__(self) -> None:
        resolve_preset(self)
        if not self.chosen_methods and not self.chosen_ablations:
            raise ValueError("--methods/--ablations: nothing to run")
        self.at_least(1, "seeds", "steps", "eval_episodes", "episodes_per_task", "batch_size")

    @property
    def chosen_methods(self) -> list[str]:
        return parse_choices(self.methods, METHODS, "--methods")

    @property
    def chosen_ablations(self) -> list[str]:
        if self.ablations.strip() == "all":
            return list(ABLATIONS)
        names = [a.strip() for a in self.ablations.split(",") if a.strip()]
        unknown = [a for a in names if a not in ABLATIONS]
        if unknown:
            raise ValueError(f"--ablations: unknown {unknown}; choose from {list(ABLATIONS)} or 'all'")
        return names


def register(sub) -> None:
    add_bench(sub, "hypervla", HyperVLABenchConfig, run,
              extra={"preset": {"choices": sorted(BENCH_PRESETS)}, "obs": {"choices": ["image", "state"]},
                     "policy_overrides": {"metavar": "JSON"}},
              help="HyperVLA vs monolithic VLA vs base policy on Meta-World (resumable)",
              description="Collects (or reuses) demonstrations, trains (or reuses / resumes) every method and "
                          "ablation for the same steps, evaluates closed loop on seen tasks from new seeds (and unseen "
                          "paraphrases), measures the cost per control step, and writes NAME.md/.json/.png to --docs. "
                          "A rerun continues where it stopped.")


def policy_preset(bench_preset: str) -> str:
    """The policies' preset of a bench preset (``cpu`` for a name outside ``POLICY_PRESETS``)."""
    return POLICY_PRESETS.get(bench_preset, "cpu")


def resolve_preset(args) -> None:
    """Fill the flags left unset (None) with the ``--preset``'s values, in place."""
    for k, v in BENCH_PRESETS[args.preset].items():
        if getattr(args, k, None) is None:
            setattr(args, k, v)


# ---------------------------------------------------------------------------------------------- settings


def parse_overrides(text: str | None, variants: list[str], obs: str = "image", preset: str = "cpu"
                    ) -> dict[str, dict[str, Any]]:
    """``--policy-overrides`` (+ ``--obs`` + each ablation's fields) -> {variant: overrides}: ``all`` merged under
    the policy's own, the ablation's fields on top. Every result is checked against the policy's config."""
    raw = parse_groups(text, ("all", *METHODS), "--policy-overrides")
    from hyperpolicy.vla.policies import make_config

    out = {}
    for v in variants:
        policy = variant_policy(v)
        fields = {**({"obs": "state"} if obs == "state" else {}), **raw.get("all", {}), **raw.get(policy, {}),
                  **(ABLATIONS[v][1] if v in ABLATIONS else {})}
        try:  # checked before WORK/settings.json records them
            make_config(policy, preset, **fields)
        except (TypeError, ValueError) as e:
            raise ValueError(f"--policy-overrides: {v}: {e}") from None
        out[v] = fields
    return out


# ---------------------------------------------------------------------------------------------- the steps


def collect(work: Path, args, tasks: tuple[str, ...]) -> Path:
    """The demonstrations: ``--demos`` as it is, or WORK/demos with ``episodes_per_task`` demonstrations of every
    task (collected, resumed or reused)."""
    if args.demos:
        out = Path(args.demos)
        if not (out / "meta" / "info.json").is_file():
            raise FileNotFoundError(f"--demos {out}: no LeRobot dataset there (meta/info.json missing)")
        print(f"[bench] using the demonstrations in {out}")
        return out
    return collect_demos(work / "demos", tasks, args.episodes_per_task, args)


def train_or_resume(policy: str, data: Path, overrides: dict, seed: int, args, out: Path, text) -> tuple[Path, float]:
    """Reuse a finished run, resume an unfinished one, restart one that stopped before its first checkpoint.
    Returns the run and the seconds this call trained."""
    from hyperpolicy.vla.train import VLATrainConfig

    preset = policy_preset(getattr(args, "preset", "cpu"))
    cfg = VLATrainConfig.preset_config(preset, data=str(data), policy=policy, policy_overrides=overrides, seed=seed,
                                       steps=args.steps, batch_size=args.batch_size,
                                       warmup_steps=min(200, max(1, args.steps // 10)),
                                       checkpoint_every=max(1, min(200, args.steps)), progress=not args.no_progress,
                                       cache_features=bool(getattr(args, "cache_features", False)))
    return out, train_vla(cfg, out, text)


def full_step(policy, text: str | None):
    """A policy that runs whole at every step as a module of plain tensors (observation (1, ...), state (1, S)) ->
    chunk (1, K, A), for ONNX export; the instruction's cached text tokens become graph constants."""
    import torch

    from hyperpolicy import keys

    class FullStep(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.policy = policy

        def forward(self, observation, state):
            key = policy.observation_key
            batch = {key: observation, keys.context_key(key): observation, keys.OBS_STATE: state,
                     keys.INSTRUCTION: [text or ""]}
            return policy.unnormalize_action(policy.predict_normalized(batch))

    return FullStep()


def step_cost(run, latency: bool = True) -> dict[str, Any]:
    """Trainable parameters, parameters run per control step and FLOPs per step (torch's FlopCounterMode, batch 1,
    the instruction's text tokens cached as in deployment), batch-1 latency per step (median; torch eager, one
    thread, and onnxruntime when the step exports), and for HyperVLA the one HN call per episode (FLOPs, latency)."""
    import torch

    from hyperpolicy import keys
    from hyperpolicy.distill.cost import median_us, onnx_latency
    from hyperpolicy.envs.manipulation.instructions import instruction
    from hyperpolicy.nn.flops import count_params, measured_flops

    policy = run.policy
    pc = policy.config
    if getattr(pc, "obs", "image") == "state":
        frame = torch.rand(1, pc.env_state_dim)
    else:
        frame = torch.rand(1, 3, pc.image_size, pc.image_size)
    state = torch.zeros(1, pc.state_dim)
    text = instruction(run.info["env"]["env_names"][0])
    frozen_text = count_params(policy.text.model) if getattr(policy, "text", None) is not None else 0
    out: dict[str, Any] = {"trainable_params": count_params(policy, trainable_only=True),
                           "frozen_text_params": frozen_text}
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
        step_fn, step_module = (lambda: specialist(frame, state)), specialist
        if latency:
            out["generation_latency_us"] = median_us(lambda: policy.generate(text, frame), n=50, warmup=5)
    else:
        batch = {policy.observation_key: frame, keys.context_key(policy.observation_key): frame,
                 keys.OBS_STATE: state, keys.INSTRUCTION: [text]}
        policy.predict_action_chunk(batch)  # fills the text cache
        out["step_params"] = count_params(policy)  # the text encoder is not among the policy's parameters
        out["step_flops"] = measured_flops(lambda: policy.predict_action_chunk(batch))
        out["hn_calls_per_episode"] = 0
        step_fn, step_module = (lambda: policy.predict_action_chunk(batch)), full_step(policy, text)
    if latency:
        with torch.no_grad():
            out["step_latency_us"] = median_us(step_fn, n=200, warmup=20)
        if pc.head == "mse":  # the diffusion head's sampling loop draws noise: not one static graph
            us, note = onnx_latency(step_module, (frame, state), ["observation", "state"])
            out["step_latency_onnx_us"], out["onnx_note"] = us, note
        else:
            out["step_latency_onnx_us"], out["onnx_note"] = None, "diffusion head: not exported"
    return out


def evaluate(run_dir: Path, args, tasks: tuple[str, ...], work: Path, text, paraphrases: bool = False
             ) -> dict[str, Any]:
    """Closed-loop success per task of one run (reused from WORK/eval while the run and the settings match);
    ``paraphrases``: every episode is told an unseen paraphrase instead of the canonical instruction."""
    from hyperpolicy.vla.train import load_vla_run

    return evaluate_cached(work / "eval" / f"{run_dir.name}{'_para' if paraphrases else ''}.json", run_dir,
                           load_vla_run(run_dir, text=text), tasks, args, paraphrases=paraphrases)


TRIVIAL = ("zero", "random")
"""Trivial policies evaluated on the same layouts: the zero action, and uniform random actions in [-1, 1]."""


def trivial_baselines(args, tasks: tuple[str, ...], work: Path, max_episode_steps: int) -> dict[str, Any]:
    """Success per task of the zero action and of uniform random actions on the evaluation layouts (the env's state
    only, no camera), cached in WORK/eval/trivial.json: what a policy that learned nothing reaches."""
    key = {"tasks": list(tasks), "episodes": args.eval_episodes, "seed": args.eval_seed, "limit": max_episode_steps}
    return cached_json(work / "eval" / "trivial.json", key, lambda: _trivial(args, tasks, max_episode_steps))


def _trivial(args, tasks: tuple[str, ...], max_episode_steps: int) -> dict[str, Any]:
    from hyperpolicy.envs.manipulation.metaworld_env import MetaWorldConfig, MetaWorldEnv

    out: dict[str, Any] = {k: {} for k in TRIVIAL}
    for task in tasks:
        env = MetaWorldEnv(MetaWorldConfig(task=task, seed=args.eval_seed, camera=args.camera,
                                           max_episode_steps=max_episode_steps, render=False))
        try:
            for kind in TRIVIAL:
                wins = []
                for e in range(args.eval_episodes):
                    rng = np.random.default_rng([args.eval_seed, e])
                    env.reset(seed=args.eval_seed + e)
                    success = False
                    for _ in range(max_episode_steps):
                        a = np.zeros(4, np.float32) if kind == "zero" else rng.uniform(-1, 1, 4).astype(np.float32)
                        _, _, _, truncated, info = env.step(a)
                        if info["success"]:
                            success = True
                            break
                        if truncated:
                            break
                    wins.append(success)
                out[kind][task] = float(np.mean(wins))
        finally:
            env.close()
    return {k: {"success": v, "mean_success": float(np.mean(list(v.values())))} for k, v in out.items()}


def cost(run_dir: Path, work: Path, text, latency: bool) -> dict[str, Any]:
    """``step_cost`` of one run, cached in WORK/eval/V_cost.json (keyed by the run's step)."""
    from hyperpolicy.utils.io import torch_threads
    from hyperpolicy.vla.train import load_vla_run

    run = load_vla_run(run_dir, text=text)

    def measure() -> dict[str, Any]:
        with torch_threads(1):  # batch-1 latency on one thread, as deployed next to the simulator
            return step_cost(run, latency)

    return cached_json(work / "eval" / f"{run_dir.name}_cost.json", {"step": run.step, "latency": latency}, measure)


# ---------------------------------------------------------------------------------------------- the benchmark


def run(args) -> int:
    from hyperpolicy.envs.manipulation.metaworld_env import resolve_tasks
    from hyperpolicy.runs import RunDir
    from hyperpolicy.vla.encoders import TextEncoder
    from hyperpolicy.vla.policies import policy_class

    args = bench_config(args, HyperVLABenchConfig)
    bench = BenchRun("hypervla", args)
    work, docs = Path(args.work), Path(args.docs)
    methods, ablations = args.chosen_methods, args.chosen_ablations
    tasks = resolve_tasks(args.tasks)
    variants = methods + ablations
    overrides = parse_overrides(args.policy_overrides, variants, args.obs, policy_preset(args.preset))
    bench.guard({"tasks": list(tasks), "episodes_per_task": args.episodes_per_task, "image_size": args.image_size,
                 "camera": args.camera, "obs": args.obs, "steps": args.steps, "batch_size": args.batch_size,
                 "preset": policy_preset(args.preset), "demos": args.demos, "policy_overrides": overrides,
                 **({"cache_features": True} if args.cache_features else {})},
                extendable=("policy_overrides",))
    # ---- DATA
    data = collect(work, args, tasks)
    coll_path = data / "meta" / "collection.json"
    data_limit = json.loads(coll_path.read_text()).get("max_episode_steps") if coll_path.is_file() else None
    trivial = trivial_baselines(args, tasks, work, int(args.eval_max_steps or data_limit or 500))
    print("[bench] trivial policies: " + ", ".join(f"{k} action {v['mean_success']:.2f}" for k, v in trivial.items()))
    timings_path = work / "train_seconds.json"
    texts: dict[str, TextEncoder] = {}
    results: dict[str, dict[str, Any]] = {v: {"policy": variant_policy(v), "seeds": {}} for v in variants}
    # the three methods seed by seed first (seed 0 of each before seed 1), then the ablations
    order = [(m, s) for s in range(args.seeds) for m in methods] + [(a, 0) for a in ablations]
    for variant, seed in order:
        name = f"{variant}_s{seed}"
        policy = variant_policy(variant)
        # ---- TRAIN
        text_name = overrides[variant].get("text_encoder", "minilm")
        reads_text = policy_class(policy).uses_text  # base and task_cnn read no instruction
        text = texts.get(text_name) if reads_text else None
        if reads_text and text is None:
            text = texts[text_name] = TextEncoder(text_name)
        run_dir = work / "runs" / name
        if args.finished_only and not RunDir(run_dir).is_complete():
            print(f"[bench] {name}: not finished, left out (--finished-only)")
            continue
        timings = timed_training(timings_path, name, run_dir, train_or_resume, policy, data, overrides[variant], seed,
                                 args, run_dir, text)
        # ---- EVAL
        ev = evaluate(run_dir, args, tasks, work, text)
        para = None
        if reads_text and not args.no_paraphrases and ev_has_paraphrases(run_dir):
            para = evaluate(run_dir, args, tasks, work, text, paraphrases=True)
        # ---- COST (once per variant: the cost does not depend on the seed)
        c = cost(run_dir, work, text, latency=not args.no_latency) if seed == 0 else None
        rd = RunDir(run_dir)
        raw = rd.read_config()
        rows = rd.read_metrics()
        sps = [r["samples_per_s"] for r in rows if "samples_per_s" in r]
        entry = {
            "run": str(run_dir), "config": {k: v for k, v in raw.items() if k != "env"},
            "train_seconds": timings.get(name, 0.0), "train_samples_per_s": float(np.median(sps)) if sps else None,
            "steps": ev["step"], "loss_curve": [[r["step"], r["loss"]] for r in rows if "loss" in r],
            "success": {t: r["success"] for t, r in ev["tasks"].items()}, "mean_success": ev["mean_success"],
            "eval_seconds": ev["seconds"]}
        entry["successes"], derived = episode_outcomes(ev)  # per task, each episode's outcome: the intervals' units
        if para is not None:
            entry["paraphrase_success"] = {t: r["success"] for t, r in para["tasks"].items()}
            entry["mean_success_paraphrase"] = para["mean_success"]
            entry["paraphrase_successes"], para_derived = episode_outcomes(para)
            derived = derived or para_derived
        if derived:
            entry["successes_derived"] = True  # rate x episodes: no per-episode outcomes in the evaluation result
        if c is not None:
            results[variant]["cost"] = c
        results[variant]["seeds"][str(seed)] = entry
        print(f"[bench] {name}: mean success {ev['mean_success']:.2f}"
              + (f", paraphrases {para['mean_success']:.2f}" if para is not None else "") + " ("
              + ", ".join(f"{t} {r['success']:.2f}" for t, r in ev["tasks"].items()) + ")")
        report(bench, tasks, variants, results, docs, trivial)
    return 0


def ev_has_paraphrases(run_dir: Path) -> bool:
    from hyperpolicy.runs import RunDir

    return bool(RunDir(run_dir).read_config().get("env", {}).get("has_paraphrases"))


def episode_sample(res: dict[str, Any], tasks, key: str = "successes") -> np.ndarray | None:
    """A variant's per-episode outcomes ``(S, T, E)`` (its seeds x ``tasks`` x evaluation episodes) from the seeds'
    ``key`` (``successes`` or ``paraphrase_successes``); None where a seed lacks them or their counts differ."""
    seeds = list(res.get("seeds", {}).values())
    return episode_stack(lambda: [[s[key][t] for t in tasks] for s in seeds]) if seeds else None


def summarize(res: dict[str, Any], tasks: tuple[str, ...]) -> None:
    """Means over the seeds done so far (per task, mean, std, large-object / precise groups, paraphrases), each
    with its 95 % interval (``*_ci``: [low, high], a bootstrap over seeds and episodes; None without per-episode
    outcomes)."""
    seeds = list(res["seeds"].values())
    res["seeds_done"] = len(seeds)
    res["success"] = {t: float(np.mean([s["success"][t] for s in seeds])) for t in tasks}
    res["mean_success"] = float(np.mean([s["mean_success"] for s in seeds]))
    res["mean_success_std"] = float(np.std([s["mean_success"] for s in seeds]))
    for group, members in (("precise", [t for t in tasks if t in PRECISE_TASKS]),
                           ("large_object", [t for t in tasks if t not in PRECISE_TASKS])):
        res[f"mean_success_{group}"] = float(np.mean([res["success"][t] for t in members])) if members else None
    para = [s["mean_success_paraphrase"] for s in seeds if "mean_success_paraphrase" in s]
    res["mean_success_paraphrase"] = float(np.mean(para)) if len(para) == len(seeds) else None
    sample = episode_sample(res, tasks)
    res["success_ci"] = {t: interval(None if sample is None else sample[:, [i]], res["success"][t])
                         for i, t in enumerate(tasks)}
    res["mean_success_ci"] = interval(sample, res["mean_success"])
    for group, members in (("precise", [i for i, t in enumerate(tasks) if t in PRECISE_TASKS]),
                           ("large_object", [i for i, t in enumerate(tasks) if t not in PRECISE_TASKS])):
        res[f"mean_success_{group}_ci"] = interval(None if sample is None or not members else sample[:, members],
                                              res[f"mean_success_{group}"])
    res["mean_success_paraphrase_ci"] = interval(episode_sample(res, tasks, "paraphrase_successes"),
                                            res["mean_success_paraphrase"])


def _threshold(res: dict[str, Any], key: str, target: float, at_most: bool = False) -> dict[str, Any]:
    """A "``res[key]`` >= ``target``" (``at_most``: <=) target, judged on the stored interval ``res[key + '_ci']``
    (without one, a JSON from before the intervals or a crafted input, on the value alone: a zero-width interval)."""
    from hyperpolicy.utils.stats import threshold_verdict

    value, ci = res[key], res.get(f"{key}_ci")
    verdict = threshold_verdict(as_interval(value, ci), target, at_most=at_most)
    return {"value": value, "ci": ci, "target": target, "verdict": verdict, "met": verdict == "met"}


def _compare(a: dict[str, Any], b: dict[str, Any], names: tuple[str, str], tasks: list[str], mean_key: str,
             episodes_key: str) -> dict[str, Any]:
    """"a >= b" judged on the interval of the difference a - b (paired by evaluation layout): met when it lies
    above 0, missed below, else a tie; without per-episode outcomes on the difference alone (a zero-width
    interval). A None mean: not measured."""
    from hyperpolicy.utils.stats import difference_verdict

    va, vb = a.get(mean_key), b.get(mean_key)
    out: dict[str, Any] = {names[0]: va, names[1]: vb}
    if va is None or vb is None:
        return {**out, "difference": None, "difference_ci": None, "verdict": None, "met": None}
    diff, ci = difference(va, vb, episode_sample(a, tasks, episodes_key), episode_sample(b, tasks, episodes_key))
    verdict = difference_verdict(as_interval(diff, ci))
    return {**out, "difference": diff, "difference_ci": ci, "verdict": verdict, "met": verdict == "met"}


COMPARED = ("monolithic", "task_cnn", "base")
"""The methods HyperVLA must beat on seen tasks (the issue: the monolithic VLA; the instruction must add something
over the task-embedding CNN and the base policy)."""


def targets(results: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The issues' targets, each with the numbers it compares, their 95 % interval and its verdict: ``verdict``
    "met" / "missed" / "tie" (the interval spans the target; None: not measured) and ``met`` (True only for "met").
    Comparisons ("HyperVLA >= X") are judged on the interval of the paired difference (above 0: met; below: missed),
    thresholds on the value's interval (lower bound >= the target: met; upper bound below it: missed; for "at most"
    targets the mirror image). Latency is a measured median, judged on its value."""
    hv, mono = results.get("hypervla"), results.get("monolithic")
    out: dict[str, Any] = {}
    if hv is None or not hv.get("seeds_done"):
        return out
    tasks = list(hv["success"]) if "success" in hv else []
    out["hypervla_mean_success"] = _threshold(hv, "mean_success", TARGET_SUCCESS)
    if hv.get("mean_success_precise") is not None:
        out["hypervla_precise_success"] = _threshold(hv, "mean_success_precise", TARGET_PRECISE)
    if hv.get("mean_success_paraphrase") is not None:  # canonical - paraphrases: the same runs and layouts
        from hyperpolicy.utils.stats import threshold_verdict

        drop, ci = difference(hv["mean_success"], hv["mean_success_paraphrase"], episode_sample(hv, tasks),
                               episode_sample(hv, tasks, "paraphrase_successes"), paired_seeds=True)
        verdict = threshold_verdict(as_interval(drop, ci), TARGET_PARAPHRASE_DROP, at_most=True)
        out["hypervla_paraphrase_drop"] = {"canonical": hv["mean_success"],
                                           "paraphrases": hv["mean_success_paraphrase"], "drop": drop, "drop_ci": ci,
                                           "target": TARGET_PARAPHRASE_DROP, "verdict": verdict,
                                           "met": verdict == "met"}
    for other in COMPARED:
        o = results.get(other)
        if o is None or not o.get("seeds_done"):
            continue
        out[f"hypervla_vs_{other}_seen"] = _compare(hv, o, ("hypervla", other), tasks, "mean_success", "successes")
    if mono is not None and mono.get("seeds_done"):
        out["hypervla_vs_monolithic_paraphrases"] = _compare(hv, mono, ("hypervla", "monolithic"), tasks,
                                                             "mean_success_paraphrase", "paraphrase_successes")
        la, lb = hv.get("cost", {}).get("step_latency_us"), mono.get("cost", {}).get("step_latency_us")
        ratio = la / lb if la and lb else None
        met = None if ratio is None else ratio <= TARGET_LATENCY_RATIO
        out["latency_ratio"] = {"hypervla_us": la, "monolithic_us": lb, "ratio": ratio,
                                "target": TARGET_LATENCY_RATIO, "met": met,
                                "verdict": None if met is None else ("met" if met else "missed")}
        oa, ob = hv.get("cost", {}).get("step_latency_onnx_us"), mono.get("cost", {}).get("step_latency_onnx_us")
        out["latency_ratio_onnx"] = {"hypervla_us": oa, "monolithic_us": ob,
                                     "ratio": oa / ob if oa and ob else None}
        fa, fb = hv.get("cost", {}).get("step_flops"), mono.get("cost", {}).get("step_flops")
        out["flops_ratio"] = fa / fb if fa and fb else None
    return out


def report(bench: BenchRun, tasks: tuple[str, ...], variants: list[str], results: dict[str, dict[str, Any]],
           docs: Path, trivial: dict[str, Any] | None = None) -> dict[str, Any]:
    """Write NAME.json/.md and the plots for the runs evaluated so far; returns the payload."""
    args = bench.cfg
    done = [v for v in variants if results[v]["seeds"]]
    out = {}
    for v in done:
        summarize(results[v], tasks)
        out[v] = results[v]
    payload = {
        **bench.stamp(),
        "settings": {"tasks": list(tasks), "episodes_per_task": args.episodes_per_task, "image_size": args.image_size,
                     "camera": args.camera, "obs": args.obs, "steps": args.steps, "batch_size": args.batch_size,
                     "seeds": args.seeds, "preset": args.preset, "policy_preset": policy_preset(args.preset),
                     "demos": args.demos,
                     "eval_episodes_per_task": args.eval_episodes, "eval_seed": args.eval_seed,
                     "eval_max_steps": args.eval_max_steps, "action_mode": "first",
                     "paraphrases": not args.no_paraphrases,
                     **({"cache_features": True} if args.cache_features else {})},
        "variants_planned": variants,
        "methods": out,
        "trivial": trivial or {},
        "targets": targets(out),
        "intervals": interval_settings(),
        "minutes_this_invocation": bench.minutes,
    }
    name = docs / args.name
    bench.write(payload, json=[f"{name}.json", args.json], page=(f"{name}.md", lambda p: markdown(
        p, done, list(tasks), args.name)), plots={f"{name}.png": lambda p, path: plot(p, done, list(tasks), path),
                                                 f"{name}_loss.png": lambda p, path: plot_loss(p, done, path)})
    return payload


# ---------------------------------------------------------------------------------------------- the report


def _count(n: int | None) -> str:
    if n is None:
        return "–"
    for unit, scale in (("G", 1e9), ("M", 1e6), ("k", 1e3)):
        if n >= scale:
            return f"{n / scale:.2f}{unit}"
    return str(n)


def _us(v: float | None) -> str:
    if v is None:
        return "–"
    return f"{v / 1000:.2f} ms" if v >= 1000 else f"{v:.0f} µs"


def _met(m: bool | None) -> str:
    return "not measured" if m is None else ("**met**" if m else "**missed**")


def vision_lines(res: dict, variants: list[str], cached: bool) -> list[str]:
    """The page's sentence on a pretrained vision encoder (``vision_dir``): which folder, frozen or fine-tuned at
    which LR scale, cached or not; none when every run trained its encoder from scratch."""
    configs = [next(iter(res[v]["seeds"].values())).get("config", {}).get("policy_config", {}) for v in variants
               if res[v].get("seeds")]
    dirs = sorted({c["vision_dir"] for c in configs if c.get("vision_dir")})
    if not dirs:
        return []
    frozen = all(c.get("freeze_vision") for c in configs)
    how = ("frozen in every run" + (", its features computed once and cached (`--cache-features`)" if cached else "")
           if frozen else "fine-tuned at `vision_lr_scale` " + ", ".join(
               sorted({str(c.get("vision_lr_scale")) for c in configs if not c.get("freeze_vision")})))
    hn = any(c.get("hn_frozen_vision") for c in configs)
    return [f"Vision: every method starts from the pretrained encoder in `{', '.join(dirs)}` (`hyperpolicy vla "
            f"pretrain-vision`, the DINOv2 stand-in: results/vision_probe.md), {how}"
            + ("; HyperVLA's HN reads the first frame through its own frozen copy (`hn_frozen_vision`)" if hn else "")
            + ".", ""]


def markdown(p: dict, variants: list[str], tasks: list[str], name: str = "hypervla") -> str:
    s, res = p["settings"], p["methods"]
    fmt = lambda v: "–" if v is None else f"{v:.2f}"  # noqa: E731
    cell = lambda r, k: fmt_interval(r[k], r.get(f"{k}_ci"))  # noqa: E731
    obs = "the simulator's 39-D state instead of the camera frame" if s["obs"] == "state" else \
        f"{s['image_size']} px {s['camera']} camera"
    planned = p.get("variants_planned", variants)
    lines = [
        *page_header("HyperVLA vs the monolithic VLA vs the base policy and a task-embedding CNN (Meta-World, closed "
                     "loop)", p),
        f"{len(tasks)} tasks, {s['episodes_per_task']} scripted demonstrations per task ({obs}, proprio), "
        f"{s['steps']:,} gradient steps of batch {s['batch_size']} per run for every method "
        f"(`{s.get('policy_preset', s['preset'])}` presets"
        + (f", bench preset `{s['preset']}`" if s.get("policy_preset", s["preset"]) != s["preset"] else "")
        + f"), up to {s['seeds']} seed(s) per method and 1 per ablation. Evaluation: seen tasks from new "
        f"layouts (MT1 seed {s['eval_seed']}; the demonstrations used 0), {s['eval_episodes_per_task']} episodes "
        "per task, first action of each predicted chunk; success per task, mean over seeds. Paraphrases: the "
        "same episodes, each told an unseen paraphrase of its instruction.", "",
    ]
    lines += vision_lines(res, variants, bool(s.get("cache_features")))
    missing = [v for v in planned if v not in variants]
    if missing:
        lines += [f"Not finished yet: {', '.join(label(v) for v in missing)}.", ""]
    triv = p.get("trivial") or {}
    kinds = list(triv)

    def group(values: dict[str, float], precise: bool | None) -> float | None:
        members = [t for t in tasks if precise is None or (t in PRECISE_TASKS) == precise]
        return float(np.mean([values[t] for t in members])) if members else None

    lines += ["| task | " + " | ".join(label(v) for v in variants) + "".join(f" | {k} action" for k in kinds) + " |",
              "| --- | " + " | ".join("---:" for _ in variants) + " | ---:" * len(kinds) + " |"]
    for t in tasks:
        lines.append(f"| {t} | " + " | ".join(fmt_interval(res[v]["success"][t], (res[v].get("success_ci") or {})
                                                            .get(t)) for v in variants)
                     + "".join(f" | {fmt(triv[k]['success'].get(t))}" for k in kinds) + " |")
    lines.append("| **mean** | " + " | ".join(f"**{res[v]['mean_success']:.2f}**" + (
        "" if res[v].get("mean_success_ci") is None else f" [{res[v]['mean_success_ci'][0]:.2f}, "
                                                         f"{res[v]['mean_success_ci'][1]:.2f}]") for v in variants)
                 + "".join(f" | {fmt(triv[k]['mean_success'])}" for k in kinds) + " |")
    if any(t in PRECISE_TASKS for t in tasks) and any(t not in PRECISE_TASKS for t in tasks):
        lines.append("| mean, large-object tasks | " + " | ".join(cell(res[v], "mean_success_large_object")
                                                           for v in variants)
                     + "".join(f" | {fmt(group(triv[k]['success'], False))}" for k in kinds) + " |")
        lines.append("| mean, precise-position tasks | " + " | ".join(cell(res[v], "mean_success_precise")
                                                               for v in variants)
                     + "".join(f" | {fmt(group(triv[k]['success'], True))}" for k in kinds) + " |")
    lines.append("| mean, unseen paraphrases | " + " | ".join(cell(res[v], "mean_success_paraphrase")
                                                          for v in variants) + " | –" * len(kinds) + " |")
    lines.append("| seeds | " + " | ".join(str(res[v]["seeds_done"]) for v in variants) + " | –" * len(kinds) + " |")
    lines.append("| mean success per seed | " + " | ".join(
        ", ".join(f"{x['mean_success']:.2f}" for x in res[v]["seeds"].values()) for v in variants)
        + " | –" * len(kinds) + " |")
    if kinds:
        lines += ["", "Zero / random action: what a policy that learned nothing reaches on the same layouts (uniform "
                  "random actions in [-1, 1])."]
    lines += ["", "Large-object tasks: every task not in " + ", ".join(PRECISE_TASKS) + " (the precise-position "
              "tasks; at 64 px their goal is a 1-2 pixel dot).", ""]
    if any(res[v].get("mean_success_ci") is not None for v in variants):
        lines += [INTERVAL_NOTE + ". The trivial policies' columns carry none."
                  + (" With 1 episode per task an interval holds the spread over seeds alone."
                     if s["eval_episodes_per_task"] == 1 else ""), ""]
    lines += ["## Cost per control step (thesis Table 8.5)", "",
              "| method | trainable params | params run per step | FLOPs per step | latency per step, eager | "
              "latency per step, ONNX | HN call per episode | training time | training samples/s |",
              "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for v in variants:
        c = res[v].get("cost")
        if c is None:
            continue
        seeds = list(res[v]["seeds"].values())
        sps = [x["train_samples_per_s"] for x in seeds if x["train_samples_per_s"]]
        hn = (f"1: {_count(c['generated_params'])} params generated, {_count(c['generation_flops'])} FLOPs, "
              f"{_us(c.get('generation_latency_us'))}") if c["hn_calls_per_episode"] else "–"
        lines.append(f"| {label(v)} | {_count(c['trainable_params'])} | {_count(c['step_params'])} | "
                     f"{_count(c['step_flops'])} | {_us(c.get('step_latency_us'))} | "
                     f"{_us(c.get('step_latency_onnx_us'))} | {hn} | "
                     f"{np.mean([x['train_seconds'] for x in seeds]) / 60:.1f} min | "
                     f"{np.mean(sps) if sps else float('nan'):.0f} |")
    notes = sorted({f"{label(v)}: {res[v]['cost']['onnx_note']}" for v in variants
                    if res[v].get("cost", {}).get("onnx_note")})
    lines += ["", "Params run per step exclude the frozen text encoder (its tokens are cached per instruction). "
              "HyperVLA's hypernetwork runs once per episode, at reset, from the instruction and the first frame; "
              "every later step runs only the shared vision encoder and the generated head. FLOPs: "
              "`torch.utils.flop_counter` at batch 1 (matmuls and convolutions). Latency: median over 200 batch-1 "
              "steps on one thread (torch eager; onnxruntime, CPU provider, one intra-op thread) while a training "
              "job ran on the other core. Training time: this machine, one thread, summed over resumed "
              "invocations." + (" ONNX: " + "; ".join(notes) + "." if notes else ""), ""]
    t = p.get("targets", {})
    if t:
        judged = lambda x: verdict_markdown(x["verdict"]) if "verdict" in x else _met(x["met"])  # noqa: E731
        diff = lambda x: "" if x.get("difference") is None else \
            f"; difference {fmt_interval(x['difference'], x.get('difference_ci'))}"  # noqa: E731
        lines += ["## The issue's targets", "", "| target | numbers | |", "| --- | --- | --- |"]
        if "hypervla_mean_success" in t:
            x = t["hypervla_mean_success"]
            lines.append(f"| HyperVLA mean success ≥ {x['target']:.2f} (seen tasks, new seeds) | "
                         f"{fmt_interval(x['value'], x.get('ci'))} | {judged(x)} |")
        if "hypervla_precise_success" in t:
            x = t["hypervla_precise_success"]
            lines.append(f"| HyperVLA on the precise-position tasks ≥ {x['target']:.2f} | "
                         f"{fmt_interval(x['value'], x.get('ci'))} | {judged(x)} |")
        if "hypervla_paraphrase_drop" in t:
            x = t["hypervla_paraphrase_drop"]
            lines.append(f"| HyperVLA's drop from canonical instructions to unseen paraphrases ≤ {x['target']:.2f} | "
                         f"{x['canonical']:.2f} - {x['paraphrases']:.2f} = {fmt_interval(x['drop'], x.get('drop_ci'))}"
                         f" | {judged(x)} |")
        for other in COMPARED:
            key = f"hypervla_vs_{other}_seen"
            if key in t:
                x = t[key]
                lines.append(f"| HyperVLA ≥ {label(other)}, seen tasks | {x['hypervla']:.2f} vs {x[other]:.2f}"
                             f"{diff(x)} | {judged(x)} |")
        if "hypervla_vs_monolithic_paraphrases" in t:
            x = t["hypervla_vs_monolithic_paraphrases"]
            lines.append(f"| HyperVLA ≥ monolithic, unseen paraphrases | {fmt(x['hypervla'])} vs "
                         f"{fmt(x['monolithic'])}{diff(x)} | {judged(x)} |")
        if "latency_ratio" in t:
            x = t["latency_ratio"]
            lines.append(f"| HyperVLA latency per step ≤ {x['target']:.2f} x monolithic (eager) | "
                         f"{_us(x['hypervla_us'])} vs {_us(x['monolithic_us'])}: "
                         f"{fmt(x['ratio'])} x | {_met(x['met'])} |")
            y = t["latency_ratio_onnx"]
            if y["ratio"] is not None:
                lines.append(f"| (the same, ONNX) | {_us(y['hypervla_us'])} vs {_us(y['monolithic_us'])}: "
                             f"{fmt(y['ratio'])} x | {_met(y['ratio'] <= x['target'])} |")
        lines += ["", "Success targets are judged on their 95 % intervals: a comparison on the interval of the "
                  "paired difference (met above 0, missed below 0, else a tie), a threshold on the value's interval "
                  "(met when its lower bound reaches the target, missed when its upper bound falls short, else a "
                  "tie; the mirror image for an upper limit). Latency is a median of 200 steps, judged on its "
                  "value.", ""]
    lines += [f"![success per task]({name}.png)", "",
              f"![training loss]({name}_loss.png)", "",
              f"Both plots: `{p['command']}`.", ""]
    return "\n".join(lines) + "\n"


def plot(p: dict, variants: list[str], tasks: list[str], path: Path) -> None:
    """Grouped bars: success per task, the means (all, large-object, precise) and paraphrases, one colour per
    variant."""
    from matplotlib.figure import Figure

    res = p["methods"]
    groups = [("mean", "mean_success"), ("large obj.", "mean_success_large_object"),
              ("precise", "mean_success_precise"), ("paraphr.", "mean_success_paraphrase")]
    names = [t.removesuffix("-v3") for t in tasks] + [g for g, _ in groups]
    fig = Figure(figsize=(max(7.0, 0.75 * len(names) * max(1, len(variants)) / 3 + 3), 4.0))
    ax = fig.add_subplot()
    width = 0.8 / max(1, len(variants))
    x = np.arange(len(names))
    for i, v in enumerate(variants):
        r = res[v]
        vals = [r["success"][t] for t in tasks] + [r.get(k) if r.get(k) is not None else np.nan for _, k in groups]
        ax.bar(x + (i - (len(variants) - 1) / 2) * width, vals, width, label=label(v))
    ax.axvline(len(tasks) - 0.5, color="grey", lw=0.8)
    ax.set_xticks(x, names, rotation=35, ha="right", fontsize=8)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success")
    ax.set_title(f"Meta-World, seen tasks from new seeds ({p['settings']['steps']:,} steps per run, "
                 f"obs {p['settings']['obs']})", fontsize=9)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    save_figure(fig, path)


def plot_loss(p: dict, variants: list[str], path: Path) -> None:
    """Training loss (normalised-action MSE; the diffusion ablation's noise MSE) against step, seed 0."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.5, 3.6))
    ax = fig.add_subplot()
    for v in variants:
        seed = p["methods"][v]["seeds"].get("0") or next(iter(p["methods"][v]["seeds"].values()))
        curve = np.asarray(seed["loss_curve"], dtype=float)
        if len(curve):
            ax.plot(curve[:, 0], curve[:, 1], label=label(v), lw=1.2)
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("training loss (mean over 50 steps)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)
