"""Validate a LeRobot v3.0 dataset against its own meta/info.json.

:func:`check_dataset` returns a list of :class:`Problem` (file, field, message); an empty list means
the dataset is consistent. It finds missing and truncated files, columns whose dtype or shape
differs from ``features``, undecodable or wrongly sized images, NaN/inf values, gaps and duplicates
in episode and frame indices, nulls and strings where integers belong, statistics that cannot
normalise (``meta/stats.json``: missing, NaN, wrong shape), and totals that disagree with info.json.
Video features: the episode table's ``videos/<key>/*`` columns, and every MP4 file they name: missing,
unreadable (truncated), a frame size other than the feature's, episodes reaching past the end of the video;
``full=True`` also decodes every frame and looks up every episode frame's timestamp (within ``tolerance_s``).
``full=False`` (used by the loader on open and by ``demos collect`` before appending) decodes only the
first image of each column and reads the header (format, size, channels) of all the others, and only the
header of each video file.

The per-part rules (``info_problems``, ``episode_row_problems``, ``stats_problems``, ``read_image``)
live in :mod:`hyperpolicy.data.lerobot` and are the ones the readers apply, so a dataset that passes
this check is one the loaders read. :func:`require_valid` raises the problems as one ``DatasetError``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from hyperpolicy import keys
from hyperpolicy.data.errors import DatasetError
from hyperpolicy.data.lerobot import (
    EPISODE_COLUMNS,
    INFO_PATH,
    NUMERIC_DTYPES,
    STATS_PATH,
    TASKS_PATH,
    Feature,
    episode_files,
    episode_row_problems,
    image_bytes,
    info_problems,
    numeric_array,
    read_image,
    read_tasks,
    stats_problems,
)


@dataclass(frozen=True)
class Problem:
    """One inconsistency: the file (relative to the dataset root), the field, and what is wrong."""

    file: str
    field: str | None
    message: str

    def __str__(self) -> str:
        return f"{self.file}: {self.field}: {self.message}" if self.field else f"{self.file}: {self.message}"

    def at(self, root: str | Path) -> str:
        """The problem as a message naming the file's real path (``root`` joined to :attr:`file`; ``.``: the
        dataset folder itself)."""
        return str(Problem(str(Path(root) / self.file), self.field, self.message))


def check_dataset(root: str | Path, full: bool = True) -> list[Problem]:
    """All problems found in the dataset at ``root`` (see the module docstring)."""
    root = Path(root)
    problems: list[Problem] = []

    def add(path: Path | str, fld: str | None, msg: str) -> None:
        # the paths here are root / <part> (root as given: relative or absolute); a Problem names the part alone
        try:
            rel = str(Path(path).relative_to(root))
        except ValueError:
            rel = str(path)
        problems.append(Problem(rel, fld, msg))

    # --- info.json ----------------------------------------------------------------------------
    info_path = root / INFO_PATH
    if not root.is_dir():
        return [Problem(".", None, "dataset directory does not exist")]
    if not info_path.is_file():
        return [Problem(INFO_PATH, None, "missing")]
    try:
        info = json.loads(info_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        return [Problem(INFO_PATH, None, f"invalid JSON ({e})")]
    info_bad = info_problems(info)
    for fld, msg in info_bad:
        add(info_path, fld, msg)
    bad_fields = {fld for fld, _ in info_bad}
    if not isinstance(info, dict) or any(m == "missing" for _, m in info_bad) or bad_fields & {"features", "data_path"}:
        return problems  # the rest cannot be read without them
    features: dict[str, Feature] = {}
    for k, v in (info["features"] or {}).items():
        try:
            features[k] = Feature.from_json(k, v)
        except DatasetError as e:
            add(info_path, f"features.{k}", str(e).split(": ", 2)[-1])
    for k in keys.BOOKKEEPING_KEYS:
        if k not in features:
            add(info_path, f"features.{k}", "missing bookkeeping feature")

    # --- tasks, stats ---------------------------------------------------------------------------
    n_tasks = None
    task_strings: list[str] = []
    try:
        task_strings, _ = read_tasks(root / TASKS_PATH)
        n_tasks = len(task_strings)
    except DatasetError as e:
        add(root / TASKS_PATH, None, str(e).split(": ", 1)[-1])
    if not (root / STATS_PATH).is_file():
        add(root / STATS_PATH, None, "missing")
    else:
        try:
            stats = json.loads((root / STATS_PATH).read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            add(root / STATS_PATH, None, f"invalid JSON ({e})")
        else:
            for fld, msg in stats_problems(stats, features):
                add(root / STATS_PATH, fld, msg)

    # --- episode table --------------------------------------------------------------------------
    files = episode_files(root)
    if not files:
        add(root / "meta" / "episodes", None, "no episode files (chunk-XXX/file-YYY.parquet)")
        return problems
    rows: list[dict[str, Any]] = []
    for f in files:
        try:
            table = pq.read_table(f)
        except (pa.ArrowException, OSError) as e:
            add(f, None, f"unreadable (truncated or not parquet): {e}")
            continue
        missing = [c for c in EPISODE_COLUMNS if c not in table.column_names]
        if missing:
            add(f, ",".join(missing), "missing column(s)")
            continue
        for i, r in enumerate(table.to_pylist()):
            bad = episode_row_problems(r)
            for col, msg in bad:
                add(f, col, f"row {i}: {msg}")
            if not bad:
                r["_file"] = f
                rows.append(r)
    if not rows:
        return problems
    rows.sort(key=lambda r: r["episode_index"])
    indices = [int(r["episode_index"]) for r in rows]
    expected = list(range(len(indices)))
    if indices != expected:
        have = set(indices)
        gaps = [i for i in range(max(indices) + 1) if i not in have]
        dups = sorted({i for i in indices if indices.count(i) > 1})
        msg = []
        if gaps:
            msg.append(f"missing episode(s) {gaps[:10]}{'...' if len(gaps) > 10 else ''}")
        if dups:
            msg.append(f"duplicate episode(s) {dups[:10]}")
        add(rows[0]["_file"], "episode_index", "; ".join(msg) or "not 0..E-1")
    position = 0
    for r in rows:
        f = r["_file"]
        e = r["episode_index"]
        if int(r["dataset_to_index"]) - int(r["dataset_from_index"]) != int(r["length"]):
            add(f, "length", f"episode {e}: length {r['length']} != dataset_to_index - dataset_from_index")
        if int(r["dataset_from_index"]) != position:
            add(f, "dataset_from_index", f"episode {e}: starts at {r['dataset_from_index']}, expected {position}")
        position = int(r["dataset_to_index"])
        for t in r["tasks"] or []:
            if task_strings and t not in task_strings:
                add(f, "tasks", f"episode {e}: task {t!r} not in meta/tasks.parquet")
    total_frames = sum(int(r["length"]) for r in rows)
    if "total_episodes" in info and "total_episodes" not in bad_fields and int(info["total_episodes"]) != len(rows):
        add(info_path, "total_episodes", f"{info['total_episodes']} but the episode table has {len(rows)}")
    if "total_frames" in info and "total_frames" not in bad_fields and int(info["total_frames"]) != total_frames:
        add(info_path, "total_frames", f"{info['total_frames']} but the episodes sum to {total_frames}")
    used_tasks = {t for r in rows for t in (r["tasks"] or [])}
    # tasks.parquet is written before the episode table (the commit point), so after an interrupted
    # append it may list a task no episode uses yet; that is consistent, a missing task is not.
    tasks_ok = "total_tasks" in info and "total_tasks" not in bad_fields and n_tasks is not None
    if tasks_ok and not len(used_tasks) <= int(info["total_tasks"]) <= n_tasks:
        add(
            info_path,
            "total_tasks",
            f"{info['total_tasks']}, expected between {len(used_tasks)} (tasks used by episodes) "
            f"and {n_tasks} (rows of meta/tasks.parquet)",
        )

    # --- data files -----------------------------------------------------------------------------
    by_file: dict[Path, list[dict[str, Any]]] = {}
    for r in rows:
        try:
            path = root / str(info["data_path"]).format(
                chunk_index=int(r["data/chunk_index"]), file_index=int(r["data/file_index"])
            )
        except (KeyError, ValueError, IndexError) as e:
            add(info_path, "data_path", f"cannot format template: {e}")
            return problems
        by_file.setdefault(path, []).append(r)
    for path, eps in by_file.items():
        _check_data_file(root, path, eps, features, n_tasks, full, add)
    video_keys = [k for k, f in features.items() if f.dtype == "video"]
    if video_keys and "video_path" not in bad_fields and "fps" not in bad_fields:
        _check_videos(root, info, rows, video_keys, features, full, add)
    return problems


def _check_videos(root, info, rows, video_keys, features, full, add) -> None:
    from hyperpolicy.data.video import (
        DEFAULT_TOLERANCE_S,
        episode_column,
        frame_timestamps,
        probe_video,
        video_row_problems,
    )

    fps = float(info["fps"])
    tol = DEFAULT_TOLERANCE_S
    for key in video_keys:
        by_file: dict[Path, list[dict[str, Any]]] = {}
        for r in rows:
            bad = video_row_problems(r, key)
            for col, msg in bad:
                add(r["_file"], col, f"episode {r['episode_index']}: {msg}")
            if bad:
                continue
            path = root / str(info["video_path"]).format(video_key=key,
                                                         chunk_index=int(r[episode_column(key, "chunk_index")]),
                                                         file_index=int(r[episode_column(key, "file_index")]))
            by_file.setdefault(path, []).append(r)
        h, w, _ = features[key].image_hwc
        for path, eps in by_file.items():
            prefix = f"{path}: {key}: "
            try:
                probe = probe_video(path, key)
                stamps = frame_timestamps(path, key) if full else None
            except DatasetError as e:
                msg = str(e).removeprefix(prefix)
                if msg == "missing video file":
                    msg += f" (episodes {[r['episode_index'] for r in eps][:10]})"
                add(path, key, msg)
                continue
            if (probe.height, probe.width) != (h, w):
                add(path, key, f"frames of {probe.height}x{probe.width} (HxW), expected {h}x{w} (meta/info.json)")
            for r in eps:
                e = r["episode_index"]
                start = float(r[episode_column(key, "from_timestamp")])
                end = float(r[episode_column(key, "to_timestamp")])
                if probe.end_s is not None and end > probe.end_s + 0.5 / fps:
                    add(path, key, f"episode {e}: to_timestamp {end:.6f} s is past the end of the video "
                                   f"({probe.end_s:.6f} s): truncated video or wrong episode table")
                    continue
                if stamps is None:
                    continue
                want = start + np.arange(int(r["length"])) / fps  # (T,) the episode's frame times in the file
                if stamps.size == 0:
                    add(path, key, f"episode {e}: the video has no frames")
                    continue
                j = np.clip(np.searchsorted(stamps, want), 1, max(len(stamps) - 1, 1))
                near = np.minimum(np.abs(stamps[j - 1] - want), np.abs(stamps[np.minimum(j, len(stamps) - 1)] - want))
                bad = np.flatnonzero(near >= tol)
                if bad.size:
                    k = int(bad[0])
                    add(path, key, f"episode {e}: frame {k}: no frame within tolerance_s={tol:g} of timestamp "
                                   f"{want[k]:.6f} s ({bad.size} frame(s) missing)")


def _check_data_file(root, path, eps, features, n_tasks, full, add) -> None:
    if not path.is_file():
        add(path, None, f"missing data file (episodes {[r['episode_index'] for r in eps][:10]})")
        return
    try:
        table = pq.ParquetFile(path).read()
    except (pa.ArrowException, OSError) as e:
        add(path, None, f"unreadable (truncated or not parquet): {e}")
        return
    cols = set(table.column_names)
    arrays: dict[str, np.ndarray] = {}
    for k, feat in features.items():
        if feat.dtype in ("video", "string"):
            continue
        if k not in cols:
            add(path, k, "column missing (declared in meta/info.json features)")
            continue
        col = table.column(k)
        if feat.dtype == "image":
            _check_images(root, path, k, col, feat, full, add)
            continue
        t = col.type
        value_type = t.value_type if pa.types.is_list(t) or pa.types.is_fixed_size_list(t) else t
        while pa.types.is_list(value_type) or pa.types.is_fixed_size_list(value_type):
            value_type = value_type.value_type
        want = NUMERIC_DTYPES[feat.dtype]
        if value_type != want:
            add(path, k, f"dtype {value_type}, expected {feat.dtype} (meta/info.json)")
            continue
        try:
            arr = numeric_array(col, feat, "x")
        except DatasetError as e:
            add(path, k, str(e).split(": ", 1)[-1].replace("x: ", ""))
            continue
        if arr.dtype.kind == "f":
            bad = ~np.isfinite(arr.reshape(len(arr), -1)).all(axis=1)
            if bad.any():
                add(path, k, f"{int(bad.sum())} frame(s) with NaN/inf, first at row {int(np.flatnonzero(bad)[0])}")
        arrays[k] = arr
    if keys.EPISODE_INDEX not in arrays or keys.FRAME_INDEX not in arrays:
        return
    ep = arrays[keys.EPISODE_INDEX].astype(np.int64)
    fi = arrays[keys.FRAME_INDEX].astype(np.int64)
    for r in eps:
        e = int(r["episode_index"])
        sel = np.flatnonzero(ep == e)
        if len(sel) != int(r["length"]):
            add(path, keys.EPISODE_INDEX, f"episode {e}: {len(sel)} frames, meta/episodes says {r['length']}")
            continue
        frames = np.sort(fi[sel])
        if not np.array_equal(frames, np.arange(len(sel))):
            missing = sorted(set(range(len(sel))) - set(frames.tolist()))[:10]
            add(path, keys.FRAME_INDEX, f"episode {e}: frame_index not 0..{len(sel) - 1} (missing {missing})")
        if keys.INDEX in arrays:
            idx = np.sort(arrays[keys.INDEX][sel].astype(np.int64))
            want = np.arange(int(r["dataset_from_index"]), int(r["dataset_to_index"]))
            if not np.array_equal(idx, want):
                add(path, keys.INDEX, f"episode {e}: index not {want[0]}..{want[-1]}")
    if keys.TASK_INDEX in arrays and n_tasks is not None:
        ti = arrays[keys.TASK_INDEX]
        bad = (ti < 0) | (ti >= n_tasks)
        if bad.any():
            add(path, keys.TASK_INDEX, f"{int(bad.sum())} row(s) outside 0..{n_tasks - 1}")


def _check_images(root, path, key, col, feat, full, add) -> None:
    try:
        data = image_bytes(col, root)
    except (DatasetError, OSError) as e:
        add(path, key, str(e))
        return
    # full: decode every image; quick: decode the first and read the header of every other one (format, size and
    # channels: what the loaders would trip over), so quick rejects what the loaders could not read
    bad = []
    for i, b in enumerate(data):
        try:
            read_image(b, feat.image_hwc, decode=full or i == 0)
        except DatasetError as e:
            bad.append((i, str(e)))
    if bad:
        i, msg = bad[0]
        more = f" (and {len(bad) - 1} more row(s))" if len(bad) > 1 else ""
        add(path, key, f"row {i}: {msg}{more}")


def require_valid(root: str | Path, full: bool = False, what: str = "") -> None:
    """``DatasetError`` naming the problems of the dataset at ``root`` (:func:`check_dataset`), if any: one line
    for one problem, else a count and a list. ``what`` follows the count (e.g. what the caller refused to do)."""
    root = Path(root)
    problems = check_dataset(root, full=full)
    if not problems:
        return
    lines = [p.at(root) for p in problems[:20]]
    if len(problems) == 1:
        raise DatasetError(f"{lines[0]}{what}")
    more = f"\n  ... and {len(problems) - 20} more" if len(problems) > 20 else ""
    listing = "\n  ".join(lines)
    raise DatasetError(f"{root}: {len(problems)} problems{what}:\n  {listing}{more}")
