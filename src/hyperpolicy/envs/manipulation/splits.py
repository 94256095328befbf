"""Task splits of Meta-World for adaptation experiments (HyperLoRA, thesis ch. 9), as committed JSON files.

``splits/hyperlora.json`` holds the split of ``bench hyperlora``:

- ``source``: the tasks the monolithic VLA is pretrained on (MT10);
- ``adaptation``: Meta-World v3 tasks outside MT10 whose scripted experts are reliable, adapted to with K
  demonstrations each;
- ``unseen``: reliable tasks outside MT10 held out from adaptation (zero-shot evaluation).

Reliability is measured by ``scripts/measurements/expert_reliability.py`` (the scripted expert's success over
the first attempts that ``demos collect --seed 0`` makes, state-only) and recorded next to the split in
``splits/expert_reliability.json``; :func:`make_split` turns those rates into the split (a pure function of the
rates, the threshold, the number of unseen tasks and a seed).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hyperpolicy.envs.manipulation.metaworld_env import MT10, MT50

SPLITS_DIR = Path(__file__).with_name("splits")
RELIABILITY_FILE = SPLITS_DIR / "expert_reliability.json"


@dataclass(frozen=True)
class TaskSplit:
    """Source, adaptation and unseen target tasks (disjoint, all Meta-World v3 names)."""

    name: str
    source: tuple[str, ...]
    adaptation: tuple[str, ...]
    unseen: tuple[str, ...]
    rule: str
    """How the split was made (threshold, counts, seed), in words."""

    def __post_init__(self) -> None:
        where = f"task split '{self.name}'"
        for part in ("source", "adaptation", "unseen"):
            tasks = getattr(self, part)
            unknown = sorted(set(tasks) - set(MT50))
            if unknown or not tasks:
                raise ValueError(f"{where}: {part}: unknown or no Meta-World v3 tasks {unknown or list(tasks)}")
            if len(set(tasks)) != len(tasks):
                raise ValueError(f"{where}: {part}: duplicate tasks")
        for a, b in (("source", "adaptation"), ("source", "unseen"), ("adaptation", "unseen")):
            common = sorted(set(getattr(self, a)) & set(getattr(self, b)))
            if common:
                raise ValueError(f"{where}: {a} and {b} share {common}")

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "source": list(self.source), "adaptation": list(self.adaptation),
                "unseen": list(self.unseen), "rule": self.rule}


def make_split(reliability: dict[str, float], *, threshold: float = 0.9, unseen_fraction: float = 0.25,
               seed: int = 0, name: str = "hyperlora") -> TaskSplit:
    """The split from measured expert success rates (task -> rate over the tasks outside MT10): tasks with a
    rate >= ``threshold`` are reliable; a seeded permutation of them (in MT50 order) holds out
    ``round(unseen_fraction * n)`` (at least 1) as unseen, the rest are adaptation tasks (kept in MT50 order)."""
    if not 0 < unseen_fraction < 1:
        raise ValueError(f"make_split: unseen_fraction must be in (0, 1), got {unseen_fraction}")
    inside = sorted(set(reliability) & set(MT10))
    if inside:
        raise ValueError(f"make_split: {inside} are MT10 (source) tasks")
    reliable = [t for t in MT50 if t in reliability and reliability[t] >= threshold]
    if len(reliable) < 2:
        raise ValueError(f"make_split: {len(reliable)} reliable task(s) at threshold {threshold}; need >= 2")
    n_unseen = max(1, round(unseen_fraction * len(reliable)))
    held = set(np.asarray(reliable)[np.random.default_rng(seed).permutation(len(reliable))[:n_unseen]].tolist())
    rule = (f"source = MT10; among the {len(reliability)} tasks outside MT10, the {len(reliable)} whose scripted "
            f"expert succeeded in >= {threshold:.0%} of the measured attempts; {n_unseen} of them (a permutation "
            f"seeded {seed}) held out as unseen, the other {len(reliable) - n_unseen} for adaptation")
    return TaskSplit(name, MT10, tuple(t for t in reliable if t not in held), tuple(t for t in reliable if t in held),
                     rule)


def load_split(name_or_path: str | Path = "hyperlora") -> TaskSplit:
    """A committed split (``splits/<name>.json``) or a split file; ``ValueError`` naming the file and field."""
    path = Path(name_or_path)
    if path.suffix != ".json":
        path = SPLITS_DIR / f"{name_or_path}.json"
    try:
        raw = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"task split {path}: not a readable JSON file ({e})") from None
    missing = [k for k in ("source", "adaptation", "unseen") if not isinstance(raw.get(k), list)]
    if missing:
        raise ValueError(f"task split {path}: missing list field(s) {missing}")
    try:
        return TaskSplit(str(raw.get("name", path.stem)), tuple(raw["source"]), tuple(raw["adaptation"]),
                         tuple(raw["unseen"]), str(raw.get("rule", "")))
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None


__all__ = ["RELIABILITY_FILE", "SPLITS_DIR", "TaskSplit", "load_split", "make_split"]
