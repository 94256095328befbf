"""Typed config of a distillation run (saved as ``RUN/config.json``; unknown keys are errors)."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hyperpolicy.utils.config import check_field_types, config_from_dict
from hyperpolicy.utils.precision import PRECISIONS


@dataclass(frozen=True)
class DistillConfig:
    """Defaults are the thesis settings (thesis ch. 7: Adam 3e-4, batch 5120, grad clip 0.5, 150 epochs);
    ``DISTILL_PRESETS["cpu"]`` fits 2 cores."""

    data: str
    """Distillation dataset directory (``hyperpolicy collect``)."""
    student: str = "hyperdistill"
    """Registered student (distill.students.STUDENTS)."""
    student_overrides: dict[str, Any] = field(default_factory=dict)
    """Policy config fields of the student (e.g. {"encoder": "gnn", "context_dropout": 0.0})."""
    seed: int = 0
    """Seed of the student init and the data order."""
    epochs: int = 150
    """Passes over the data (thesis: 150; 50 in ablations)."""
    total_samples: int | None = None
    """If set, train on exactly this many samples instead of ``epochs`` passes (equal budgets across
    students): the last epoch stops part-way."""
    batch_size: int = 5120
    """Global batch (split across DDP ranks)."""
    lr: float = 3e-4
    """Adam learning rate."""
    max_grad_norm: float = 0.5
    """Clip the global gradient norm to this."""
    eval_every: int = 0
    """Epochs between evaluations in simulation (0: only at the end, if eval robots are given)."""
    eval_robots: tuple[str, ...] = ()
    """Training robots evaluated in simulation (deterministic, ``eval_episodes`` each)."""
    heldout_robots: tuple[str, ...] = ()
    """Held-out robots of unseen topology, evaluated zero-shot."""
    eval_episodes: int = 1
    """Episodes per robot in each simulated evaluation."""
    checkpoint_every: int = 10
    """Epochs between checkpoints (the last epoch is always saved)."""
    keep_checkpoints: int = 2
    """Checkpoints kept on disk (older ones are deleted; the last is always kept)."""
    init_from: str | None = None
    """A distillation run whose last student weights this run starts from, with a fresh optimizer (DAgger: the
    previous round's student); its student and architecture must be this run's."""
    chunks: int | None = None
    """Train on the first N chunks of the dataset's manifest only (DAgger: the rounds collected when this
    round started, so that a resumed round sees the same data); None: every chunk."""
    precision: str = "fp32"
    """fp32, or bf16: the student's forward pass and the KL under torch.autocast with bfloat16 (LeRobot's use_amp);
    the weights, their gradients, Adam's state and the checkpoints stay float32. On a 2-core CPU bf16 gave no clear
    speed-up (docs/results/precision_bf16.md)."""

    def __post_init__(self):
        for name in ("data", "init_from"):  # a library caller's Path: the config stores text
            if isinstance(getattr(self, name), Path):
                object.__setattr__(self, name, str(getattr(self, name)))
        object.__setattr__(self, "eval_robots", tuple(str(r) if isinstance(r, Path) else r for r in self.eval_robots))
        object.__setattr__(self, "heldout_robots",
                           tuple(str(r) if isinstance(r, Path) else r for r in self.heldout_robots))
        check_field_types(self)  # a string where a number belongs is named, not compared with '<='
        if self.precision not in PRECISIONS:
            raise ValueError(f"DistillConfig.precision: {self.precision!r} is not one of {', '.join(PRECISIONS)}")
        for f in ("epochs", "batch_size", "checkpoint_every", "eval_episodes"):
            if getattr(self, f) <= 0:
                raise ValueError(f"DistillConfig.{f} must be positive, got {getattr(self, f)}")
        if self.total_samples is not None and self.total_samples <= 0:
            raise ValueError(f"DistillConfig.total_samples must be positive, got {self.total_samples}")
        if self.chunks is not None and self.chunks <= 0:
            raise ValueError(f"DistillConfig.chunks must be positive or None, got {self.chunks}")
        if self.lr <= 0 or self.max_grad_norm <= 0 or self.eval_every < 0:
            raise ValueError("DistillConfig: lr and max_grad_norm must be > 0, eval_every >= 0")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def with_resolved_paths(self) -> DistillConfig:
        """This config with its paths (``data``, ``init_from``, ``eval_robots``, ``heldout_robots``) absolute, as a
        run stores them: a resume or a load from another folder reads the same files."""

        def resolved(p: str) -> str:
            return str(Path(p).expanduser().resolve())

        return dataclasses.replace(self, data=resolved(self.data),
                                   init_from=resolved(self.init_from) if self.init_from is not None else None,
                                   eval_robots=tuple(map(resolved, self.eval_robots)),
                                   heldout_robots=tuple(map(resolved, self.heldout_robots)))

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DistillConfig:
        return config_from_dict(cls, d)

    @classmethod
    def load(cls, path: str | Path) -> DistillConfig:
        try:
            d = json.loads(Path(path).read_text())
            d.pop("policy_config", None)
            d.pop("policy", None)
            d.pop("kind", None)  # which trainer wrote the run (hyperpolicy.runs.layout)
            return cls.from_dict(d)
        except (OSError, json.JSONDecodeError, TypeError, ValueError) as e:
            raise ValueError(f"{path}: invalid distillation config: {e}") from e


DISTILL_PRESETS: dict[str, dict[str, Any]] = {
    "thesis": {"epochs": 150, "batch_size": 5120},
    "cpu": {"epochs": 20, "batch_size": 1024},
}
