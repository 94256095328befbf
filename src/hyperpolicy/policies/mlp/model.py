"""Single-robot and multi-robot MLP policies."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from hyperpolicy.keys import OBS_CONTEXT, OBS_HEIGHTMAP, OBS_LIMB_MASK, OBS_PROPRIO
from hyperpolicy.nn.flops import mlp_flops
from hyperpolicy.policies.base import ActorCritic, Batch, LimbNetwork, PolicyConfig, mlp


@dataclass(frozen=True)
class MLPConfig(PolicyConfig):
    """Single-robot MLP: the robot's padded per-limb state, flattened. Context is constant for one
    robot, so it is left out."""

    hidden: tuple[int, ...] = (256, 256, 256)
    """Hidden widths (thesis: 3 x 256)."""
    use_context: bool = False
    """Concatenate each limb's context to its state (the multi-robot MLP)."""

    @classmethod
    def presets(cls) -> dict[str, dict[str, Any]]:
        return {"thesis": {"hidden": (256, 256, 256)}, "cpu": {"hidden": (256, 256, 256)}}

    @classmethod
    def ppo_overrides(cls) -> dict[str, Any]:
        return {"target_kl": None}  # KL early stopping belongs to MetaMorph*/ModuMorph (thesis ch. 6), not the MLPs

    def __post_init__(self):
        super().__post_init__()
        if not self.hidden or min(self.hidden) <= 0:
            raise ValueError(f"{type(self).__name__}.hidden must list positive widths, got {self.hidden}")
        object.__setattr__(self, "hidden", tuple(self.hidden))


@dataclass(frozen=True)
class MultiRobotMLPConfig(MLPConfig):
    """Multi-robot MLP: limbs zero-padded to L, context concatenated to each limb's input."""

    use_context: bool = True


class MLPLimbNet(LimbNetwork):
    def __init__(self, cfg: MLPConfig, out_dim: int):
        super().__init__()
        self.cfg, self.out_dim = cfg, out_dim
        per_limb = cfg.state_dim + (cfg.context_dim if cfg.use_context else 0)
        self.sizes = [cfg.max_limbs * per_limb + cfg.heightmap_dim, *cfg.hidden, cfg.max_limbs * out_dim]
        self.net = mlp(self.sizes)

    def analytic_flops(self) -> int:
        """The MLP over the flattened padded limbs (+ height map)."""
        return mlp_flops(self.sizes)

    def forward(self, obs: Batch) -> torch.Tensor:
        x = obs[OBS_PROPRIO]  # (B, L, S)
        B, L, _ = x.shape
        if self.cfg.use_context:
            x = torch.cat([x, obs[OBS_CONTEXT]], dim=-1)  # (B, L, S+C)
        x = x * obs[OBS_LIMB_MASK][..., None].to(x.dtype)  # zero the padded limbs
        parts = [x.reshape(B, -1)]
        if self.cfg.heightmap_dim:
            parts.append(obs[OBS_HEIGHTMAP])
        return self.net(torch.cat(parts, dim=-1)).view(B, L, self.out_dim)  # (B, L, out)


def build_mlp(cfg: MLPConfig) -> ActorCritic:
    return ActorCritic(cfg, MLPLimbNet(cfg, cfg.max_joints), MLPLimbNet(cfg, 1))
