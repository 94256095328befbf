"""Building and editing design-space limbs on a :class:`Morphology` (shared by generator, mutations
and variants).

A limb is described by :class:`LimbDesign` (direction, length h, radius, density, joint choice,
ranges, gears); :func:`make_limb` turns it into a :class:`Limb` following the UNIMAL conventions of
:mod:`.space`, and :func:`read_design` reads it back from any limb, including limbs of the real
UNIMAL robots loaded with ``from_mjcf``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from hyperpolicy.morphology.design.geometry import (
    attachment_point,
    limb_direction,
    limb_id,
    place_on_floor,
    sibling_site_excludes,
    symmetric_groups,
)
from hyperpolicy.morphology.design.space import capsule_quat, joint_axes, mirror, snap
from hyperpolicy.morphology.mjcf import with_inertia
from hyperpolicy.morphology.tree import Geom, Joint, Limb, Morphology, MorphologyError


@dataclass(frozen=True)
class JointDesign:
    """One hinge of a limb: 'x' or 'y' axis choice, range in degrees, gear, passive dynamics."""

    axis: str
    range_deg: tuple[float, float]
    gear: float
    damping: float = 1.0
    stiffness: float = 1.0
    armature: float = 1.0


@dataclass(frozen=True)
class LimbDesign:
    """The design parameters of one limb (what the mutation operators change)."""

    direction: tuple[float, float, float]  # unit vector, parent frame
    length: float  # h, the cylindrical part; fromto runs h + r
    radius: float
    density: float
    joints: tuple[JointDesign, ...] = field(default=())

    @property
    def dof(self) -> str:
        return "".join(j.axis for j in self.joints)


def make_limb(limb_name: str, parent: int, site, design: LimbDesign, offset: float) -> Limb:
    """A UNIMAL limb attached at ``site`` (parent frame) of limb ``parent``.

    ``offset`` is the torso radius for torso children, else the limb radius.
    """
    ident = limb_name.split("/", 1)[1] if "/" in limb_name else limb_name
    d = np.asarray(design.direction, dtype=np.float64)
    r, extent = design.radius, design.length + design.radius
    geom = Geom(name=limb_name, type="capsule", size=(r, 0.5 * extent),
                pos=tuple(float(x) for x in snap(0.5 * extent * d)), quat=capsule_quat(d),
                density=float(design.density))
    axes = joint_axes(d)
    jpos = tuple(float(x) for x in snap(-r * d))
    joints = tuple(
        Joint(name=f"limb{j.axis}/{ident}", axis=tuple(float(x) for x in axes[j.axis]), pos=jpos,
              range=(math.radians(j.range_deg[0]), math.radians(j.range_deg[1])), limited=True,
              damping=j.damping, stiffness=j.stiffness, armature=j.armature, gear=float(j.gear),
              actuator=f"limb{j.axis}/{ident}")
        for j in design.joints
    )
    pos = tuple(float(x) for x in snap(np.asarray(site, dtype=np.float64) + offset * d))
    return Limb(name=limb_name, parent=parent, pos=pos, quat=(1.0, 0.0, 0.0, 0.0), geoms=(geom,),
                joints=joints)


def _axis_label(joint: Joint, d: np.ndarray) -> str:
    """'x' or 'y': from the UNIMAL joint name, else from the closest rule axis."""
    prefix = joint.name.split("/", 1)[0]
    if prefix in ("limbx", "limby"):
        return prefix[-1]
    axes = joint_axes(d)
    return max("xy", key=lambda a: abs(float(np.dot(axes[a], joint.axis))))


def read_design(limb: Limb) -> LimbDesign:
    """The :class:`LimbDesign` of a limb (``fromto`` assumed to start at the body origin)."""
    d, _, extent = limb_direction(limb)
    r = limb.geom.size[0]
    joints = tuple(
        JointDesign(axis=_axis_label(j, d),
                    range_deg=(round(math.degrees(j.range[0]), 6), round(math.degrees(j.range[1]), 6)),
                    gear=j.gear, damping=j.damping, stiffness=j.stiffness, armature=j.armature)
        for j in limb.joints
    )
    return LimbDesign(direction=tuple(float(x) for x in d), length=extent - r, radius=r,
                      density=limb.geom.density, joints=joints)


def site_points(limb: Limb) -> dict[str, np.ndarray]:
    """Growth sites of a limb in its own frame: mid = start + (L + r)/2 d, btm = start + L d.

    For the torso (a sphere) the only site is its centre.
    """
    if limb.geom.type == "sphere":
        return {"center": np.asarray(limb.geom.pos, dtype=np.float64)}
    d, start, extent = limb_direction(limb)
    r = limb.geom.size[0]
    return {"mid": start + 0.5 * (extent + r) * d, "btm": start + extent * d}


def site_of_child(morph: Morphology, i: int) -> str:
    """Which growth site of its parent limb ``i`` is attached to (nearest site)."""
    parent = morph.limbs[morph.limbs[i].parent]
    sites = site_points(parent)
    p = attachment_point(morph, i)
    return min(sites, key=lambda s: float(np.linalg.norm(sites[s] - p)))


def attach_offset(morph: Morphology, parent: int, radius: float) -> float:
    g = morph.limbs[parent].geom
    return g.size[0] if g.type == "sphere" else radius


def canonical_order(limbs: list[Limb]) -> tuple[Limb, ...]:
    """Depth-first (MuJoCo body) order of limbs whose ``parent`` indexes ``limbs`` in any order;
    children keep their relative order. Parents are re-indexed."""
    kids: dict[int, list[int]] = {}
    for i, limb in enumerate(limbs):
        kids.setdefault(limb.parent, []).append(i)
    order: list[int] = []

    def walk(i: int) -> None:
        order.append(i)
        for c in kids.get(i, []):
            walk(c)

    walk(kids[-1][0])
    new_index = {old: new for new, old in enumerate(order)}
    return tuple(replace(limbs[o], parent=-1 if limbs[o].parent < 0 else new_index[limbs[o].parent])
                 for o in order)


def next_limb_id(morph: Morphology) -> int:
    ids = [limb_id(limb.name) for limb in morph.limbs]
    return max([i for i in ids if i is not None] + [-1]) + 1


def finalize(morph: Morphology, pairs: list[tuple[str, str]], lowest: float | None = None) -> Morphology:
    """Recompute masses, contact exclusions and metadata (``symmetric_limbs``, ``dof``, ``num_limbs``);
    with ``lowest`` given, move the torso vertically so the lowest point is at that height (used when
    the geometry changed, to keep the robot's clearance above the floor)."""
    names = {limb.name for limb in morph.limbs}
    excludes = [e for e in morph.contact_excludes if e[0] in names and e[1] in names]
    for e in sibling_site_excludes(morph.replace(contact_excludes=tuple(excludes))):
        if e not in excludes and (e[1], e[0]) not in excludes:
            excludes.append(e)
    sym = []
    for a, b in pairs:
        ia, ib = limb_id(a), limb_id(b)
        if ia is None or ib is None:
            raise MorphologyError(morph.name, f"symmetric limbs must be named limb/<id>, got {a}, {b}")
        sym.append(sorted((ia, ib)))
    meta = {k: v for k, v in morph.metadata.items() if k not in ("symmetric_limbs", "dof", "num_limbs")}
    meta.update(symmetric_limbs=sorted(sym), dof=morph.dof, num_limbs=morph.num_limbs - 1)
    morph = with_inertia(morph.replace(contact_excludes=tuple(excludes)))
    morph = morph.replace(metadata=meta)
    if lowest is not None:
        morph = place_on_floor(morph, 0.0, lowest)
    return morph


def pair_names(morph: Morphology) -> list[tuple[str, str]]:
    """Mirrored pairs of ``morph`` as limb-name pairs."""
    return [(morph.limbs[g[0]].name, morph.limbs[g[1]].name) for g in symmetric_groups(morph) if len(g) == 2]


def mirror_design(design: LimbDesign) -> LimbDesign:
    return replace(design, direction=tuple(float(x) for x in mirror(design.direction)))
