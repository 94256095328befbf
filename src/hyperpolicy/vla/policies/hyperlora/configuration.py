"""Configs of the LoRA-adapted VLAs: HyperLoRA and its baselines MT-LoRA and ST-LoRA.

Each adapts a pretrained monolithic VLA (``base``: a ``save_pretrained`` folder) that stays frozen. The
data and architecture fields of :class:`VLAConfig` are the base's: :meth:`LoRAAdaptConfig.preset` reads them
from the base's ``config.json`` (``make_config("hyperlora", "cpu", base=DIR)``), and the policy refuses a
config whose fields differ from its base's. Only :data:`ADAPTABLE_FIELDS` (augmentation, the action queue)
may differ.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from hyperpolicy.nn.lora import MLP_PATTERN, check_rank
from hyperpolicy.runs.errors import CheckpointError
from hyperpolicy.utils.io import sha256_file
from hyperpolicy.vla.policies.common import PRESET_NAMES, WEIGHTS_FILE, VLAConfig, read_pretrained_config

ADAPTABLE_FIELDS = ("n_action_steps", "aug_shift", "aug_crop_scale", "aug_brightness", "aug_contrast",
                    "aug_saturation", "freeze_vision", "vision_lr_scale")
"""``VLAConfig`` fields an adapted policy sets itself; every other ``VLAConfig`` field is its base's."""
BASE_TYPE = "monolithic"
"""The policy type a LoRA-adapted VLA wraps."""


def base_fields() -> tuple[str, ...]:
    """The ``VLAConfig`` fields that must equal the base's (data widths, encoders, action head)."""
    return tuple(f.name for f in fields(VLAConfig) if f.name not in ADAPTABLE_FIELDS)


def read_base(folder: str | Path) -> tuple[dict[str, Any], str]:
    """(config fields, sha256 of the weights) of the monolithic VLA saved in ``folder``; ``CheckpointError``
    naming the folder when it is missing, incomplete or another policy type."""
    folder = Path(folder)
    if not folder.is_dir():
        raise CheckpointError(f"base VLA folder {folder}: missing (the LoRA-adapted policy wraps the pretrained "
                              f"monolithic VLA saved there with save_pretrained)")
    kind, config = read_pretrained_config(folder)
    if kind != BASE_TYPE:
        raise CheckpointError(f"base VLA folder {folder}: a '{kind}' policy; LoRA adapts a '{BASE_TYPE}' VLA")
    digest = config.pop("model_sha256", None) or sha256_file(folder / WEIGHTS_FILE)
    return config, digest


@dataclass(frozen=True)
class LoRAAdaptConfig(VLAConfig):
    """A frozen pretrained monolithic VLA with LoRA adapters on its Transformer's linear layers."""

    base: str | None = None
    """Folder of the pretrained monolithic VLA (written by save_pretrained); frozen, not copied into checkpoints."""
    base_sha256: str | None = None
    """sha256 of the base's weights, recorded when the policy is made; a base folder that differs is refused."""
    rank: int = 4
    """R: LoRA rank of every adapted layer (thesis: 4)."""
    alpha: float | None = None
    """LoRA alpha: adapters are scaled by alpha / rank (PEFT's convention); None: alpha = rank (scale 1)."""
    lora_targets: str = MLP_PATTERN
    """Regex (fully matched, as PEFT's string target_modules) over the base Transformer's linear layers
    ``transformer.layers.{i}.{qkv,out,ff1,ff2}``; default: the two MLP layers of every block."""
    train_head: bool = True
    """Train the action head in full (the thesis); off: only the adapters (or the hypernetwork) learn."""

    def __post_init__(self) -> None:
        super().__post_init__()
        name = type(self).__name__
        check_rank(self.rank, f"{name}.rank")
        if self.alpha is not None and (not math.isfinite(self.alpha) or self.alpha <= 0):
            raise ValueError(f"{name}.alpha must be a positive finite number or None, got {self.alpha!r}")
        try:
            re.compile(self.lora_targets)
        except re.error as e:
            raise ValueError(f"{name}.lora_targets {self.lora_targets!r}: not a valid regular expression ({e})") from e

    @property
    def scale(self) -> float:
        """s = alpha / rank."""
        return (self.rank if self.alpha is None else self.alpha) / self.rank

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> LoRAAdaptConfig:
        """Preset ``name`` with ``overrides``; with ``base`` given, the data and architecture fields (and
        ``base_sha256``) come from the base's ``config.json`` unless overridden."""
        base = overrides.get("base")
        if base is not None:
            config, digest = read_base(base)
            inherited = {k: config[k] for k in base_fields() if k in config}
            overrides = {**inherited, "base_sha256": digest, **overrides, "base": str(Path(base).resolve())}
        return super().preset(name, **overrides)  # type: ignore[return-value]


@dataclass(frozen=True)
class HyperLoRAConfig(LoRAAdaptConfig):
    """HyperLoRA: a hypernetwork over the instruction generates every adapted layer's A and B (thesis ch. 9)."""

    hn_dim: int = 128
    """HN Transformer width (thesis 128)."""
    hn_layers: int = 2
    """HN Transformer layers (thesis 2)."""
    hn_heads: int = 4
    """HN attention heads (thesis 4)."""
    hn_mlp: int = 256
    """HN MLP width (thesis 256)."""
    normalize_context: bool = True
    """Divide each layer token by sqrt(hn_dim) before the output heads (as HyperVLA does)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        for f in ("hn_dim", "hn_layers", "hn_heads", "hn_mlp"):
            if getattr(self, f) <= 0:
                raise ValueError(f"HyperLoRAConfig.{f} must be positive, got {getattr(self, f)}")
        if self.hn_dim % self.hn_heads:
            raise ValueError(f"HyperLoRAConfig: hn_dim {self.hn_dim} not divisible by hn_heads {self.hn_heads}")

    @classmethod
    def presets(cls) -> dict[str, dict[str, Any]]:
        return {"thesis": {}, "cpu": {"hn_dim": 64, "hn_layers": 2, "hn_heads": 4, "hn_mlp": 128}}


@dataclass(frozen=True)
class MTLoRAConfig(LoRAAdaptConfig):
    """MT-LoRA: one static adapter shared by all tasks, its rank matched to HyperLoRA's trainable parameters
    (``matched_rank``; the thesis: 48 on Octo-Small)."""

    rank: int = 48
    """R: LoRA rank (thesis 48, matched to HyperLoRA's trainable parameters; ``matched_rank`` computes it)."""

    @classmethod
    def presets(cls) -> dict[str, dict[str, Any]]:
        # cpu: matched_rank for HyperLoRA's cpu HN (427k parameters) on the monolithic cpu base (4 x 128, MLP 512)
        # with MiniLM's 384-d tokens; thesis: 48 (matched_rank gives 50 for Octo-Small's sizes with MiniLM)
        return {"thesis": {}, "cpu": {"rank": 83}}


@dataclass(frozen=True)
class STLoRAConfig(LoRAAdaptConfig):
    """ST-LoRA: one static adapter per task (its adapter memory grows with the number of tasks)."""

    tasks: tuple[str, ...] = ()
    """The tasks' canonical instructions, one adapter each in this order (a batch's ``task``, else its
    ``instruction``, picks the adapter); ``vla train`` takes the dataset's tasks when not given."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if len(set(self.tasks)) != len(self.tasks):
            raise ValueError(f"STLoRAConfig.tasks: duplicate tasks in {list(self.tasks)}")
        if any(not isinstance(t, str) or not t.strip() for t in self.tasks):
            raise ValueError(f"STLoRAConfig.tasks: every task must be a non-empty string, got {list(self.tasks)}")

    @classmethod
    def presets(cls) -> dict[str, dict[str, Any]]:
        return {"thesis": {}, "cpu": {}}


for _cls in (HyperLoRAConfig, MTLoRAConfig, STLoRAConfig):
    assert set(_cls.presets()) == set(PRESET_NAMES)
