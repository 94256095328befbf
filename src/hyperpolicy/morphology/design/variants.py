"""Kinematics and dynamics variants for zero-shot tests (thesis 6.5.2).

``make_variants(morph, param, n=4, rng)`` returns ``n`` copies of a robot in which one parameter is
re-drawn on every limb (torso excluded), independently per limb and per joint, with mirrored pairs
kept equal. Nothing else changes, except what the parameter physically implies (masses follow density
and length; children and the torso height follow limb length).

============ ======== ======================================================================================
param        kind     what it changes
============ ======== ======================================================================================
joint_range  kinematic the hinge limits (one of the 13 UNIMAL range pairs per joint): reachable poses
limb_length  kinematic the length h of each limb (0.2/0.3/0.4): segment lengths, child sites, masses
gear         dynamic  motor gear (150-300) per joint: torque = gear x action, i.e. actuator strength
density      dynamic  limb density (500-1000) per limb: limb masses and inertias
damping      dynamic  joint damping (uniform in ``VariantConfig.damping_range``): viscous joint friction
armature     dynamic  joint armature (uniform in ``VariantConfig.armature_range``): rotor inertia added
                      to each joint, which slows and stabilises joint accelerations
============ ======== ======================================================================================

Variants are named ``{robot}-{param}-{k}``. A ``limb_length`` variant whose limbs would intersect is
re-drawn (``attempts`` times), as is a variant that happens to equal the original robot.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from hyperpolicy.morphology.design.edit import finalize, pair_names, read_design
from hyperpolicy.morphology.design.geometry import lowest_point, symmetric_groups
from hyperpolicy.morphology.design.mutations import DesignError, apply_designs, check_design_space, problems
from hyperpolicy.morphology.design.space import VariantConfig
from hyperpolicy.morphology.tree import Joint, Limb, Morphology

PARAMS: tuple[str, ...] = ("joint_range", "gear", "density", "limb_length", "damping", "armature")


def _joint_value(param: str, rng: np.random.Generator, cfg: VariantConfig) -> dict:
    """New field values of one joint for ``param``."""
    if param == "joint_range":
        lo, hi = cfg.design.joint_ranges_deg[int(rng.integers(len(cfg.design.joint_ranges_deg)))]
        return {"range": (math.radians(lo), math.radians(hi))}
    if param == "gear":
        return {"gear": float(cfg.design.gears[int(rng.integers(len(cfg.design.gears)))])}
    lo, hi = cfg.damping_range if param == "damping" else cfg.armature_range
    return {param: round(float(rng.uniform(lo, hi)), cfg.decimals)}


def _one_variant(morph: Morphology, param: str, rng: np.random.Generator, cfg: VariantConfig) -> Morphology:
    groups = symmetric_groups(morph)
    pairs = pair_names(morph)
    if param == "limb_length":
        designs = {}
        for g in groups:
            h = float(cfg.design.limb_lengths[int(rng.integers(len(cfg.design.limb_lengths)))])
            for i in g:
                designs[i] = replace(read_design(morph.limbs[i]), length=h)
        return finalize(apply_designs(morph, designs), pairs, lowest=lowest_point(morph))
    limbs: list[Limb] = list(morph.limbs)
    for g in groups:
        if param == "density":
            value = float(cfg.design.limb_densities[int(rng.integers(len(cfg.design.limb_densities)))])
            for i in g:
                limbs[i] = replace(limbs[i], geoms=tuple(replace(x, density=value) for x in limbs[i].geoms))
            continue
        # per joint slot: draw once for the group's first limb, copy to its mirror partner
        slots = [_joint_value(param, rng, cfg) for _ in morph.limbs[g[0]].joints]
        for i in g:
            joints: list[Joint] = [replace(j, **slots[k]) for k, j in enumerate(limbs[i].joints)]
            limbs[i] = replace(limbs[i], joints=tuple(joints))
    out = morph.replace(limbs=tuple(limbs))
    return finalize(out, pairs) if param == "density" else out.replace(metadata=dict(morph.metadata))


def make_variants(morph: Morphology, param: str, n: int = 4, rng: np.random.Generator | None = None,
                  config: VariantConfig | None = None) -> list[Morphology]:
    """``n`` variants of ``morph`` with ``param`` re-drawn on all limbs (see the module table)."""
    if param not in PARAMS:
        raise ValueError(f"unknown variant parameter '{param}'; choose from {', '.join(PARAMS)}")
    cfg = config or VariantConfig()
    rng = rng if rng is not None else np.random.default_rng(0)
    check_design_space(morph)
    out = []
    for k in range(n):
        for _ in range(cfg.design.attempts):
            v = _one_variant(morph, param, rng, cfg)
            if v == morph:  # drew the original values everywhere
                continue
            if param == "limb_length" and problems(v, cfg.design, max_bodies=max(cfg.design.max_tokens,
                                                                               morph.num_limbs)):
                continue
            break
        else:
            raise DesignError(f"{morph.name}: no valid '{param}' variant in {cfg.design.attempts} draws")
        v = v.replace(name=f"{morph.name}-{param}-{k}")
        out.append(v)
    return out
