"""Morphology-control policies behind a registry (one folder per policy).

>>> cfg = make_policy_config("modumorph", preset="cpu", fa=True, hn=False)
>>> policy = build_policy("modumorph", cfg)

Each policy family owns its traits, next to its config (``PolicyConfig`` classmethods):

- ``presets()``: the model sizes ``thesis`` (Transformers d 128, 5 layers, 2 heads, feed-forward
  1024; MLP 3 x 256) and ``cpu`` (d 64, 3 layers, 2 heads, feed-forward 256; MLP 3 x 256), fitted
  to a 2-core machine; HyperDistill has one size.
- ``ppo_overrides(preset)``: PPO fields the family sets on top of a PPO preset (the MLPs: no KL early
  stopping; the single-robot MLP's ``cpu``: constant learning rate, no value clipping).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from hyperpolicy.policies.base import PRESET_NAMES, ActorCritic, PolicyConfig, from_dict, policy_cost
from hyperpolicy.policies.hyperdistill import HyperDistillConfig, build_hyperdistill
from hyperpolicy.policies.metamorph import MetaMorphConfig, MetaMorphStarConfig, build_metamorph
from hyperpolicy.policies.mlp import MLPConfig, MultiRobotMLPConfig, build_mlp
from hyperpolicy.policies.modumorph import ModuMorphConfig, build_modumorph


@dataclass(frozen=True)
class PolicyEntry:
    config_cls: type[PolicyConfig]
    build: Callable[[Any], ActorCritic]
    description: str


POLICIES: dict[str, PolicyEntry] = {
    "mlp": PolicyEntry(MLPConfig, build_mlp, "single-robot MLP (SR baselines)"),
    "multi_robot_mlp": PolicyEntry(MultiRobotMLPConfig, build_mlp, "MLP over zero-padded limbs + context"),
    "metamorph": PolicyEntry(MetaMorphConfig, build_metamorph, "Transformer over limbs, PE + dropout"),
    "metamorph_star": PolicyEntry(MetaMorphStarConfig, build_metamorph, "MetaMorph without PE and dropout"),
    "modumorph": PolicyEntry(ModuMorphConfig, build_modumorph, "MetaMorph* + HN embeddings/decoders + FA"),
    "hyperdistill": PolicyEntry(HyperDistillConfig, build_hyperdistill, "HN generating a base MLP per robot"),
}

PRESETS = PRESET_NAMES


def _entry(name: str) -> PolicyEntry:
    if name not in POLICIES:
        raise ValueError(f"unknown policy '{name}'; registered: {sorted(POLICIES)}")
    return POLICIES[name]


def make_policy_config(name: str, preset: str = "cpu", **overrides) -> PolicyConfig:
    """Config of policy ``name``: its family's ``preset`` size, then ``overrides``."""
    cls = _entry(name).config_cls
    presets = cls.presets()
    if preset not in presets:
        raise ValueError(f"unknown preset '{preset}'; available: {sorted(presets)}")
    return from_dict(cls, {**presets[preset], **overrides})


def ppo_overrides(name: str, preset: str = "cpu") -> dict[str, Any]:
    """PPO config fields that policy ``name``'s family sets on top of PPO preset ``preset``
    (``PolicyConfig.ppo_overrides``)."""
    if preset not in PRESET_NAMES:
        raise ValueError(f"unknown preset '{preset}'; available: {list(PRESET_NAMES)}")
    return _entry(name).config_cls.ppo_overrides(preset)


def build_policy(name: str, config: PolicyConfig) -> ActorCritic:
    _entry(name)
    if type(config) is not POLICIES[name].config_cls:
        raise TypeError(f"policy '{name}' takes {POLICIES[name].config_cls.__name__}, got {type(config).__name__}")
    return POLICIES[name].build(config)


__all__ = ["POLICIES", "PRESETS", "ActorCritic", "PolicyConfig", "build_policy", "make_policy_config", "policy_cost",
           "ppo_overrides"]
