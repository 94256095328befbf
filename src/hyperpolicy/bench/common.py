"""Helpers shared by the benchmark commands (this module adds no subcommand; ``cli/bench.py`` lists those)."""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from hyperpolicy.vla.evaluate import VLAEvalConfig


def parse_choices(text: str, choices: Iterable[str], flag: str, required: bool = False) -> list[str]:
    """A comma list of names (``--methods a,b``) -> the names in their order; a name outside ``choices`` (or, with
    ``required``, no name at all) is a ValueError naming ``flag`` and the choices."""
    choices = list(choices)
    names = [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in choices]
    if unknown or (required and not names):
        raise ValueError(f"{flag}: unknown {unknown}; choose from {choices}")
    return names


def cached_evaluation(cache: Path, cfg: VLAEvalConfig, run_dir: Path, step: int,
                      evaluate: Callable[[], dict[str, Any]], **key_fields: Any) -> dict[str, Any]:
    """``evaluate()``'s result, reused from the JSON file ``cache`` while its key matches, else evaluated and written
    there atomically. The key: the evaluation config (progress and workers aside: they do not change the numbers),
    the run's ``step``, ``key_fields``, and the name and mtime of the run's last checkpoint (a run trained anew to
    the same step count is evaluated anew). An unreadable cache file counts as none."""
    from hyperpolicy.runs import RunDir
    from hyperpolicy.utils.io import atomic_write_json

    ckpt = RunDir(run_dir).last_checkpoint()
    key = {"eval": cfg.to_dict() | {"progress": None, "workers": None}, "step": step, **key_fields,
           "checkpoint": [ckpt.name, ckpt.stat().st_mtime_ns] if ckpt is not None else None}
    if cache.exists():
        try:
            saved = json.loads(cache.read_text())
        except (OSError, json.JSONDecodeError):
            saved = {}
        if saved.get("key") == json.loads(json.dumps(key)):  # compared as JSON: tuples read back as lists
            print(f"[bench] {cache}: already evaluated, reusing it")
            return saved["result"]
    result = evaluate()
    atomic_write_json(cache, {"key": key, "result": result})
    return result
