"""Checks of command-line values shared by the commands, run before any work starts.

Argparse types (``type=positive_int``) make argparse name the option in its error; the ``check_*``
helpers raise :class:`~hyperpolicy.cli.CLIError` naming the option and the path.
"""

from __future__ import annotations

import os
from pathlib import Path

from hyperpolicy.cli import CLIError
from hyperpolicy.utils.config import positive_int  # noqa: F401 (the CLI's argparse type, re-exported)


def check_output_file(path: str | os.PathLike | None, option: str) -> Path | None:
    """Refuse an output file path that cannot be written (a directory, or under a file), so a command
    fails before its work instead of after it. ``None`` (option not given) passes."""
    if path is None:
        return None
    p = Path(path)
    if p.is_dir():
        raise CLIError(f"{option} {p}: is a directory; expected a file name")
    parent = p.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise CLIError(f"{option} {p}: {parent} is a file, not a directory")
    if not os.access(parent, os.W_OK):
        raise CLIError(f"{option} {p}: {parent} is not writable")
    return p


def dataset_of(path: str | os.PathLike) -> tuple[Path, str] | None:
    """(folder, what) of the dataset that ``path`` is or lies in: a demonstration dataset (its folder holds
    ``meta/info.json``) or a distillation dataset (``manifest.json`` of format ``hyperpolicy.distill/...``); None
    when there is none."""
    import json

    p = Path(path).expanduser().resolve()
    for folder in (p, *p.parents):
        if (folder / "meta" / "info.json").is_file():
            return folder, "a demonstration dataset (it holds meta/info.json)"
        manifest = folder / "manifest.json"
        if manifest.is_file():
            try:
                fmt = json.loads(manifest.read_text()).get("format", "")
            except (OSError, UnicodeDecodeError, ValueError, AttributeError):
                continue
            if isinstance(fmt, str) and fmt.startswith("hyperpolicy.distill"):
                return folder, "a distillation dataset (it holds manifest.json)"
    return None


def check_run_out(out: str | os.PathLike, option: str = "--out") -> None:
    """Refuse a run's output folder that is a dataset or lies inside one (:func:`dataset_of`): the run's files
    would mix with the dataset's. Run before any work."""
    found = dataset_of(out)
    if found is not None:
        folder, what = found
        where = "is" if folder == Path(out).expanduser().resolve() else f"lies inside {folder}, which is"
        raise CLIError(f"{option} {out}: {where} {what}; choose a folder outside it")
