"""``hyperpolicy demos``: collect, inspect, check and import demonstration datasets (LeRobot v3.0).

hyperpolicy demos collect --suite metaworld --tasks mt10 --episodes-per-task 20 --out DIR [--workers N] [--video]
hyperpolicy demos info DIR
hyperpolicy demos view DIR --episode 0 --out ep0.gif
hyperpolicy demos check DIR
hyperpolicy demos import-hdf5 FILE... --out DIR
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def register(subparsers) -> None:
    demos = subparsers.add_parser("demos", help="demonstration datasets (LeRobot v3.0 format)")
    sub = demos.add_subparsers(dest="demos_command", metavar="SUBCOMMAND", required=True)

    p = sub.add_parser("collect", help="run scripted experts and record successful episodes",
                       description="Every CollectConfig field has a flag (help: the field's docstring), except "
                                   "`progress` (--no-progress).")
    p.add_argument("--suite", choices=["metaworld"], default="metaworld")
    p.add_argument("--report", type=Path, default=None, help="also write this run's report as JSON")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (CollectConfig.progress off)")
    p.set_defaults(func=_collect, collect_flags=add_collect_flags(p))

    p = sub.add_parser("info", help="per-task summary of a dataset")
    p.add_argument("dir", type=Path)
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(func=_info)

    p = sub.add_parser("view", help="write a strip (PNG) or animation (GIF) of one episode's frames")
    p.add_argument("dir", type=Path)
    p.add_argument("--episode", type=int, default=0)
    p.add_argument("--out", type=Path, required=True, help="FILE.png (strip) or FILE.gif (animation)")
    p.add_argument("--camera", default=None, help="image feature suffix (default: the first)")
    p.add_argument("--frames", type=int, default=8, help="frames in a PNG strip")
    p.set_defaults(func=_view)

    p = sub.add_parser("check", help="validate files, shapes, dtypes, NaNs and indices against info.json")
    p.add_argument("dir", type=Path)
    p.add_argument("--quick", action="store_true", help="decode one image per file instead of all")
    p.set_defaults(func=_check)

    p = sub.add_parser("import-hdf5", help="convert robomimic / LIBERO HDF5 files into a dataset")
    p.add_argument("files", type=Path, nargs="+")
    p.add_argument("--out", type=Path, required=True, help="new dataset directory")
    p.add_argument("--fps", type=float, default=20.0, help="control rate of the recordings (LIBERO: 20)")
    p.add_argument("--task", default=None, help="instruction when a file has no problem_info")
    p.add_argument("--no-flip", action="store_true", help="keep images as stored (default: rotate 180)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_import_hdf5)


def add_collect_flags(parser: argparse.ArgumentParser):
    """One flag per :class:`CollectConfig` field but ``progress`` (``--no-progress``, as the other data commands).
    ``--tasks`` stays one word (mt10, mt50 or a comma list) and defaults to mt10; ``--out`` is required."""
    from hyperpolicy.data.collect import CollectConfig
    from hyperpolicy.data.video import CODECS
    from hyperpolicy.envs.manipulation.metaworld_env import CAMERAS
    from hyperpolicy.utils.config import add_config_flags, field_docs

    docs = field_docs(CollectConfig)
    return add_config_flags(parser, CollectConfig, exclude=("progress",), extra={
        "tasks": {"nargs": None, "type": str, "metavar": "TASKS",
                  "help": f"{docs['tasks']} (default: {COLLECT_TASKS})"},
        "out": {"type": Path, "required": True, "metavar": "DIR", "help": docs["out"]},
        "camera": {"choices": CAMERAS},
        "video_codec": {"choices": CODECS},
    })


COLLECT_TASKS = "mt10"  # ``demos collect``'s default --tasks (CollectConfig's own default is one task)


def _collect(args: argparse.Namespace) -> int:
    from hyperpolicy.cli import CLIError
    from hyperpolicy.data.collect import CollectConfig, collect_metaworld
    from hyperpolicy.data.errors import DatasetError
    from hyperpolicy.utils.gl import RenderUnavailable
    from hyperpolicy.utils.io import atomic_write_json

    config = CollectConfig(**{"tasks": COLLECT_TASKS, **args.collect_flags.values(args)},
                           progress=not args.no_progress)
    if config.video:
        from hyperpolicy.data.video import VideoCodec

        try:
            VideoCodec.named(config.video_codec)  # refused before any episode runs
        except DatasetError as e:
            raise CLIError(f"--video-codec {config.video_codec}: {e}") from None
    try:
        report = collect_metaworld(config)
    except RenderUnavailable as e:
        raise CLIError(str(e)) from None
    summary = report.to_json()
    print(
        f"collected {summary['episodes']} episodes, {summary['frames']} frames in {summary['seconds']:.1f}s "
        f"({summary['episodes_per_min']:.1f} episodes/min, {summary['frames_per_s']:.1f} frames/s)"
    )
    for task, t in summary["tasks"].items():
        print(f"  {task:28s} expert success {t['successes']}/{t['attempts']}")
    if args.report:
        atomic_write_json(args.report, summary)
    return 0


def _info(args: argparse.Namespace) -> int:
    from hyperpolicy.data.collect import expert_success_rates
    from hyperpolicy.data.lerobot import DatasetMeta

    meta = DatasetMeta.load(args.dir)
    rates = expert_success_rates(meta.collection, meta.episodes)
    rows: dict[str, dict] = {}
    for ep in meta.episodes:
        task = ep["tasks"][0] if ep["tasks"] else "?"
        r = rows.setdefault(task, {"env_name": ep.get("hyperpolicy/env_name"), "episodes": 0, "frames": 0})
        r["episodes"] += 1
        r["frames"] += int(ep["length"])
    for r in rows.values():
        r["mean_length"] = r["frames"] / r["episodes"]
        r["expert_success"] = rates.get(r["env_name"]) if r["env_name"] else None
    summary = {
        "dir": str(args.dir),
        "fps": meta.fps,
        "episodes": len(meta.episodes),
        "frames": meta.total_frames,
        "tasks": len(meta.tasks),
        "features": {k: f.to_json() for k, f in meta.features.items()},
        "per_task": rows,
    }
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    print(
        f"{args.dir}: {summary['episodes']} episodes, {summary['frames']} frames, {summary['tasks']} tasks, "
        f"{meta.fps:g} fps"
    )
    feats = ", ".join(
        f"{k} {f.dtype}{list(f.shape)}"
        for k, f in meta.features.items()
        if k not in ("timestamp", "frame_index", "episode_index", "index", "task_index")
    )
    print(f"features: {feats}")
    print(f"{'task':48s} {'episodes':>8s} {'frames':>8s} {'mean len':>8s} {'expert':>7s}")
    for task, r in rows.items():
        rate = "" if r["expert_success"] is None else f"{r['expert_success']:.2f}"
        print(f"{task[:48]:48s} {r['episodes']:8d} {r['frames']:8d} {r['mean_length']:8.1f} {rate:>7s}")
    return 0


def _view(args: argparse.Namespace) -> int:
    import numpy as np
    from PIL import Image

    from hyperpolicy.cli import CLIError
    from hyperpolicy.data.lerobot import DatasetMeta
    from hyperpolicy.data.reader import read_episode_images
    from hyperpolicy.utils.io import atomic_path

    suffix = args.out.suffix.lower()
    if suffix not in (".png", ".gif"):
        raise CLIError(f"--out {args.out}: expected a .png or .gif file name")
    meta = DatasetMeta.load(args.dir)
    if not 0 <= args.episode < len(meta.episodes):
        raise CLIError(f"--episode {args.episode}: dataset has episodes 0..{len(meta.episodes) - 1}")
    if not meta.image_keys:
        raise CLIError(f"{args.dir}: dataset has no image or video features")
    key = meta.image_keys[0] if args.camera is None else f"observation.images.{args.camera}"
    if key not in meta.image_keys:
        raise CLIError(f"--camera {args.camera}: not in {meta.image_keys}")
    frames = read_episode_images(meta, args.episode, key)  # (T, H, W, C) uint8
    shown = len(frames)
    if suffix == ".png":
        idx = np.linspace(0, len(frames) - 1, num=min(args.frames, len(frames))).round().astype(int)
        strip = np.concatenate([frames[i] for i in idx], axis=1)  # (H, n*W, C)
        shown = len(idx)
        with atomic_path(args.out, suffix=".png") as tmp:
            Image.fromarray(strip).save(tmp, format="PNG")
    else:
        images = [Image.fromarray(f) for f in frames]
        with atomic_path(args.out, suffix=".gif") as tmp:
            images[0].save(
                tmp,
                format="GIF",
                save_all=True,
                append_images=images[1:],
                duration=max(20, int(1000 / meta.fps)),
                loop=0,
            )
    which = f"{shown} of the {len(frames)}" if shown < len(frames) else f"all {len(frames)}"
    print(f"wrote {args.out} ({which} frames of episode {args.episode}, {key})")
    return 0


def _check(args: argparse.Namespace) -> int:
    from hyperpolicy.data.check import check_dataset

    problems = check_dataset(args.dir, full=not args.quick)
    if not problems:
        print(f"{args.dir}: OK")
        return 0
    for p in problems:
        print(p.at(args.dir))  # the file's real path (the dataset folder as given, then the file in it)
    print(f"{args.dir}: {len(problems)} problem(s)")
    return 1


def _import_hdf5(args: argparse.Namespace) -> int:
    from hyperpolicy.data.hdf5_import import ImportConfig, import_hdf5

    cfg = ImportConfig(
        files=tuple(args.files),
        out=args.out,
        fps=args.fps,
        task=args.task,
        flip=not args.no_flip,
        progress=not args.no_progress,
    )
    meta = import_hdf5(cfg)
    print(f"wrote {args.out}: {len(meta.episodes)} episodes, {meta.total_frames} frames, {len(meta.tasks)} tasks")
    return 0
