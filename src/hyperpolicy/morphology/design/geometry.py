"""Geometric measurements and validity checks of design-space robots (zero pose, world frame).

- :func:`self_intersections`: capsule-capsule (and capsule-sphere) overlaps from exact
  segment-segment distances; parent/child pairs and siblings that share a limb growth site are exempt
  (they overlap by construction at the joint). Torso children are *not* exempt from each other.
- :func:`com_lateral_offset`: the y coordinate of the centre of mass relative to the torso.
- :func:`symmetric_groups`: mirrored limb pairs (from ``metadata['symmetric_limbs']`` or inferred
  from mirror geometry) and self-symmetric singles.
- :func:`standing_check`: drop the robot on a floor and simulate it with zero control.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import mujoco
import numpy as np

from hyperpolicy.morphology.mjcf import to_mjcf
from hyperpolicy.morphology.tree import Limb, Morphology, MorphologyError

SITE_TOL = 0.02  # attachment points closer than this count as one growth site (UNIMAL rounds to 0.01)
MIRROR_TOL = 0.011  # mirror-geometry tolerance when inferring pairs of real (rounded) robots
_LIMB_RE = re.compile(r"^limb/(\d+)$")


def limb_id(name: str) -> int | None:
    """The UNIMAL id of ``limb/<id>``, or None for other names."""
    m = _LIMB_RE.match(name)
    return int(m.group(1)) if m else None


def _quat_mat(q) -> np.ndarray:
    m = np.empty(9)
    mujoco.mju_quat2Mat(m, np.asarray(q, dtype=np.float64))
    return m.reshape(3, 3)


def world_frames(morph: Morphology) -> tuple[np.ndarray, np.ndarray]:
    """Body origins (L, 3) and rotations (L, 3, 3) in the world frame at the zero pose."""
    n = morph.num_limbs
    pos, rot = np.zeros((n, 3)), np.zeros((n, 3, 3))
    for i, limb in enumerate(morph.limbs):
        r_local = _quat_mat(limb.quat)
        if limb.parent < 0:
            pos[i], rot[i] = limb.pos, r_local
        else:
            p = limb.parent
            pos[i] = pos[p] + rot[p] @ np.asarray(limb.pos)
            rot[i] = rot[p] @ r_local
    return pos, rot


@dataclass(frozen=True)
class Capsule:
    """A geom as a swept sphere: segment p0 -> p1 (world frame) and radius."""

    limb: int
    p0: np.ndarray  # (3,)
    p1: np.ndarray  # (3,)
    radius: float


def geom_capsules(morph: Morphology) -> list[Capsule]:
    """Every geom as a capsule (spheres are degenerate capsules; boxes, ellipsoids and cylinders are
    bounded by their circumscribed sphere, a conservative stand-in outside the design space)."""
    pos, rot = world_frames(morph)
    out = []
    for i, limb in enumerate(morph.limbs):
        for g in limb.geoms:
            c = pos[i] + rot[i] @ np.asarray(g.pos)
            if g.type in ("capsule", "cylinder"):
                axis = rot[i] @ _quat_mat(g.quat)[:, 2]
                out.append(Capsule(i, c - g.size[1] * axis, c + g.size[1] * axis, g.size[0]))
            elif g.type == "sphere":
                out.append(Capsule(i, c, c, g.size[0]))
            else:
                out.append(Capsule(i, c, c, float(np.linalg.norm(g.size))))
    return out


def segment_distance(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> float:
    """Shortest distance between segments p0-p1 and q0-q1 (closest points with clamping)."""
    u, v, w = p1 - p0, q1 - q0, p0 - q0
    a, b, c = float(u @ u), float(u @ v), float(v @ v)
    d, e = float(u @ w), float(v @ w)
    eps = 1e-12
    if a < eps and c < eps:
        return float(np.linalg.norm(w))
    if a < eps:
        s, t = 0.0, min(max(e / c, 0.0), 1.0)
    elif c < eps:
        s, t = min(max(-d / a, 0.0), 1.0), 0.0
    else:
        denom = a * c - b * b
        s = min(max((b * e - c * d) / denom, 0.0), 1.0) if denom > eps else 0.0
        t = (b * s + e) / c
        if t < 0.0:
            t, s = 0.0, min(max(-d / a, 0.0), 1.0)
        elif t > 1.0:
            t, s = 1.0, min(max((b - d) / a, 0.0), 1.0)
    return float(np.linalg.norm(w + s * u - t * v))


def limb_direction(limb: Limb) -> tuple[np.ndarray, np.ndarray, float]:
    """(d, start, length) of a limb's capsule in its body frame: unit direction pointing away from the
    body origin, the ``fromto`` start point and the ``fromto`` length (h + r)."""
    g = limb.geom
    if g.type not in ("capsule", "cylinder"):
        raise MorphologyError("<design>", f"limb geom is a {g.type}; design-space limbs are capsules",
                              body=limb.name)
    axis = _quat_mat(g.quat)[:, 2]
    center = np.asarray(g.pos)
    if float(axis @ center) < 0:
        axis = -axis
    length = 2.0 * g.size[1]
    return axis, center - 0.5 * length * axis, length


def attachment_point(morph: Morphology, i: int) -> np.ndarray:
    """The growth site of the parent where limb ``i`` attaches, in the parent frame. (3,)

    ``pos = site + offset * d`` with offset the parent's sphere radius (torso) or the child's radius.
    """
    limb = morph.limbs[i]
    parent = morph.limbs[limb.parent]
    d, _, _ = limb_direction(limb)
    rot = _quat_mat(limb.quat)
    offset = parent.geom.size[0] if parent.geom.type == "sphere" else limb.geom.size[0]
    return np.asarray(limb.pos) - offset * (rot @ d)


def shares_limb_site(morph: Morphology, i: int, j: int) -> bool:
    """Siblings attached at the same growth site of a (non-torso) limb."""
    a, b = morph.limbs[i], morph.limbs[j]
    if i == j or a.parent != b.parent or a.parent <= 0:
        return False
    return float(np.linalg.norm(attachment_point(morph, i) - attachment_point(morph, j))) < SITE_TOL


def _exempt(morph: Morphology, i: int, j: int) -> bool:
    a, b = morph.limbs[i], morph.limbs[j]
    return i == j or a.parent == j or b.parent == i or shares_limb_site(morph, i, j)


def self_intersections(morph: Morphology, tol: float = 1e-4) -> list[tuple[str, str, float]]:
    """Pairs of non-exempt limbs whose geoms overlap by more than ``tol``: (name_a, name_b, gap),
    gap = distance - (r_a + r_b) < -tol."""
    caps = geom_capsules(morph)
    out = []
    for x in range(len(caps)):
        for y in range(x + 1, len(caps)):
            a, b = caps[x], caps[y]
            if _exempt(morph, a.limb, b.limb):
                continue
            gap = segment_distance(a.p0, a.p1, b.p0, b.p1) - (a.radius + b.radius)
            if gap < -tol:
                out.append((morph.limbs[a.limb].name, morph.limbs[b.limb].name, gap))
    return out


def sibling_site_excludes(morph: Morphology) -> list[tuple[str, str]]:
    """Contact exclusions UNIMAL adds: siblings that share a limb growth site."""
    out = []
    for i in range(1, morph.num_limbs):
        for j in range(i + 1, morph.num_limbs):
            if shares_limb_site(morph, i, j):
                out.append((morph.limbs[i].name, morph.limbs[j].name))
    return out


def center_of_mass(morph: Morphology) -> np.ndarray:
    """Centre of mass at the zero pose from the stored inertials (call ``with_inertia`` after edits). (3,)"""
    pos, rot = world_frames(morph)
    total, acc = 0.0, np.zeros(3)
    for i, limb in enumerate(morph.limbs):
        if limb.inertial is None:
            raise MorphologyError(morph.metadata.get("source", morph.name), "limb has no mass properties; "
                                  "call with_inertia() first", body=limb.name)
        acc += limb.inertial.mass * (pos[i] + rot[i] @ np.asarray(limb.inertial.ipos))
        total += limb.inertial.mass
    return acc / total


def com_lateral_offset(morph: Morphology) -> float:
    """Lateral (y) offset of the centre of mass from the torso origin, metres."""
    return float(center_of_mass(morph)[1] - morph.torso.pos[1])


def lowest_point(morph: Morphology) -> float:
    """Lowest world z of any geom surface at the zero pose."""
    return min(min(c.p0[2], c.p1[2]) - c.radius for c in geom_capsules(morph))


def place_on_floor(morph: Morphology, floor_z: float = 0.0, clearance: float = 0.0) -> Morphology:
    """Move the torso vertically so the lowest point is ``clearance`` above ``floor_z``."""
    dz = floor_z + clearance - lowest_point(morph)
    t = morph.torso
    z = round(float(t.pos[2] + dz), 9) + 0.0
    torso = Limb(**{**t.__dict__, "pos": (t.pos[0], t.pos[1], z)})
    return morph.replace(limbs=(torso, *morph.limbs[1:]))


# ---------------------------------------------------------------------------------------------------
# symmetry
# ---------------------------------------------------------------------------------------------------
def _mirror_segment_match(a: Capsule, b: Capsule, tol: float) -> bool:
    m = np.array([1.0, -1.0, 1.0])
    if not math.isclose(a.radius, b.radius, abs_tol=1e-6):
        return False
    ma0, ma1 = a.p0 * m, a.p1 * m
    return (np.abs(ma0 - b.p0).max() < tol and np.abs(ma1 - b.p1).max() < tol) or (
        np.abs(ma0 - b.p1).max() < tol and np.abs(ma1 - b.p0).max() < tol)


def infer_symmetric_pairs(morph: Morphology, tol: float = MIRROR_TOL) -> list[tuple[int, int]]:
    """Mirrored limb pairs found from geometry: limb j's capsule is the mirror image (y -> -y about the
    torso) of limb i's and their parents are mirrored or identical. Returns index pairs (i < j)."""
    caps = {c.limb: c for c in reversed(geom_capsules(morph))}  # primary geom per limb
    y0 = morph.torso.pos[1]
    for c in caps.values():
        c.p0[1] -= y0
        c.p1[1] -= y0
    partner: dict[int, int] = {0: 0}
    pairs = []
    for i in range(1, morph.num_limbs):  # parents come first, so their partners are known
        if i in partner:
            continue
        pi = partner.get(morph.limbs[i].parent)
        if _mirror_segment_match(caps[i], caps[i], tol):
            partner[i] = i
            continue
        for j in range(i + 1, morph.num_limbs):
            if j not in partner and morph.limbs[j].parent == pi and _mirror_segment_match(caps[i], caps[j], tol):
                partner[i], partner[j] = j, i
                pairs.append((i, j))
                break
    return pairs


def symmetric_groups(morph: Morphology) -> list[tuple[int, ...]]:
    """Limb groups (indices, torso excluded) that mutations change together: mirrored pairs and
    singles, ordered by first index. Pairs come from ``metadata['symmetric_limbs']`` (UNIMAL ids)
    when present, else from :func:`infer_symmetric_pairs`."""
    meta = morph.metadata.get("symmetric_limbs")
    if meta is not None:
        pairs = []
        for a, b in meta:
            try:
                i, j = morph.limb_index(f"limb/{a}"), morph.limb_index(f"limb/{b}")
            except KeyError as e:
                raise MorphologyError(morph.metadata.get("source", morph.name),
                                      f"metadata symmetric_limbs names a missing limb: {e}") from e
            pairs.append((min(i, j), max(i, j)))
    else:
        pairs = infer_symmetric_pairs(morph)
    paired = {i for p in pairs for i in p}
    groups = pairs + [(i,) for i in range(1, morph.num_limbs) if i not in paired]
    return sorted(groups)


def partner_map(groups: list[tuple[int, ...]]) -> dict[int, int]:
    """limb index -> its mirror partner (itself for singles); the torso maps to itself."""
    out = {0: 0}
    for g in groups:
        out[g[0]] = g[-1]
        out[g[-1]] = g[0]
    return out


def mirror_problems(morph: Morphology, groups: list[tuple[int, ...]] | None = None,
                    tol: float = 1e-6) -> list[str]:
    """Violations of mirror symmetry: pair geometry not mirrored, different joint parameters or
    density, singles not in the sagittal plane."""
    groups = symmetric_groups(morph) if groups is None else groups
    caps = {c.limb: c for c in reversed(geom_capsules(morph))}
    y0 = morph.torso.pos[1]
    for c in caps.values():
        c.p0[1] -= y0
        c.p1[1] -= y0
    out = []
    for g in groups:
        i, j = g[0], g[-1]
        a, b = morph.limbs[i], morph.limbs[j]
        if not _mirror_segment_match(caps[i], caps[j], tol):
            out.append(f"{a.name} / {b.name}: geometry is not mirrored" if i != j
                       else f"{a.name}: single limb is not in the sagittal plane")
        if i == j:
            continue
        if not math.isclose(a.geom.density, b.geom.density):
            out.append(f"{a.name} / {b.name}: densities differ")
        ja = [(jt.name.split("/")[0], jt.range, jt.gear, jt.damping, jt.armature) for jt in a.joints]
        jb = [(jt.name.split("/")[0], jt.range, jt.gear, jt.damping, jt.armature) for jt in b.joints]
        if ja != jb:
            out.append(f"{a.name} / {b.name}: joint parameters differ")
    return out


# ---------------------------------------------------------------------------------------------------
# simulation check
# ---------------------------------------------------------------------------------------------------
def standing_check(morph: Morphology, duration: float = 5.0, ratio: float = 0.6, *, clearance: float = 0.02,
                   noise: float = 0.05, trials: int = 2) -> tuple[bool, float, float]:
    """Does the robot stand at rest? Drop it from ``clearance`` above a floor (as the locomotion env
    spawns it), perturb every joint by up to ``noise`` rad (trial 0 unperturbed, the others from a
    fixed stream, so the result is deterministic), simulate ``duration`` seconds with zero control and
    require the torso to stay above ``ratio`` x its initial height in every trial (and finite physics).

    Returns (ok, initial height, final height of trial 0). Robots balanced on an unstable equilibrium
    pass an unperturbed check and then fall in the env within a few control steps; the perturbed,
    longer trials reject them.
    """
    placed = place_on_floor(morph, 0.0, clearance)
    model = mujoco.MjModel.from_xml_string(to_mjcf(placed, floor=True))
    data = mujoco.MjData(model)
    torso = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, placed.torso.name)
    root_q = 7 if morph.root_type == "free" else 0  # joint coordinates start after the free root
    rng = np.random.default_rng(0)
    ok, h0_first, h1_first = True, 0.0, 0.0
    for trial in range(max(1, trials)):
        mujoco.mj_resetData(model, data)
        if trial > 0 and model.nq > root_q:
            data.qpos[root_q:] += rng.uniform(-noise, noise, model.nq - root_q)
        mujoco.mj_forward(model, data)
        h0 = float(data.xpos[torso, 2])
        lowest = h0
        for _ in range(int(round(duration / model.opt.timestep))):
            mujoco.mj_step(model, data)
            lowest = min(lowest, float(data.xpos[torso, 2]))
            if lowest <= ratio * h0:
                break
        if trial == 0:
            h0_first, h1_first = h0, float(data.xpos[torso, 2])
        ok = ok and bool(np.isfinite(data.qpos).all()) and lowest > ratio * h0
        if not ok:
            break
    return ok, h0_first, h1_first
