"""``hyperpolicy quickstart``: the HyperDistill story end to end, on embedded defaults (~3 min on 2 cores).

1. the first 12 of the teacher's training robots (checked against the teacher's record) and held-out robots of
   unseen topology (checked disjoint): the shipped teacher brings both (68 UNIMAL robots and the first 6 of its
   32 held-out UNIMAL robots, ``hyperpolicy robots split --heldout-shapes-of``); a teacher without ``heldout/``
   gets generated ones
2. load the shipped teacher (``hyperpolicy/assets/universal_flat``: the universal HyperDistill student that
   ``hyperpolicy distill --experts`` distilled with DAgger from 68 single-robot experts, packed with
   ``hyperpolicy pack-run --heldout --half``; the command is in its training summary; ``--teacher
   .../assets/teacher_flat`` takes the earlier ModuMorph PPO teacher)
3. make PD robots (training robots + mutants) and collect teacher data
4. distil a HyperDistill student
5. export one specialist per held-out robot (``.npz``; the hypernetwork runs once per robot)
6. evaluate teacher and specialists (numpy runtime, no torch in the loop) on training and held-out robots
7. print return / params / FLOPs / latency for teacher and specialist; write ``report.md`` with a plot
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

QUICKSTART_DEFAULTS = {"train_robots": 12}
"""Where the quickstart departs from PipelineConfig's defaults: 12 of the teacher's 68 training robots, to stay
within ~3 minutes (every other setting is the config's default, and has its flag)."""
ASSETS = Path(__file__).resolve().parent.parent / "assets"
TEACHER = ASSETS / "universal_flat"
"""The quickstart's teacher: the universal HyperDistill student distilled with DAgger from 68 UNIMAL experts."""
PPO_TEACHER = ASSETS / "teacher_flat"
"""The earlier teacher: ModuMorph trained with PPO on 12 of those robots (the thesis' route)."""


def register(sub) -> None:
    p = sub.add_parser("quickstart", help="end-to-end demo: teacher -> data -> HyperDistill -> specialists (~3 min)")
    p.add_argument("--out", default="quickstart_out", help="output folder (default: %(default)s)")
    p.add_argument("--teacher", default=str(TEACHER), help="teacher run (default: the shipped one)")
    from hyperpolicy.distill.pipeline import PipelineConfig
    from hyperpolicy.utils.config import add_config_flags

    p.set_defaults(pipeline_flags=add_config_flags(
        p, PipelineConfig, title="pipeline settings (PipelineConfig)", exclude=("work", "teacher"),
        extra={"train_robots": {"help": "The first N of the teacher's training robots that the student is "
                                        "distilled on (default: 12; none: all)."}}))
    p.add_argument("--resume", action="store_true", help="reuse and continue the work already in --out")
    p.set_defaults(func=run)


def run(args) -> int:
    import shutil

    import torch

    from hyperpolicy.distill.cost import median_us, robot_obs
    from hyperpolicy.distill.export import SpecialistModule
    from hyperpolicy.distill.pipeline import PipelineConfig, run_pipeline
    from hyperpolicy.keys import OBS_PROPRIO
    from hyperpolicy.runs.lock import check_folder
    from hyperpolicy.runtime import Specialist
    from hyperpolicy.utils.io import atomic_write_json, atomic_write_text
    from hyperpolicy.utils.machine import end_machine_record, machine_markdown, start_machine_record

    out = Path(args.out)
    check_folder(out, "quickstart work folder")  # an --out that is a file: before any work (or removal)
    if out.exists() and not args.resume:
        print(f"(removing the previous {out}; --resume reuses it instead)")
        shutil.rmtree(out)
    t_all = time.perf_counter()
    machine = start_machine_record()
    cfg = PipelineConfig(work=str(out), teacher=args.teacher,
                         **{**QUICKSTART_DEFAULTS, **args.pipeline_flags.values(args)})
    stages = iter(range(1, 100))
    r = run_pipeline(cfg, stage=lambda text: print(f"\n== {next(stages)}. {text}", flush=True))
    teacher, summary, test_files = r.teacher, r.teacher_summary or {}, r.sets["test"]
    if summary:
        print(f"   teacher: {_teacher_story(teacher, summary)}"
              + (f", training return {summary['first_mean_return']:.1f} -> {summary['last_mean_return']:.1f}; "
                 f"produced by: {summary.get('command')}" if teacher.kind == "ppo" else ""))
    for name, meta in r.specialists.items():
        print(f"   specialist {name}: {meta['num_limbs']} limbs, {len(meta['actuator_names'])} actuators, "
              f"generated in {meta['generation_seconds'] * 1e3:.1f} ms")

    print(f"\n== {next(stages)}. cost per control step at batch 1 (one thread)", flush=True)
    t0 = time.perf_counter()
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        from hyperpolicy.envs.locomotion.env import load_robot

        robot = max(test_files, key=lambda f: load_robot(f).num_limbs)
        trow = _teacher_cost(teacher, robot)
        sp = Specialist.load(out / "specialists" / f"{Path(robot).stem}.npz")
        state = robot_obs(robot, teacher.task, teacher.task_overrides, None)[OBS_PROPRIO][0, : sp.n]
        module = SpecialistModule(sp.arrays, sp.meta).eval()
        x = torch.from_numpy(state.astype(np.float32))[None]
        with torch.no_grad():
            eager_us = median_us(lambda: module(x))
        srow = {"params": sp.num_params, "flops": sp.flops, "numpy_us": median_us(lambda: sp.forward(state), 2000),
                "eager_us": eager_us}
    finally:
        torch.set_num_threads(threads)
    r.times_s["cost"] = time.perf_counter() - t0

    res = {key: {k: v["mean_return"] for k, v in r.returns[src].items()}
           for key, src in (("teacher", "teacher"), ("specialist", "student"), ("zero_action", "zero_action"))}
    rows = [(f"teacher ({_teacher_policy(teacher)}, torch eager)", res["teacher"], trow["params_per_step"],
             trow["flops_counter"], trow["eager_us"]),
            ("HyperDistill specialist (torch eager)", res["specialist"], srow["params"], srow["flops"],
             srow["eager_us"]),
            ("HyperDistill specialist (numpy)", res["specialist"], srow["params"], srow["flops"], srow["numpy_us"])]
    header = f"{'policy':<36}{'train return':>14}{'held-out return':>17}{'params':>10}{'FLOPs/step':>12}{'latency':>12}"
    lines = [header]
    for name, ret, params, flops, us in rows:
        lines.append(f"{name:<36}{ret['train']:>14.1f}{ret['test']:>17.1f}{params:>10,}{flops:>12,}{us:>10.0f}us")
    z = res["zero_action"]
    lines.append(f"{'zero action (no torque, reference)':<36}{z['train']:>14.1f}{z['test']:>17.1f}")
    ratio = f"teacher / specialist: {trow['flops_counter'] / srow['flops']:.1f}x FLOPs, " \
            f"{trow['eager_us'] / srow['eager_us']:.1f}x latency (both torch eager; " \
            f"{trow['eager_us'] / srow['numpy_us']:.1f}x against the numpy specialist) on `{Path(robot).stem}` " \
            f"({sp.n} limbs)"
    reading = _reading(res)
    print("\n" + "\n".join(lines) + "\n" + ratio + "\n" + reading)
    total = time.perf_counter() - t_all
    end_machine_record(machine)
    payload = {"returns": res, "teacher_cost": trow, "specialist_cost": srow, "cost_robot": Path(robot).stem,
               "times_s": r.times_s, "total_s": total, "machine": machine, "config": cfg.__dict__}
    atomic_write_json(out / "results.json", payload)
    _plot(res, out / "report.png", f"teacher ({_teacher_policy(teacher)})")
    atomic_write_text(out / "report.md", "\n".join([
        "# hyperpolicy quickstart report", "",
        f"Produced by `hyperpolicy quickstart --out {out}` in {total / 60:.1f} min.", "",
        f"Machine: {machine_markdown(machine)}.", "",
        f"Teacher `{Path(args.teacher).name}`: {_teacher_story(teacher, summary)}; the quickstart distils it on "
        f"{len(r.sets['train'])} of its training robots. Student: "
        f"HyperDistill, {len(r.sets['pd'])} PD robots x {cfg.transitions_per_robot} transitions, {cfg.epochs} "
        f"epochs. Returns: {cfg.eval_episodes} deterministic episodes per robot on {teacher.task}; specialists run "
        "in the numpy runtime.", "",
        "```", *lines, "```", "", ratio, "", reading, "", "![returns](report.png)", "",
        "Stage times (s): " + ", ".join(f"{k} {v:.0f}" for k, v in r.times_s.items()), ""]))
    print(f"\nwrote {out / 'report.md'}, {out / 'report.png'}, {out / 'results.json'}; specialists in "
          f"{out / 'specialists'} (run them without torch: examples/run_specialist.py); total {total / 60:.1f} min")
    return 0


def _teacher_policy(teacher) -> str:
    return teacher.config.policy if teacher.kind == "ppo" else teacher.policy.policy_name


def _teacher_story(teacher, summary: dict) -> str:
    """How the teacher was made, from its training summary."""
    if teacher.kind == "ppo":
        return f"{summary.get('policy', teacher.config.policy)}, {summary.get('global_steps', 0):,} PPO steps"
    return (f"a universal {teacher.policy.policy_name} student distilled with DAgger from "
            f"{len(summary.get('robots', {}))} single-robot experts ({summary.get('command') or 'see its summary'})")


def _teacher_cost(teacher, robot):
    """Cost row of the teacher at batch 1 on ``robot``: a PPO policy, or a distilled student on its inputs."""
    import numpy as np

    from hyperpolicy.distill.cost import robot_obs, teacher_row, torch_policy_row
    from hyperpolicy.distill.students import robot_table, student_inputs
    from hyperpolicy.envs.locomotion.env import load_robot
    from hyperpolicy.utils.tensors import to_torch

    obs = robot_obs(robot, teacher.task, teacher.task_overrides, teacher.bounds)
    if teacher.kind == "ppo":
        return teacher_row("teacher", teacher.policy, obs, teacher.normalize)
    cfg = teacher.policy.config
    table = robot_table([load_robot(robot)], teacher.bounds, cfg.max_limbs, cfg.max_joints, [robot])
    return torch_policy_row("teacher", teacher.policy,
                            to_torch(student_inputs(obs, teacher.obs_norm, table, np.zeros(1, np.int64))), onnx=False)


def _reading(res: dict) -> str:
    """What the returns say, computed from them: teacher and specialist against the no-torque reference."""
    z, t, s = res["zero_action"]["train"], res["teacher"]["train"], res["specialist"]["train"]
    # robots that stand under zero torque (generated ones) return about 0, of either sign: a ratio only where it
    # means something
    parts = [f"On the training robots the teacher returns {t:.1f} and a robot applying no torque {z:.1f} "
             f"({t / z:.2f}x)" if z > 1.0 else
             f"On the training robots the teacher returns {t:.1f} and a robot applying no torque {z:.1f} "
             "(about 0 or below, so no ratio)"]
    parts.append(f"the specialist returns {s:.1f} ({s / t:.0%} of the teacher)" if t > 0 else
                 f"the specialist returns {s:.1f}")
    return "; ".join(parts) + ". docs/results/hyperdistill.md also measures imitation (KL to the teacher)."


def _plot(res: dict, path: Path, teacher_label: str = "teacher") -> None:
    from matplotlib.figure import Figure

    from hyperpolicy.utils.io import atomic_path

    fig = Figure(figsize=(6, 3.5), layout="constrained")
    ax = fig.add_subplot()
    x = np.arange(2)
    for i, (key, label) in enumerate((("teacher", teacher_label), ("specialist", "HyperDistill specialist"),
                                      ("zero_action", "zero action (reference)"))):
        ax.bar(x + (i - 1) * 0.27, [res[key]["train"], res[key]["test"]], 0.27, label=label)
    ax.set_xticks(x, ["training robots", "held-out robots"])
    ax.set_ylabel("episode return (flat)")
    ax.legend()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
