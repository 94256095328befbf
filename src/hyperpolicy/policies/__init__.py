"""Morphology-control policies behind a registry (one folder per policy).

>>> cfg = make_policy_config("modumorph", preset="cpu", fa=True, hn=False)
>>> policy = build_policy("modumorph", cfg)

Presets: ``thesis`` (d 128, 5 layers, 2 heads, feed-forward 1024; MLP 3 x 256) and ``cpu`` (d 64,
3 layers, 2 heads, feed-forward 256; MLP 3 x 256), fitted to a 2-core machine.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from hyperpolicy.policies.base import ActorCritic, PolicyConfig, from_dict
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

TRANSFORMER_PRESETS = {
    "thesis": {"d_model": 128, "n_layers": 5, "n_heads": 2, "d_ff": 1024},
    "cpu": {"d_model": 64, "n_layers": 3, "n_heads": 2, "d_ff": 256},
}
MLP_PRESETS = {"thesis": {"hidden": (256, 256, 256)}, "cpu": {"hidden": (256, 256, 256)}}
PRESETS = tuple(TRANSFORMER_PRESETS)


def make_policy_config(name: str, preset: str = "cpu", **overrides) -> PolicyConfig:
    if name not in POLICIES:
        raise ValueError(f"unknown policy '{name}'; registered: {sorted(POLICIES)}")
    if preset not in TRANSFORMER_PRESETS:
        raise ValueError(f"unknown preset '{preset}'; available: {sorted(TRANSFORMER_PRESETS)}")
    entry = POLICIES[name]
    if issubclass(entry.config_cls, MLPConfig):
        base = MLP_PRESETS[preset]
    elif issubclass(entry.config_cls, HyperDistillConfig):
        base = {}  # one size: the thesis student (base MLP 2 x 256) is already CPU-sized
    else:
        base = TRANSFORMER_PRESETS[preset]
    return from_dict(entry.config_cls, {**base, **overrides})


def build_policy(name: str, config: PolicyConfig) -> ActorCritic:
    if name not in POLICIES:
        raise ValueError(f"unknown policy '{name}'; registered: {sorted(POLICIES)}")
    if type(config) is not POLICIES[name].config_cls:
        raise TypeError(f"policy '{name}' takes {POLICIES[name].config_cls.__name__}, got {type(config).__name__}")
    return POLICIES[name].build(config)


__all__ = ["POLICIES", "PRESETS", "ActorCritic", "PolicyConfig", "build_policy", "make_policy_config"]
