"""What every morphology-control policy shares: config base, Gaussian head, masked maths.

A policy is an actor network and a separate critic network of the same architecture. Both are
``LimbNetwork``s mapping an observation batch to per-limb outputs ``(B, L, k)``: the actor's k = J
joint slots give the action mean (flattened to ``(B, L*J)``), the critic's k = 1 gives per-limb values
averaged over real limbs. Actions are Gaussian with a fixed std (0.9) or a learnable one; log-probs
and entropies sum over valid actuator slots only.

Observation batch keys come from :mod:`hyperpolicy.keys`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from hyperpolicy.keys import (
    OBS_ACTION_MASK,
    OBS_CONTEXT,
    OBS_HEIGHTMAP,
    OBS_LIMB_MASK,
    OBS_PROPRIO,
)
from hyperpolicy.utils.config import config_from_dict

Batch = dict[str, torch.Tensor]


from_dict = config_from_dict  # policy configs are built like every other config


@dataclass(frozen=True)
class PolicyConfig:
    """Fields every policy has. Subclasses add architecture fields."""

    max_limbs: int = 12
    """L: padded number of limb tokens."""
    max_joints: int = 2
    """J: joint slots per limb; the action has L*J entries."""
    state_dim: int = 17
    """S: per-limb proprioceptive width."""
    context_dim: int = 35
    """C: per-limb morphology context width."""
    heightmap_dim: int = 0
    """Height-map samples (1410 for VT/obstacles), 0 when the task has none."""
    init_std: float = 0.9
    """Action std (fixed unless learn_std)."""
    learn_std: bool = False
    """Learn a state-independent log-std per action slot."""

    def __post_init__(self):
        for f in ("max_limbs", "max_joints", "state_dim", "context_dim"):
            if getattr(self, f) <= 0:
                raise ValueError(f"{type(self).__name__}.{f} must be positive, got {getattr(self, f)}")
        if self.heightmap_dim < 0 or self.init_std <= 0:
            raise ValueError(f"{type(self).__name__}: heightmap_dim must be >= 0 and init_std > 0")

    @property
    def action_dim(self) -> int:
        return self.max_limbs * self.max_joints

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def masked_mean(x: torch.Tensor, mask: torch.Tensor, dim: int = -1) -> torch.Tensor:
    mask = mask.to(x.dtype)
    return (x * mask).sum(dim) / mask.sum(dim).clamp_min(1.0)


def gaussian_log_prob(actions: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor,
                      mask: torch.Tensor) -> torch.Tensor:
    """Sum over valid slots of log N(a; mean, std). actions/mean/mask (B, A), log_std (A,) or (B, A)."""
    var = torch.exp(2 * log_std)
    lp = -((actions - mean) ** 2) / (2 * var) - log_std - 0.5 * math.log(2 * math.pi)
    return (lp * mask.to(lp.dtype)).sum(-1)


def gaussian_entropy(log_std: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    ent = (0.5 + 0.5 * math.log(2 * math.pi) + log_std).expand(mask.shape)
    return (ent * mask.to(ent.dtype)).sum(-1)


class LimbNetwork(nn.Module):
    """Maps an observation batch to per-limb outputs (B, L, out_dim)."""

    def forward(self, obs: Batch) -> torch.Tensor:  # pragma: no cover - interface
        raise NotImplementedError


class ActorCritic(nn.Module):
    """Separate actor and critic ``LimbNetwork``s plus the Gaussian action distribution."""

    def __init__(self, config: PolicyConfig, actor: LimbNetwork, critic: LimbNetwork):
        super().__init__()
        self.config = config
        self.actor, self.critic = actor, critic
        log_std = torch.full((config.action_dim,), math.log(config.init_std))
        if config.learn_std:
            self.log_std = nn.Parameter(log_std)
        else:
            self.register_buffer("log_std", log_std)

    def action_mean(self, obs: Batch) -> torch.Tensor:
        """(B, L*J) action means; padded slots are 0."""
        mean = self.actor(obs).flatten(1)  # (B, L, J) -> (B, L*J)
        return mean * obs[OBS_ACTION_MASK].to(mean.dtype)

    def value(self, obs: Batch) -> torch.Tensor:
        """(B,) value: per-limb critic outputs averaged over real limbs."""
        v = self.critic(obs)[..., 0]  # (B, L)
        return masked_mean(v, obs[OBS_LIMB_MASK])

    @torch.no_grad()
    def act(self, obs: Batch, deterministic: bool = False, generator: torch.Generator | None = None):
        """Sample actions. Returns (actions (B, A), log_prob (B,), value (B,))."""
        mean = self.action_mean(obs)
        mask = obs[OBS_ACTION_MASK]
        if deterministic:
            actions = mean
        else:
            noise = torch.randn(mean.shape, generator=generator, dtype=mean.dtype)
            actions = (mean + noise * self.log_std.exp()) * mask.to(mean.dtype)
        return actions, gaussian_log_prob(actions, mean, self.log_std, mask), self.value(obs)

    def evaluate(self, obs: Batch, actions: torch.Tensor):
        """Returns (log_prob (B,), entropy (B,), value (B,)) of ``actions`` under the current policy."""
        mean = self.action_mean(obs)
        mask = obs[OBS_ACTION_MASK]
        return (gaussian_log_prob(actions, mean, self.log_std, mask),
                gaussian_entropy(self.log_std, mask), self.value(obs))


def token_inputs(obs: Batch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """(tokens (B, L, S+C), key padding mask (B, L) True where padded, heightmap or None)."""
    tokens = torch.cat([obs[OBS_PROPRIO], obs[OBS_CONTEXT]], dim=-1)  # (B, L, S+C)
    pad = ~obs[OBS_LIMB_MASK].bool()
    return tokens, pad, obs.get(OBS_HEIGHTMAP)


def mlp(sizes: list[int], activation: type[nn.Module] = nn.ReLU, last_activation: bool = False) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2 or last_activation:
            layers.append(activation())
    return nn.Sequential(*layers)
