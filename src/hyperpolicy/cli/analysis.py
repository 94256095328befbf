"""``hyperpolicy plot``, ``hyperpolicy render-rollout`` and ``hyperpolicy analyze``: look at trained runs.

hyperpolicy plot RUN... --out curves.png [--metric mean_return] [--x global_step] [--labels A,B,...] [--smooth K]
hyperpolicy render-rollout --run RUN --robot FILE --out walk.gif [--steps 300] [--fps 25]
hyperpolicy analyze actions --run RUN --robot FILE --out actions.png [--steps 500] [--json actions.json]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from hyperpolicy.cli import CLIError


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text}")
    return value


def register(subparsers) -> None:
    p = subparsers.add_parser("plot", help="learning curves of runs, mean ± std over seeds")
    p.add_argument("runs", nargs="+", type=Path, metavar="RUN", help="run directories (with metrics.jsonl)")
    p.add_argument("--out", type=Path, required=True, help="FILE.png")
    p.add_argument("--metric", default="mean_return", help="metrics.jsonl column to plot (default %(default)s)")
    p.add_argument("--x", default="global_step", help="x-axis column (default %(default)s)")
    p.add_argument("--labels", default=None,
                   help="comma-separated label per run; runs with the same label are pooled as seeds "
                        "(default: policy name + fa/hn for modumorph, from config.json)")
    p.add_argument("--smooth", type=_positive, default=1, help="trailing moving-average window (default 1: none)")
    p.add_argument("--title", default=None)
    p.set_defaults(func=plot_cmd)

    r = subparsers.add_parser("render-rollout", help="animate a trained policy walking one robot (GIF/MP4)")
    _rollout_args(r, steps=300)
    r.add_argument("--out", type=Path, required=True, help="FILE.gif or FILE.mp4 (mp4 needs imageio-ffmpeg)")
    r.add_argument("--width", type=_positive, default=320)
    r.add_argument("--height", type=_positive, default=240)
    r.add_argument("--fps", type=float, default=25.0, help="playback frame rate (default %(default)s)")
    r.add_argument("--stochastic", action="store_true", help="sample actions instead of using the mean")
    r.set_defaults(func=render_rollout_cmd)

    a = subparsers.add_parser("analyze", help="analyses of a trained policy")
    sub = a.add_subparsers(dest="analyze_command", metavar="ANALYSIS", required=True)
    c = sub.add_parser("actions", help="joint action correlation matrix over a deterministic rollout")
    _rollout_args(c, steps=500)
    c.add_argument("--out", type=Path, required=True, help="heatmap FILE.png")
    c.add_argument("--json", type=Path, default=None, help="also write joint names + matrix as JSON")
    c.set_defaults(func=analyze_actions_cmd)


def _rollout_args(p: argparse.ArgumentParser, steps: int) -> None:
    p.add_argument("--run", type=Path, required=True, help="training run directory")
    p.add_argument("--robot", required=True, help="robot MJCF file")
    p.add_argument("--steps", type=_positive, default=steps, help="control steps (default %(default)s)")
    p.add_argument("--task", default=None, help="locomotion task (default: the run's)")
    p.add_argument("--seed", type=int, default=0)


def _check_run(run: Path) -> None:
    from hyperpolicy.runs.layout import RunDir

    rd = RunDir(run)
    if not rd.exists():
        raise CLIError(f"{run}: not a training run (no {rd.config_path})")


def plot_cmd(args) -> int:
    from hyperpolicy.analysis.curves import group_runs, plot_curves

    if args.out.suffix.lower() != ".png":
        raise CLIError(f"--out {args.out}: expected a .png file name")
    labels = None
    if args.labels is not None:
        labels = [s.strip() for s in args.labels.split(",")]
        if len(labels) != len(args.runs) or not all(labels):
            raise CLIError(f"--labels: expected {len(args.runs)} non-empty comma-separated labels "
                           f"(one per run), got {args.labels!r}")
    groups = group_runs(args.runs, labels)
    curves = plot_curves(groups, args.out, metric=args.metric, x=args.x, title=args.title, smooth=args.smooth)
    width = max(len(label) for label in curves)
    for label, c in curves.items():
        if c.x.size:
            print(f"{label:<{width}}  {len(c.runs)} run(s)  final {args.metric} {c.mean[-1]:10.3f} ± {c.std[-1]:8.3f}"
                  f"  at {args.x} {c.x[-1]:g}")
        else:
            print(f"{label:<{width}}  {len(c.runs)} run(s)  no finite {args.metric}")
    print(f"wrote {args.out}")
    return 0


def render_rollout_cmd(args) -> int:
    from hyperpolicy.analysis.rollout import rollout, write_animation

    suffix = args.out.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise CLIError(f"--out {args.out}: expected a .gif or .mp4 file name")
    if suffix == ".mp4":
        from hyperpolicy.analysis.rollout import mp4_writer_available

        if not mp4_writer_available():  # fail before the rollout, not after it
            raise CLIError(f"--out {args.out}: writing MP4 needs the imageio-ffmpeg package "
                           "(pip install imageio-ffmpeg); or write a .gif")
    _check_run(args.run)
    from hyperpolicy.utils.gl import RenderUnavailable

    try:
        res = rollout(args.run, args.robot, args.steps, task=args.task, deterministic=not args.stochastic,
                      render=True, width=args.width, height=args.height, seed=args.seed, progress=True)
    except RenderUnavailable as e:
        raise CLIError(f"cannot render: {e}") from e
    write_animation(res["frames"], args.out, fps=args.fps)
    falls = len(res["episode_ends"])
    print(f"wrote {args.out} ({len(res['frames'])} frames, {args.width}x{args.height} @ {args.fps:g} fps); "
          f"return {sum(res['returns']):.1f}, torso x {res['x'][0]:+.2f} -> {res['x'][-1]:+.2f}"
          + (f", fell {falls}x (env reset)" if falls else ""))
    return 0


def analyze_actions_cmd(args) -> int:
    from hyperpolicy.analysis.actions import analyze_actions, plot_action_correlation, write_correlation_json

    if args.out.suffix.lower() != ".png":
        raise CLIError(f"--out {args.out}: expected a .png file name")
    if args.steps < 2:
        raise CLIError("--steps: need at least 2 steps to correlate actions")
    _check_run(args.run)
    res = analyze_actions(args.run, args.robot, args.steps, task=args.task, seed=args.seed)
    names, m = res["joint_names"], res["matrix"]
    plot_action_correlation(m, names, args.out, title=f"joint action correlation: {Path(args.robot).stem}")
    if args.json:
        write_correlation_json(args.json, names, m, run=str(args.run), robot=str(args.robot), steps=args.steps)
    msg = f"wrote {args.out}" + (f" and {args.json}" if args.json else "") + f" ({len(names)} actuated joints"
    if res["constant_joints"]:
        msg += f"; constant, correlation undefined: {', '.join(res['constant_joints'])}"
    print(msg + ")")
    return 0
