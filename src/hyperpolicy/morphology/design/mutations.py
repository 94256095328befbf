"""The seven UNIMAL mutation operators and :func:`mutate`.

Every operator has the signature ``op(morph, rng, config) -> Morphology | None``: it returns a new,
valid robot (compiles, no self-intersection, centre of mass on the sagittal plane, within
``config.max_tokens`` bodies and ``config.max_motors`` motors) with symmetric pairs changed together,
or ``None`` when no valid proposal was found in ``config.attempts`` tries (or the operator does not
apply, e.g. ``delete_limb`` on a robot with two limbs). Operators work on generated robots and on the
real UNIMAL robots loaded with ``from_mjcf`` (pairs from ``metadata['symmetric_limbs']`` or inferred
from mirror geometry).

========== ==========================================================================================
operator   change
========== ==========================================================================================
grow_limb  add a limb (or a mirrored pair) at a free growth site: torso centre, or mid/btm of a limb
delete_limb remove a leaf group (a leaf limb or a pair of mirrored leaves); only with > 2 limbs
limb_params new length h or radius r of one symmetric group (children move with the sites)
joint_angle new range (one of 13 pairs) for one joint of a symmetric group
dof        new joint-axis choice (x, y or both) of a symmetric group
gear       new gear of one joint of a symmetric group
density    new limb density (all limbs, one value per robot) or new torso density
========== ==========================================================================================
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from hyperpolicy.morphology.design.edit import (
    JointDesign,
    LimbDesign,
    attach_offset,
    canonical_order,
    finalize,
    make_limb,
    mirror_design,
    next_limb_id,
    pair_names,
    read_design,
    site_of_child,
    site_points,
)
from hyperpolicy.morphology.design.geometry import (
    SITE_TOL,
    attachment_point,
    com_lateral_offset,
    limb_direction,
    lowest_point,
    partner_map,
    self_intersections,
    symmetric_groups,
)
from hyperpolicy.morphology.design.space import DesignConfig, direction, mirror, snap
from hyperpolicy.morphology.tree import Limb, Morphology, MorphologyError

Operator = Callable[[Morphology, np.random.Generator, DesignConfig], "Morphology | None"]


class DesignError(ValueError):
    """The design space could not produce a requested robot (all attempts failed)."""


# ---------------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------------
def _choice(rng: np.random.Generator, seq):
    return seq[int(rng.integers(len(seq)))]


def check_design_space(morph: Morphology) -> None:
    """Raise :class:`MorphologyError` unless ``morph`` is a UNIMAL-like robot the operators can edit."""
    source = morph.metadata.get("source", morph.name)
    if morph.torso.geom.type != "sphere":
        raise MorphologyError(source, "design-space robots have a spherical torso", body=morph.torso.name)
    for limb in morph.limbs[1:]:
        if not np.allclose(limb.quat, (1.0, 0.0, 0.0, 0.0), atol=1e-9):
            raise MorphologyError(source, "design-space limbs have identity body orientations", body=limb.name)
        limb_direction(limb)  # raises for non-capsule limbs


def problems(morph: Morphology, config: DesignConfig, max_bodies: int | None = None) -> list[str]:
    """Why ``morph`` is not a valid design-space robot (empty when valid)."""
    out = []
    max_bodies = config.max_tokens if max_bodies is None else max_bodies
    if morph.num_limbs > max_bodies:
        out.append(f"{morph.num_limbs} bodies exceed the limit of {max_bodies}")
    if morph.num_actuators > config.max_motors:
        out.append(f"{morph.num_actuators} motors exceed the limit of {config.max_motors}")
    if any(not limb.joints for limb in morph.limbs[1:]):
        out.append("a limb has no joint")
    if morph.num_actuators == 0:
        out.append("no motors")
    hits = self_intersections(morph, config.overlap_tol)
    if hits:
        out.append("self-intersection: " + ", ".join(f"{a}/{b} ({gap:+.3f} m)" for a, b, gap in hits[:4]))
    for i in range(1, morph.num_limbs):  # a child must not fold back onto its parent limb
        p = morph.limbs[i].parent
        if p > 0 and float(limb_direction(morph.limbs[i])[0] @ limb_direction(morph.limbs[p])[0]) < -0.75:
            out.append(f"{morph.limbs[i].name} folds back onto its parent")
    off = com_lateral_offset(morph)
    if abs(off) > config.com_tol:
        out.append(f"centre of mass is {off:+.2e} m off the sagittal plane")
    return out


def _valid(morph: Morphology, config: DesignConfig, max_bodies: int | None = None) -> bool:
    return not problems(morph, config, max_bodies)


def _random_joints(rng: np.random.Generator, config: DesignConfig, axes: str,
                   keep: tuple[JointDesign, ...] = ()) -> tuple[JointDesign, ...]:
    """Joints for the axis choice ``axes``: existing ones are kept, new ones drawn from the space."""
    kept = {j.axis: j for j in keep}
    template = keep[0] if keep else None
    out = []
    for a in axes:
        if a in kept:
            out.append(kept[a])
            continue
        lo, hi = _choice(rng, config.joint_ranges_deg)
        jd = JointDesign(axis=a, range_deg=(float(lo), float(hi)), gear=float(_choice(rng, config.gears)))
        if template is not None:
            jd = replace(jd, damping=template.damping, stiffness=template.stiffness, armature=template.armature)
        out.append(jd)
    return tuple(out)


def limb_density(morph: Morphology) -> float | None:
    return morph.limbs[1].geom.density if morph.num_limbs > 1 else None


def apply_designs(morph: Morphology, designs: dict[int, LimbDesign]) -> Morphology:
    """Rebuild limbs ``designs`` keys with new designs, keeping their attachment sites; direct children
    follow their growth site (mid/btm) on the rebuilt limb. Returns an un-finalized morphology."""
    limbs = list(morph.limbs)
    for i, design in designs.items():
        old = morph.limbs[i]
        site = attachment_point(morph, i)
        new = make_limb(old.name, old.parent, site, design, attach_offset(morph, old.parent, design.radius))
        # keep joint names/actuators of the source (real robots) and passive dynamics from the design
        limbs[i] = new
        sites = site_points(new)
        for c in morph.children(i):
            child = morph.limbs[c]
            cd, _, _ = limb_direction(child)
            where = site_of_child(morph, c)
            pos = snap(sites[where] + child.geom.size[0] * cd)
            limbs[c] = replace(limbs[c], pos=tuple(float(x) for x in pos))
    return morph.replace(limbs=tuple(limbs))


# ---------------------------------------------------------------------------------------------------
# operators
# ---------------------------------------------------------------------------------------------------
def _occupied(morph: Morphology, parent: int, site: np.ndarray) -> bool:
    return any(float(np.linalg.norm(attachment_point(morph, c) - site)) < SITE_TOL for c in morph.children(parent))


def propose_growth(morph: Morphology, rng: np.random.Generator, config: DesignConfig,
                   max_limbs: int, limb_design_density: float | None = None) -> Morphology | None:
    """One random growth proposal (a limb, or a mirrored pair), or None if it is invalid.

    ``max_limbs`` counts limbs without the torso. The result is finalized and validated.
    """
    groups = symmetric_groups(morph)
    partner = partner_map(groups)
    if morph.num_limbs == 1 or rng.random() < config.torso_site_prob:
        parent, site_name = 0, "center"
    else:
        parent = int(rng.integers(1, morph.num_limbs))
        site_name = "mid" if rng.random() < config.mid_site_prob else "btm"
    site = site_points(morph.limbs[parent])[site_name]
    if parent > 0 and _occupied(morph, parent, site):
        return None
    d = direction(_choice(rng, config.thetas_deg), _choice(rng, config.phis_deg))
    density = limb_design_density if limb_design_density is not None else limb_density(morph)
    if density is None:
        density = float(_choice(rng, config.limb_densities))
    design = LimbDesign(direction=tuple(float(x) for x in d), length=float(_choice(rng, config.limb_lengths)),
                        radius=config.limb_radius, density=density,
                        joints=_random_joints(rng, config, _choice(rng, config.dof_choices)))
    q = partner[parent]
    single = q == parent and abs(d[1]) < 1e-9
    n_new = 1 if single else 2
    if morph.num_limbs - 1 + n_new > max_limbs:
        return None
    if morph.num_actuators + n_new * len(design.joints) > config.max_motors:
        return None
    new_id = next_limb_id(morph)
    limbs = list(morph.limbs)
    name_a = f"limb/{new_id}"
    limbs.append(make_limb(name_a, parent, site, design, attach_offset(morph, parent, design.radius)))
    pairs = pair_names(morph)
    if not single:
        name_b = f"limb/{new_id + 1}"
        limbs.append(make_limb(name_b, q, mirror(site), mirror_design(design),
                               attach_offset(morph, q, design.radius)))
        pairs.append((name_a, name_b))
    grown = finalize(morph.replace(limbs=canonical_order(limbs)), pairs, lowest=lowest_point(morph))
    return grown if _valid(grown, config, max_limbs + 1) else None


def grow_limb(morph: Morphology, rng: np.random.Generator, config: DesignConfig) -> Morphology | None:
    """Add a limb or a mirrored pair (within ``config.max_tokens`` bodies and ``max_motors``)."""
    check_design_space(morph)
    for _ in range(config.attempts):
        out = propose_growth(morph, rng, config, config.max_tokens - 1)
        if out is not None:
            return out
    return None


def delete_limb(morph: Morphology, rng: np.random.Generator, config: DesignConfig) -> Morphology | None:
    """Remove a leaf group; only for robots with more than two limbs (torso excluded)."""
    check_design_space(morph)
    if morph.num_limbs - 1 <= 2:
        return None
    groups = [g for g in symmetric_groups(morph) if all(not morph.children(i) for i in g)]
    if not groups:
        return None
    gone = set(_choice(rng, groups))
    keep = [i for i in range(morph.num_limbs) if i not in gone]
    index = {old: new for new, old in enumerate(keep)}
    limbs = tuple(replace(morph.limbs[i], parent=-1 if i == 0 else index[morph.limbs[i].parent]) for i in keep)
    names = {morph.limbs[i].name for i in gone}
    pairs = [p for p in pair_names(morph) if p[0] not in names]
    out = finalize(morph.replace(limbs=limbs), pairs, lowest=lowest_point(morph))
    return out if _valid(out, config) else None


def _edit_groups(morph: Morphology, rng: np.random.Generator, config: DesignConfig,
                 propose: Callable[[LimbDesign], LimbDesign | None], geometry: bool) -> Morphology | None:
    """Shared loop: pick a symmetric group, propose a new design for its first member, apply it (mirrored)
    to all members, validate; retry up to ``config.attempts`` times."""
    check_design_space(morph)
    groups = symmetric_groups(morph)
    if not groups:
        return None
    pairs = pair_names(morph)
    for _ in range(config.attempts):
        g = _choice(rng, groups)
        base = read_design(morph.limbs[g[0]])
        new = propose(base)
        if new is None:
            continue
        designs = {g[0]: new}
        if len(g) == 2:
            other = read_design(morph.limbs[g[1]])
            designs[g[1]] = replace(mirror_design(new), direction=other.direction)
        if geometry:
            edited = apply_designs(morph, designs)
        else:
            edited = morph.replace(limbs=tuple(
                _with_design(limb, designs[i]) if i in designs else limb for i, limb in enumerate(morph.limbs)))
        out = finalize(edited, pairs, lowest=lowest_point(morph) if geometry else None)
        if _valid(out, config):
            return out
    return None


def _with_design(limb: Limb, design: LimbDesign) -> Limb:
    """Replace the joints (ranges, gears, axes choice) and density of a limb, keeping its geometry."""
    d, _, _ = limb_direction(limb)
    rebuilt = make_limb(limb.name, limb.parent, (0.0, 0.0, 0.0), replace(design, direction=tuple(d)), 0.0)
    old = {j.name: j for j in limb.joints}
    joints = []
    for j in rebuilt.joints:
        if j.name in old:  # keep the source's axis/pos exactly, change only the design values
            j = replace(old[j.name], range=j.range, gear=j.gear, damping=j.damping, stiffness=j.stiffness,
                        armature=j.armature)
        elif limb.joints:
            j = replace(j, pos=limb.joints[0].pos)
        joints.append(j)
    geoms = (replace(limb.geom, density=design.density), *limb.geoms[1:])
    return replace(limb, joints=tuple(joints), geoms=geoms)


def limb_params(morph: Morphology, rng: np.random.Generator, config: DesignConfig) -> Morphology | None:
    """New length h (from ``limb_lengths``) or radius (from ``limb_radii``) of a symmetric group."""

    def propose(d: LimbDesign) -> LimbDesign | None:
        if rng.random() < 0.5:
            options = [h for h in config.limb_lengths if not math.isclose(h, d.length, abs_tol=0.011)]
            return replace(d, length=float(_choice(rng, options))) if options else None
        options = [r for r in config.limb_radii if not math.isclose(r, d.radius, abs_tol=1e-6)]
        return replace(d, radius=float(_choice(rng, options))) if options else None

    return _edit_groups(morph, rng, config, propose, geometry=True)


def _pick_joint(rng: np.random.Generator, d: LimbDesign) -> int | None:
    return int(rng.integers(len(d.joints))) if d.joints else None


def joint_angle(morph: Morphology, rng: np.random.Generator, config: DesignConfig) -> Morphology | None:
    """New range (one of the 13 pairs) for one joint of a symmetric group."""

    def propose(d: LimbDesign) -> LimbDesign | None:
        k = _pick_joint(rng, d)
        if k is None:
            return None
        options = [r for r in config.joint_ranges_deg
                   if not np.allclose(r, d.joints[k].range_deg, atol=0.5)]
        lo, hi = _choice(rng, options)
        joints = list(d.joints)
        joints[k] = replace(joints[k], range_deg=(float(lo), float(hi)))
        return replace(d, joints=tuple(joints))

    return _edit_groups(morph, rng, config, propose, geometry=False)


def gear(morph: Morphology, rng: np.random.Generator, config: DesignConfig) -> Morphology | None:
    """New gear for one joint of a symmetric group."""

    def propose(d: LimbDesign) -> LimbDesign | None:
        k = _pick_joint(rng, d)
        if k is None:
            return None
        options = [g for g in config.gears if not math.isclose(g, d.joints[k].gear)]
        if not options:
            return None
        joints = list(d.joints)
        joints[k] = replace(joints[k], gear=float(_choice(rng, options)))
        return replace(d, joints=tuple(joints))

    return _edit_groups(morph, rng, config, propose, geometry=False)


def dof(morph: Morphology, rng: np.random.Generator, config: DesignConfig) -> Morphology | None:
    """New joint-axis choice (x, y or both) for a symmetric group; kept axes keep range and gear."""

    def propose(d: LimbDesign) -> LimbDesign | None:
        options = [c for c in config.dof_choices if c != d.dof]
        if not options:
            return None
        return replace(d, joints=_random_joints(rng, config, _choice(rng, options), keep=d.joints))

    return _edit_groups(morph, rng, config, propose, geometry=False)


def density(morph: Morphology, rng: np.random.Generator, config: DesignConfig) -> Morphology | None:
    """New limb density (all limbs: UNIMAL has one per robot) or, half of the time, new torso density."""
    check_design_space(morph)
    torso = morph.num_limbs == 1 or rng.random() < 0.5
    current = morph.torso.geom.density if torso else morph.limbs[1].geom.density
    values = config.torso_densities if torso else config.limb_densities
    options = [v for v in values if not math.isclose(v, current)]
    if not options:
        return None
    value = float(_choice(rng, options))
    targets = [0] if torso else list(range(1, morph.num_limbs))
    limbs = list(morph.limbs)
    for i in targets:
        limbs[i] = replace(limbs[i], geoms=tuple(replace(g, density=value) for g in limbs[i].geoms))
    out = finalize(morph.replace(limbs=tuple(limbs)), pair_names(morph))
    return out if _valid(out, config) else None


OPERATORS: dict[str, Operator] = {
    "grow_limb": grow_limb,
    "delete_limb": delete_limb,
    "limb_params": limb_params,
    "joint_angle": joint_angle,
    "dof": dof,
    "gear": gear,
    "density": density,
}


def mutate(morph: Morphology, k: int, rng: np.random.Generator, config: DesignConfig | None = None,
           operators: tuple[str, ...] | None = None) -> tuple[Morphology, list[str]]:
    """Apply ``k`` (1-3) random operators in sequence; returns (mutant, names of the applied operators).

    An operator that does not apply (returns None) is replaced by another random one; raises
    :class:`DesignError` if ``k`` operators could not be applied in ``config.attempts`` draws.
    """
    config = config or DesignConfig()
    if not 1 <= k <= 3:
        raise ValueError(f"mutate: k must be 1, 2 or 3, got {k}")
    names = list(operators or OPERATORS)
    unknown = [n for n in names if n not in OPERATORS]
    if unknown:
        raise ValueError(f"mutate: unknown operator(s) {unknown}; choose from {list(OPERATORS)}")
    applied: list[str] = []
    for _ in range(config.attempts):
        if len(applied) == k:
            break
        name = _choice(rng, names)
        out = OPERATORS[name](morph, rng, config)
        if out is not None:
            morph, applied = out, [*applied, name]
    if len(applied) < k:
        raise DesignError(f"{morph.name}: could only apply {len(applied)} of {k} mutations "
                          f"({applied}) in {config.attempts} draws")
    return morph, applied


def make_mutants(robots: list[Morphology], k: int, seed: int, config: DesignConfig | None = None,
                 suffix: str = "mut", mutations: tuple[int, int] = (1, 3)) -> tuple[list[Morphology], dict, int]:
    """``k`` distinct mutants of every robot, each made by ``mutations[0]``..``mutations[1]`` random operators
    and named ``<robot>-<suffix><i>``. Returns (mutants, {name: {parent, mutations}}, number not made)."""
    from hyperpolicy.morphology.design.robotset import morphology_hash

    config = config or DesignConfig()
    mutants, ops_log, skipped = [], {}, 0
    seen = {morphology_hash(r) for r in robots}
    for i, robot in enumerate(robots):
        rng = np.random.default_rng([seed, i])
        made = 0
        for _ in range(k * 5):  # a few spare draws for duplicates and failures
            if made == k:
                break
            try:
                mutant, ops = mutate(robot, int(rng.integers(mutations[0], mutations[1] + 1)), rng, config)
            except DesignError:
                continue
            if mutant.num_limbs > config.max_tokens or mutant.num_actuators > config.max_motors:
                continue  # the operators respect the limits; kept as the reference's explicit filter
            h = morphology_hash(mutant)
            if h in seen:
                continue
            seen.add(h)
            name = f"{robot.name}-{suffix}{made}"
            mutants.append(mutant.replace(name=name))
            ops_log[name] = {"parent": robot.name, "mutations": ops}
            made += 1
        skipped += k - made
    return mutants, ops_log, skipped
