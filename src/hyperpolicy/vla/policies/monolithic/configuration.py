"""The monolithic VLA's config: an Octo-style Transformer run at every step."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from hyperpolicy.vla.policies.common import PRESET_NAMES, VLAConfig


@dataclass(frozen=True)
class MonolithicConfig(VLAConfig):
    """Octo-style: one Transformer over [instruction tokens, image tokens, proprio token, readout token]
    at every control step; an MSE (or diffusion) head on the readout. ``thesis`` preset: Octo-Small's sizes."""

    d_model: int = 384
    """Transformer width (Octo-Small 384)."""
    layers: int = 12
    """Transformer layers (Octo-Small 12)."""
    heads: int = 6
    """Attention heads (Octo-Small 6)."""
    mlp: int = 1536
    """MLP width (Octo-Small 1536)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        for f in ("d_model", "layers", "heads", "mlp"):
            if getattr(self, f) <= 0:
                raise ValueError(f"MonolithicConfig.{f} must be positive, got {getattr(self, f)}")
        if self.d_model % self.heads:
            raise ValueError(f"MonolithicConfig: d_model {self.d_model} not divisible by heads {self.heads}")

    @classmethod
    def presets(cls) -> dict[str, dict[str, Any]]:
        # cpu: Octo-Small scaled by 1/3 in width and depth (384 -> 128, 12 -> 4 layers), MLP ratio 4 kept
        return {"thesis": {}, "cpu": {"d_model": 128, "layers": 4, "heads": 4, "mlp": 512}}


assert set(MonolithicConfig.presets()) == set(PRESET_NAMES)
