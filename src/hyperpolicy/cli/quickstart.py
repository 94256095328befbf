"""``hyperpolicy quickstart``: the HyperDistill story end to end, on embedded defaults (~2 min on 2 cores).

1. generate the teacher's 12 training robots (seed 0, checked against the teacher's record) and held-out
   robots of unseen topology (seed 1, checked disjoint)
2. load the shipped teacher (``hyperpolicy/assets/teacher_flat_metamorph_star``: a MetaMorph* trained by
   ``hyperpolicy bench modumorph``, packed with ``hyperpolicy pack-run``; its training summary sits beside it)
3. make PD robots (training robots + mutants) and collect teacher data
4. distil a HyperDistill student
5. export one specialist per held-out robot (``.npz``; the hypernetwork runs once per robot)
6. evaluate teacher and specialists (numpy runtime, no torch in the loop) on training and held-out robots
7. print return / params / FLOPs / latency for teacher and specialist; write ``report.md`` with a plot
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

DEFAULTS = {"test_robots": 6, "variants_per_robot": 4, "transitions_per_robot": 1000, "epochs": 10,
            "batch_size": 2048, "seed": 0, "eval_episodes": 3}
TEACHER = Path(__file__).resolve().parent.parent / "assets" / "teacher_flat_metamorph_star"


def register(sub) -> None:
    p = sub.add_parser("quickstart", help="end-to-end demo: teacher -> data -> HyperDistill -> specialists (~2 min)")
    p.add_argument("--out", default="quickstart_out", help="output folder (default: %(default)s)")
    p.add_argument("--teacher", default=str(TEACHER), help="teacher run (default: the shipped one)")
    p.add_argument("--test-robots", type=int, default=DEFAULTS["test_robots"])
    p.add_argument("--variants-per-robot", type=int, default=DEFAULTS["variants_per_robot"])
    p.add_argument("--transitions-per-robot", type=int, default=DEFAULTS["transitions_per_robot"])
    p.add_argument("--epochs", type=int, default=DEFAULTS["epochs"])
    p.add_argument("--seed", type=int, default=DEFAULTS["seed"])
    p.set_defaults(func=run)


def _stage(i: int, text: str) -> float:
    print(f"\n== {i}. {text}", flush=True)
    return time.perf_counter()


def run(args) -> int:
    import shutil

    import torch

    from hyperpolicy.cli import CLIError
    from hyperpolicy.distill.collect import collect
    from hyperpolicy.distill.config import DistillConfig
    from hyperpolicy.distill.cost import median_us, robot_obs, teacher_row
    from hyperpolicy.distill.evaluate import evaluate_student
    from hyperpolicy.distill.export import export
    from hyperpolicy.distill.pd import PDConfig, make_pd_robots
    from hyperpolicy.distill.train import distill, load_student
    from hyperpolicy.morphology.design import check_disjoint, generate_robots, morphology_hash, write_robot_set
    from hyperpolicy.rl.evaluate import evaluate_policy, load_run, run_episodes
    from hyperpolicy.runtime import Specialist
    from hyperpolicy.utils.io import atomic_write_json, atomic_write_text

    out = Path(args.out)
    if out.exists():
        print(f"(removing the previous {out})")
        shutil.rmtree(out)
    t_all = time.perf_counter()
    times = {}

    t0 = _stage(1, "robots: the teacher's 12 training robots and held-out robots of unseen topology")
    teacher_dir = Path(args.teacher)
    summary_path = teacher_dir / "training_summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    train = generate_robots(12, seed=0, prefix="train")
    expected = summary.get("robots", {})
    mismatch = [m.name for m in train if m.name in expected and expected[m.name] != morphology_hash(m)]
    if expected and (mismatch or len(expected) != len(train)):
        raise CLIError(f"{summary_path}: the regenerated training robots {mismatch or ''} differ from the ones "
                       "the teacher was trained on (robot generator changed?)")
    test = generate_robots(args.test_robots, seed=1, prefix="test")
    write_robot_set(out / "robots" / "train", train, seed=0)
    write_robot_set(out / "robots" / "test", test, seed=1)
    check_disjoint(out / "robots" / "train", out / "robots" / "test")
    train_files = sorted(str(f) for f in (out / "robots" / "train" / "xml").glob("*.xml"))
    test_files = sorted(str(f) for f in (out / "robots" / "test" / "xml").glob("*.xml"))
    print(f"   {len(train)} training robots ({'match the teacher record' if expected else 'no teacher record'}), "
          f"{len(test)} held-out robots; limbs {[m.num_limbs for m in test]}")
    times["robots"] = time.perf_counter() - t0

    t0 = _stage(2, f"teacher: {teacher_dir}")
    teacher = load_run(teacher_dir)
    if summary:
        print(f"   {summary['policy']} on {summary['task']}, {summary['global_steps']:,} PPO steps "
              f"({summary['iterations']} iterations), training return {summary['first_mean_return']:.1f} -> "
              f"{summary['last_mean_return']:.1f}; produced by: {summary.get('command')}")
    times["teacher"] = time.perf_counter() - t0

    t0 = _stage(3, f"PD robots ({args.variants_per_robot} mutants per training robot) and teacher data")
    pd, _ = make_pd_robots(train, PDConfig(variants_per_robot=args.variants_per_robot, seed=args.seed))
    write_robot_set(out / "robots" / "pd", pd, seed=args.seed)
    pd_files = sorted(str(f) for f in (out / "robots" / "pd" / "xml").glob("*.xml"))
    collect(teacher, pd_files, args.transitions_per_robot, out / "data", seed=args.seed, robots_per_batch=16)
    times["collect"] = time.perf_counter() - t0

    t0 = _stage(4, "distil a HyperDistill student (KL to the teacher, Adam 3e-4, clip 0.5)")
    cfg = DistillConfig(data=str(out / "data"), student="hyperdistill", epochs=args.epochs,
                        batch_size=DEFAULTS["batch_size"], seed=args.seed, checkpoint_every=args.epochs)
    distill(cfg, out / "student")
    student = load_student(out / "student")
    times["distill"] = time.perf_counter() - t0

    t0 = _stage(5, "export one specialist per held-out robot (one hypernetwork call each)")
    for f in test_files:
        path, meta = export(student, f, out / "specialists" / f"{Path(f).stem}.npz", "npz")
        print(f"   {path}  ({meta['num_limbs']} limbs, {len(meta['actuator_names'])} actuators, "
              f"generated in {meta['generation_seconds'] * 1e3:.1f} ms)")
    times["export"] = time.perf_counter() - t0

    E = DEFAULTS["eval_episodes"]
    t0 = _stage(6, f"evaluate in simulation: teacher (torch) vs specialists (numpy runtime), {E} episodes per robot")
    sets = (("train", train_files), ("test", test_files))
    zero_act = lambda obs, assign: np.zeros_like(obs["action_mask"], dtype=np.float32)  # noqa: E731
    res = {"teacher": {k: evaluate_policy(teacher, f, episodes=E, deterministic=True)["mean_return"] for k, f in sets},
           "specialist": {k: evaluate_student(student, f, episodes=E)["mean_return"] for k, f in sets},
           "zero_action": {k: run_episodes(zero_act, f, "flat", teacher.config.task_overrides, E)["mean_return"]
                           for k, f in sets}}
    times["evaluate"] = time.perf_counter() - t0

    t0 = _stage(7, "cost per control step at batch 1 (one thread)")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        robot = test_files[int(np.argmax([m.num_limbs for m in test]))]
        trow = teacher_row("teacher", teacher.policy, robot_obs(robot, "flat", teacher.config.task_overrides,
                                                                teacher.bounds), teacher.normalize)
        sp = Specialist.load(out / "specialists" / f"{Path(robot).stem}.npz")
        state = robot_obs(robot, "flat", teacher.config.task_overrides, None)["proprioceptive"][0, : sp.n]
        srow = {"params": sp.num_params, "flops": sp.flops, "numpy_us": median_us(lambda: sp.forward(state), 2000)}
    finally:
        torch.set_num_threads(threads)
    times["cost"] = time.perf_counter() - t0
    rows = [("teacher (MetaMorph*, torch eager)", res["teacher"], trow["params_per_step"], trow["flops_counter"],
             trow["eager_us"]),
            ("HyperDistill specialist (numpy)", res["specialist"], srow["params"], srow["flops"], srow["numpy_us"])]
    header = f"{'policy':<36}{'train return':>14}{'held-out return':>17}{'params':>10}{'FLOPs/step':>12}{'latency':>12}"
    lines = [header]
    for name, r, params, flops, us in rows:
        lines.append(f"{name:<36}{r['train']:>14.1f}{r['test']:>17.1f}{params:>10,}{flops:>12,}{us:>10.0f}us")
    ratio = f"teacher / specialist: {trow['flops_counter'] / srow['flops']:.1f}x FLOPs, " \
            f"{trow['eager_us'] / srow['numpy_us']:.1f}x latency on `{Path(robot).stem}` ({sp.n} limbs)"
    z = res["zero_action"]
    lines.append(f"{'zero action (no torque, reference)':<36}{z['train']:>14.1f}{z['test']:>17.1f}")
    note = ("The reward is forward velocity; a robot applying no torque already collects the 'zero action' return by "
            "slumping from its spawn pose, and this small teacher (147k PPO steps) barely walks beyond it. "
            "docs/results/hyperdistill.md measures imitation (KL to the teacher) as well.")
    print("\n" + "\n".join(lines) + "\n" + ratio + "\n" + note)
    total = time.perf_counter() - t_all
    payload = {"returns": res, "teacher_cost": trow, "specialist_cost": srow, "cost_robot": Path(robot).stem,
               "times_s": times, "total_s": total}
    atomic_write_json(out / "results.json", payload)
    _plot(res, out / "report.png")
    atomic_write_text(out / "report.md", "\n".join([
        "# hyperpolicy quickstart report", "",
        f"Produced by `hyperpolicy quickstart --out {out}` in {total / 60:.1f} min.", "",
        f"Teacher `{teacher_dir.name}`: {summary.get('policy', teacher.config.policy)}, "
        f"{summary.get('global_steps', 0):,} PPO steps on the 12 training robots. Student: HyperDistill, "
        f"{len(pd)} PD robots x {args.transitions_per_robot} transitions, {args.epochs} epochs. Returns: {E} "
        "deterministic 1000-step episodes per robot on flat terrain; specialists run in the numpy runtime.", "",
        "```", *lines, "```", "", ratio, "", note, "", "![returns](report.png)", "",
        "Stage times (s): " + ", ".join(f"{k} {v:.0f}" for k, v in times.items()), ""]))
    print(f"\nwrote {out / 'report.md'}, {out / 'report.png'}, {out / 'results.json'}; specialists in "
          f"{out / 'specialists'} (run them without torch: examples/run_specialist.py); total {total / 60:.1f} min")
    return 0


def _plot(res: dict, path: Path) -> None:
    from matplotlib.figure import Figure

    from hyperpolicy.utils.io import atomic_path

    fig = Figure(figsize=(6, 3.5), layout="constrained")
    ax = fig.add_subplot()
    x = np.arange(2)
    for i, (key, label) in enumerate((("teacher", "teacher (Transformer)"), ("specialist", "HyperDistill specialist"),
                                      ("zero_action", "zero action (reference)"))):
        ax.bar(x + (i - 1) * 0.27, [res[key]["train"], res[key]["test"]], 0.27, label=label)
    ax.set_xticks(x, ["training robots", "held-out robots"])
    ax.set_ylabel("episode return (flat)")
    ax.legend()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
