"""The typed limb tree: what hyperpolicy knows about a robot's body.

A :class:`Morphology` is a tree of :class:`Limb` objects stored as a flat list in depth-first order
(MuJoCo body order): ``limbs[0]`` is the torso (the root) and every other limb names its parent by
index, so ``limbs[i].parent < i``. Each limb carries its geometry, mass properties, hinge joints and
attachment frame relative to its parent. Units are SI and angles are radians.

Everything here is plain data (frozen dataclasses of floats and tuples); MJCF reading and writing
lives in :mod:`hyperpolicy.morphology.mjcf`, features in :mod:`hyperpolicy.morphology.features`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Literal

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]  # MuJoCo order (w, x, y, z)

GEOM_TYPES = ("sphere", "capsule", "ellipsoid", "cylinder", "box")
ROOT_TYPES = ("free", "planar", "fixed")
IDENTITY_QUAT: Quat = (1.0, 0.0, 0.0, 0.0)


class MorphologyError(ValueError):
    """A robot description that the limb-tree model cannot represent or that is malformed.

    The message always names the source (file path or ``<string>``), the body when one is involved,
    and the reason.
    """

    def __init__(self, source: str, reason: str, body: str | None = None):
        self.source = source
        self.body = body
        self.reason = reason
        where = f"{source}" + (f", body '{body}'" if body else "")
        super().__init__(f"{where}: {reason}")


@dataclass(frozen=True)
class Geom:
    """One collision/inertia primitive of a limb, in the limb's body frame.

    ``size`` follows MuJoCo's convention for the type: sphere (r,), capsule/cylinder (r, half_length),
    ellipsoid and box (three half-sizes). Capsules and cylinders point along their local z axis.
    """

    name: str
    type: str
    size: tuple[float, ...]
    pos: Vec3 = (0.0, 0.0, 0.0)
    quat: Quat = IDENTITY_QUAT
    density: float = 1000.0
    friction: Vec3 = (0.7, 0.1, 0.1)

    def __post_init__(self):
        if self.type not in GEOM_TYPES:
            raise ValueError(f"geom '{self.name}': type '{self.type}' is not one of {GEOM_TYPES}")
        expected = {"sphere": 1, "capsule": 2, "cylinder": 2, "ellipsoid": 3, "box": 3}[self.type]
        if len(self.size) != expected:
            raise ValueError(f"geom '{self.name}': a {self.type} takes {expected} size values, got {self.size}")

    @property
    def radius(self) -> float:
        """Radius (sphere/capsule/cylinder) or the smallest half-size (box/ellipsoid)."""
        return self.size[0] if self.type in ("sphere", "capsule", "cylinder") else min(self.size)

    @property
    def length(self) -> float:
        """Length of the cylindrical part (capsule/cylinder), largest extent (box/ellipsoid), 0 (sphere)."""
        if self.type in ("capsule", "cylinder"):
            return 2.0 * self.size[1]
        if self.type == "sphere":
            return 0.0
        return 2.0 * max(self.size)

    @property
    def volume(self) -> float:
        """Volume as MuJoCo computes it for primitive shapes."""
        s = self.size
        if self.type == "sphere":
            return 4.0 / 3.0 * math.pi * s[0] ** 3
        if self.type == "capsule":
            return math.pi * s[0] ** 2 * (4.0 / 3.0 * s[0] + 2.0 * s[1])
        if self.type == "cylinder":
            return math.pi * s[0] ** 2 * 2.0 * s[1]
        if self.type == "ellipsoid":
            return 4.0 / 3.0 * math.pi * s[0] * s[1] * s[2]
        return 8.0 * s[0] * s[1] * s[2]


@dataclass(frozen=True)
class Joint:
    """An actuated or passive hinge joint of a limb (axis and pos in the limb's body frame)."""

    name: str
    axis: Vec3
    pos: Vec3 = (0.0, 0.0, 0.0)
    range: tuple[float, float] = (0.0, 0.0)  # radians; (0, 0) with limited=False means unlimited
    limited: bool = True
    damping: float = 1.0
    stiffness: float = 1.0
    armature: float = 1.0
    gear: float = 0.0  # motor gear; 0 when no actuator drives this joint
    actuator: str | None = None  # name of the motor driving the joint
    ctrlrange: tuple[float, float] = (-1.0, 1.0)

    @property
    def actuated(self) -> bool:
        return self.actuator is not None


@dataclass(frozen=True)
class RootJoint:
    """A degree of freedom of the torso relative to the world: free, or planar slide/hinge joints."""

    name: str
    type: Literal["free", "slide", "hinge"]
    axis: Vec3 = (0.0, 0.0, 1.0)
    pos: Vec3 = (0.0, 0.0, 0.0)
    damping: float = 0.0
    stiffness: float = 0.0
    armature: float = 0.0


@dataclass(frozen=True)
class Inertial:
    """Mass properties of a limb (body frame): MuJoCo's body_mass, body_ipos, body_iquat, body_inertia."""

    mass: float
    ipos: Vec3
    iquat: Quat
    inertia: Vec3  # principal moments


@dataclass(frozen=True)
class Limb:
    """One body of the robot. ``parent`` indexes ``Morphology.limbs`` (-1 for the torso)."""

    name: str
    parent: int
    pos: Vec3  # attachment position in the parent's frame (world frame for the torso)
    quat: Quat  # attachment orientation relative to the parent
    geoms: tuple[Geom, ...]
    joints: tuple[Joint, ...] = ()
    inertial: Inertial | None = None  # computed by MuJoCo from the geoms, or given explicitly
    explicit_inertial: bool = False  # True when the source fixed the inertia instead of the geoms

    @property
    def geom(self) -> Geom:
        """The primary geom (first one): the limb's shape in the features."""
        return self.geoms[0]

    @property
    def mass(self) -> float:
        return self.inertial.mass if self.inertial else 0.0


@dataclass(frozen=True, eq=False)
class Morphology:
    """A robot: limbs in depth-first order (torso first), root joints and contact exclusions.

    Equality is up to float tolerance (``isclose``), so ``from_mjcf(to_mjcf(t)) == t`` holds.
    """

    name: str
    limbs: tuple[Limb, ...]
    root_type: str = "free"
    root_joints: tuple[RootJoint, ...] = (RootJoint("root", "free"),)
    contact_excludes: tuple[tuple[str, str], ...] = ()
    parent_contacts: bool = True  # simulate parent-child contacts (UNIMAL: filterparent="disable")
    metadata: dict = field(default_factory=dict, compare=False)

    def __post_init__(self):
        if not self.limbs:
            raise ValueError(f"morphology '{self.name}' has no limbs")
        if self.limbs[0].parent != -1:
            raise ValueError(f"morphology '{self.name}': limbs[0] must be the torso (parent -1)")
        for i, limb in enumerate(self.limbs[1:], start=1):
            if not 0 <= limb.parent < i:
                raise ValueError(
                    f"morphology '{self.name}', limb '{limb.name}': parent index {limb.parent} must "
                    f"refer to an earlier limb (depth-first order)"
                )
        if self.root_type not in ROOT_TYPES:
            raise ValueError(f"morphology '{self.name}': root_type '{self.root_type}' not in {ROOT_TYPES}")

    # --- structure -------------------------------------------------------------------------------
    @property
    def torso(self) -> Limb:
        return self.limbs[0]

    @property
    def num_limbs(self) -> int:
        """Number of bodies including the torso (the token count)."""
        return len(self.limbs)

    @property
    def joints(self) -> list[tuple[int, Joint]]:
        """All hinge joints as (limb index, joint), in body order."""
        return [(i, j) for i, limb in enumerate(self.limbs) for j in limb.joints]

    @property
    def actuated_joints(self) -> list[tuple[int, Joint]]:
        return [(i, j) for i, j in self.joints if j.actuated]

    @property
    def num_actuators(self) -> int:
        return len(self.actuated_joints)

    @property
    def dof(self) -> int:
        """Actuated degrees of freedom (UNIMAL's ``dof``)."""
        return self.num_actuators

    @property
    def max_joints_per_limb(self) -> int:
        return max(len(limb.joints) for limb in self.limbs)

    def children(self, index: int) -> list[int]:
        return [i for i, limb in enumerate(self.limbs) if limb.parent == index]

    def depth(self, index: int) -> int:
        d = 0
        while self.limbs[index].parent >= 0:
            index = self.limbs[index].parent
            d += 1
        return d

    def path_to_root(self, index: int) -> list[int]:
        """Limb indices from ``index`` up to the torso (inclusive)."""
        path = [index]
        while self.limbs[path[-1]].parent >= 0:
            path.append(self.limbs[path[-1]].parent)
        return path

    def subtree(self, index: int) -> list[int]:
        """Indices of ``index`` and all its descendants (depth-first)."""
        out = [index]
        for c in self.children(index):
            out.extend(self.subtree(c))
        return out

    def limb_index(self, name: str) -> int:
        for i, limb in enumerate(self.limbs):
            if limb.name == name:
                return i
        raise KeyError(f"morphology '{self.name}' has no limb '{name}'")

    @property
    def total_mass(self) -> float:
        return sum(limb.mass for limb in self.limbs)

    def replace(self, **changes) -> Morphology:
        return dataclasses.replace(self, **changes)

    def tree_str(self) -> str:
        """A human-readable tree: one line per limb with its shape and joints."""
        lines = [f"{self.name}  ({self.num_limbs} limbs incl. torso, {self.dof} actuated dof, "
                 f"root {self.root_type}, mass {self.total_mass:.2f} kg)"]

        def walk(i: int, prefix: str, last: bool) -> None:
            limb = self.limbs[i]
            g = limb.geom
            joints = ", ".join(
                f"{j.name}[{math.degrees(j.range[0]):.0f},{math.degrees(j.range[1]):.0f}]"
                + (f" g{j.gear:g}" if j.actuated else " passive")
                for j in limb.joints
            )
            branch = "" if i == 0 else ("└── " if last else "├── ")
            lines.append(
                f"{prefix}{branch}{limb.name}: {g.type} r={g.radius:.3f} len={g.length:.3f} "
                f"m={limb.mass:.2f}" + (f"  joints: {joints}" if joints else "")
            )
            kids = self.children(i)
            child_prefix = prefix if i == 0 else prefix + ("    " if last else "│   ")
            for k, c in enumerate(kids):
                walk(c, child_prefix, k == len(kids) - 1)

        walk(0, "", True)
        return "\n".join(lines)

    # --- comparison ------------------------------------------------------------------------------
    def isclose(self, other: object, rtol: float = 1e-5, atol: float = 1e-6) -> bool:
        if not isinstance(other, Morphology):
            return False
        return not diff(self, other, rtol=rtol, atol=atol)

    def __eq__(self, other: object) -> bool:
        return self.isclose(other)

    __hash__ = None  # type: ignore[assignment]


def _walk_diff(a, b, path: str, rtol: float, atol: float, out: list[str]) -> None:
    if isinstance(a, float) or isinstance(b, float):
        numbers = isinstance(a, (int, float)) and isinstance(b, (int, float))
        if not numbers or not math.isclose(a, b, rel_tol=rtol, abs_tol=atol):
            out.append(f"{path}: {a!r} != {b!r}")
    elif dataclasses.is_dataclass(a) and dataclasses.is_dataclass(b):
        if type(a) is not type(b):
            out.append(f"{path}: {type(a).__name__} != {type(b).__name__}")
            return
        for f in dataclasses.fields(a):
            if f.compare:
                _walk_diff(getattr(a, f.name), getattr(b, f.name), f"{path}.{f.name}", rtol, atol, out)
    elif isinstance(a, tuple) and isinstance(b, tuple):
        if len(a) != len(b):
            out.append(f"{path}: length {len(a)} != {len(b)}")
            return
        for k, (x, y) in enumerate(zip(a, b)):
            _walk_diff(x, y, f"{path}[{k}]", rtol, atol, out)
    elif a != b:
        out.append(f"{path}: {a!r} != {b!r}")


def diff(a: Morphology, b: Morphology, rtol: float = 1e-5, atol: float = 1e-6) -> list[str]:
    """Differences between two morphologies beyond float tolerance, as readable field paths."""
    out: list[str] = []
    _walk_diff(a, b, "morphology", rtol, atol, out)
    return out
