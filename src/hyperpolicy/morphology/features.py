"""Per-limb features: proprioceptive state, morphology context, masks, context bounds.

Shapes use the project legend: L limbs/tokens (padded to ``max_limbs``), J joint slots per limb
(padded to ``max_joints``), S state width, C context width.

Layout (J = 2 gives the reference's 17-dim state and 35-dim context, 52 together)::

    state[l]   = [pos(3), linvel(3), angvel(3), quat(4),            # limb (13)
                  (qpos_norm, qvel) x J]                            # joint slots (2 J)
    context[l] = [body_pos(3), ipos(3), iquat(4), geom_quat(4),     # limb (17)
                  mass(1), radius(1), length(1),
                  (joint_pos(3), range(2), axis(3), gear(1)) x J]   # joint slots (9 J)

- ``pos`` is the body origin in the world frame with the torso's x and y subtracted (z is kept:
  height matters); velocities are world-frame velocities of the body origin; ``quat`` is the body's
  world orientation (w, x, y, z).
- ``qpos_norm = 2 (q - lo) / (hi - lo) - 1`` over the joint range (q / pi for unlimited joints).
- ``body_pos`` is the attachment position relative to the parent (zero for the torso), or with
  ``absolute_pos=True`` the position in the torso frame at the zero pose, accumulated along the path
  from the torso (thesis B.1: symmetric limbs otherwise get identical context).
- Joint slots are filled in the order the joints appear in the body; empty slots are zero and masked.

The state is what the HyperDistill student sees; the MetaMorph token is ``concat(state, context)``.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass

import mujoco
import numpy as np

from hyperpolicy.morphology.tree import Morphology, MorphologyError
from hyperpolicy.utils.io import atomic_write_json

LIMB_STATE_DIM = 13
JOINT_STATE_DIM = 2
LIMB_CONTEXT_DIM = 17
JOINT_CONTEXT_DIM = 9
DEFAULT_MAX_LIMBS = 12
DEFAULT_MAX_JOINTS = 2
_CROSS_A = [1, 2, 0]  # (a x b)_i = a[A_i] b[B_i] - a[B_i] b[A_i]
_CROSS_B = [2, 0, 1]


def state_dim(max_joints: int = DEFAULT_MAX_JOINTS) -> int:
    return LIMB_STATE_DIM + JOINT_STATE_DIM * max_joints


def context_dim(max_joints: int = DEFAULT_MAX_JOINTS) -> int:
    return LIMB_CONTEXT_DIM + JOINT_CONTEXT_DIM * max_joints


def state_feature_names(max_joints: int = DEFAULT_MAX_JOINTS) -> list[str]:
    names = [f"pos_{a}" for a in "xyz"] + [f"linvel_{a}" for a in "xyz"] + [f"angvel_{a}" for a in "xyz"]
    names += [f"quat_{a}" for a in "wxyz"]
    for j in range(max_joints):
        names += [f"j{j}_qpos_norm", f"j{j}_qvel"]
    return names


def context_feature_names(max_joints: int = DEFAULT_MAX_JOINTS) -> list[str]:
    names = [f"body_pos_{a}" for a in "xyz"] + [f"ipos_{a}" for a in "xyz"] + [f"iquat_{a}" for a in "wxyz"]
    names += [f"geom_quat_{a}" for a in "wxyz"] + ["mass", "radius", "length"]
    for j in range(max_joints):
        names += [f"j{j}_pos_{a}" for a in "xyz"] + [f"j{j}_range_lo", f"j{j}_range_hi"]
        names += [f"j{j}_axis_{a}" for a in "xyz"] + [f"j{j}_gear"]
    return names


def _quat_to_mat(q) -> np.ndarray:
    m = np.empty(9)
    mujoco.mju_quat2Mat(m, np.asarray(q, dtype=np.float64))
    return m.reshape(3, 3)


def check_padding(morph: Morphology, max_limbs: int, max_joints: int) -> None:
    """Raise :class:`MorphologyError` if ``morph`` does not fit the padding size or has no motor to
    control (every env, student and export checks its robots here)."""
    source = morph.metadata.get("source", morph.name)
    if morph.num_actuators == 0:
        raise MorphologyError(source, "the robot has no motors; a policy needs at least one actuated "
                              "hinge joint to control")
    if morph.num_limbs > max_limbs:
        raise MorphologyError(source, f"too many limbs: {morph.num_limbs} (torso included) exceeds the "
                              f"padding size max_limbs={max_limbs}")
    for limb in morph.limbs:
        if len(limb.joints) > max_joints:
            raise MorphologyError(source, f"{len(limb.joints)} hinge joints in one limb exceed the "
                                  f"padding size max_joints={max_joints}", body=limb.name)


def absolute_positions(morph: Morphology) -> np.ndarray:
    """Limb origins in the torso frame at the zero pose, accumulated from the torso. (L_real, 3)."""
    n = morph.num_limbs
    pos = np.zeros((n, 3))
    rot = np.zeros((n, 3, 3))
    rot[0] = np.eye(3)
    for i in range(1, n):
        limb = morph.limbs[i]
        p = limb.parent
        pos[i] = pos[p] + rot[p] @ np.asarray(limb.pos)
        rot[i] = rot[p] @ _quat_to_mat(limb.quat)
    return pos


def limb_context(morph: Morphology, max_limbs: int = DEFAULT_MAX_LIMBS,
                 max_joints: int = DEFAULT_MAX_JOINTS, absolute_pos: bool = False) -> np.ndarray:
    """Unscaled morphology context, zero-padded. Returns (L, C) float64."""
    check_padding(morph, max_limbs, max_joints)
    ctx = np.zeros((max_limbs, context_dim(max_joints)))
    abs_pos = absolute_positions(morph) if absolute_pos else None
    for i, limb in enumerate(morph.limbs):
        row = ctx[i]
        if abs_pos is not None:
            row[0:3] = abs_pos[i]
        elif i > 0:
            row[0:3] = limb.pos
        inertial = limb.inertial
        if inertial is not None:
            row[3:6] = inertial.ipos
            row[6:10] = inertial.iquat
            row[14] = inertial.mass
        row[10:14] = limb.geom.quat
        row[15] = limb.geom.radius
        row[16] = limb.geom.length
        for k, j in enumerate(limb.joints):
            o = LIMB_CONTEXT_DIM + JOINT_CONTEXT_DIM * k
            row[o:o + 3] = j.pos
            row[o + 3:o + 5] = j.range
            row[o + 5:o + 8] = j.axis
            row[o + 8] = j.gear
    return ctx


@dataclass(frozen=True)
class Masks:
    """Validity masks of one padded robot."""

    limb: np.ndarray  # (L,) bool: real limbs
    joint: np.ndarray  # (L, J) bool: slots that hold a hinge joint
    action: np.ndarray  # (L, J) bool: slots that hold an actuated joint
    state: np.ndarray  # (L, S) bool: state elements that carry data
    context: np.ndarray  # (L, C) bool: context elements that carry data


def masks(morph: Morphology, max_limbs: int = DEFAULT_MAX_LIMBS, max_joints: int = DEFAULT_MAX_JOINTS) -> Masks:
    check_padding(morph, max_limbs, max_joints)
    limb = np.zeros(max_limbs, bool)
    joint = np.zeros((max_limbs, max_joints), bool)
    action = np.zeros((max_limbs, max_joints), bool)
    limb[: morph.num_limbs] = True
    for i, l in enumerate(morph.limbs):
        for k, j in enumerate(l.joints):
            joint[i, k] = True
            action[i, k] = j.actuated
    state = np.zeros((max_limbs, state_dim(max_joints)), bool)
    state[:, :LIMB_STATE_DIM] = limb[:, None]
    state[:, LIMB_STATE_DIM:] = np.repeat(joint, JOINT_STATE_DIM, axis=1)
    context = np.zeros((max_limbs, context_dim(max_joints)), bool)
    context[:, :LIMB_CONTEXT_DIM] = limb[:, None]
    context[:, LIMB_CONTEXT_DIM:] = np.repeat(joint, JOINT_CONTEXT_DIM, axis=1)
    return Masks(limb=limb, joint=joint, action=action, state=state, context=context)


class ContextBounds:
    """Per-element bounds of the context, fitted on a robot set, used to scale it to [-1, 1].

    Saved as JSON next to the robot set (``context_bounds.json``) so that test robots are scaled
    with the training robots' bounds.
    """

    VERSION = 1

    def __init__(self, lo: np.ndarray, hi: np.ndarray, max_joints: int = DEFAULT_MAX_JOINTS,
                 absolute_pos: bool = False):
        lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
        if lo.shape != (context_dim(max_joints),) or hi.shape != lo.shape:
            raise ValueError(f"context bounds: expected shape ({context_dim(max_joints)},), got {lo.shape}, "
                             f"{hi.shape}")
        if not (np.isfinite(lo).all() and np.isfinite(hi).all()) or (hi < lo).any():
            raise ValueError("context bounds: lo/hi must be finite with lo <= hi")
        self.lo, self.hi = lo, hi
        self.max_joints = max_joints
        self.absolute_pos = absolute_pos

    @classmethod
    def fit(cls, morphs: list[Morphology], max_joints: int = DEFAULT_MAX_JOINTS,
            absolute_pos: bool = False) -> ContextBounds:
        """Min/max of every context element over the real limbs and joint slots of ``morphs``."""
        if not morphs:
            raise ValueError("context bounds: cannot fit on an empty robot set")
        max_limbs = max(m.num_limbs for m in morphs)
        rows = []
        for m in morphs:
            ctx = limb_context(m, max_limbs, max_joints, absolute_pos)
            mk = masks(m, max_limbs, max_joints)
            rows.append(np.where(mk.context, ctx, np.nan)[mk.limb])
        allrows = np.concatenate(rows)  # (sum L_real, C)
        lo = np.nanmin(np.where(np.isnan(allrows), np.inf, allrows), axis=0)
        hi = np.nanmax(np.where(np.isnan(allrows), -np.inf, allrows), axis=0)
        empty = ~np.isfinite(lo)  # a joint slot no robot uses
        lo[empty], hi[empty] = 0.0, 0.0
        return cls(lo, hi, max_joints, absolute_pos)

    def scale(self, ctx: np.ndarray, mask: np.ndarray | None = None, clip: bool = True) -> np.ndarray:
        """Map (..., C) to [-1, 1] per element; constant elements map to 0; masked entries to 0."""
        span = self.hi - self.lo
        out = np.where(span > 0, 2.0 * (ctx - self.lo) / np.where(span > 0, span, 1.0) - 1.0, 0.0)
        if clip:
            out = np.clip(out, -1.0, 1.0)
        if mask is not None:
            out = np.where(mask, out, 0.0)
        return out

    def to_dict(self) -> dict:
        return {"version": self.VERSION, "max_joints": self.max_joints, "absolute_pos": self.absolute_pos,
                "names": context_feature_names(self.max_joints), "lo": self.lo.tolist(), "hi": self.hi.tolist()}

    def save(self, path: str | os.PathLike) -> None:
        atomic_write_json(path, self.to_dict())

    @classmethod
    def load(cls, path: str | os.PathLike) -> ContextBounds:
        try:
            with open(path) as f:
                d = json.load(f)
            if d.get("version") != cls.VERSION:
                raise ValueError(f"unsupported version {d.get('version')!r}")
            return cls(np.array(d["lo"]), np.array(d["hi"]), int(d["max_joints"]), bool(d["absolute_pos"]))
        except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
            raise ValueError(f"{path}: invalid context bounds file: {e}") from e


class FeatureExtractor:
    """Reads the padded per-limb state of one robot from MuJoCo data, fast (numpy gathers only).

    ``model`` is the compiled environment model containing the robot; limb ``i`` is body
    ``body_ids[i]``. ``context``/``masks`` are fixed per robot and computed once here.
    """

    def __init__(self, morph: Morphology, model: mujoco.MjModel, max_limbs: int = DEFAULT_MAX_LIMBS,
                 max_joints: int = DEFAULT_MAX_JOINTS, absolute_pos: bool = False):
        check_padding(morph, max_limbs, max_joints)
        self.morph = morph
        self.max_limbs, self.max_joints = max_limbs, max_joints
        self.body_ids = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, l.name) for l in morph.limbs])
        if (self.body_ids < 0).any():
            missing = [l.name for l, b in zip(morph.limbs, self.body_ids) if b < 0]
            raise MorphologyError(morph.metadata.get("source", morph.name),
                                  f"bodies {missing} are missing from the compiled model")
        self.n = morph.num_limbs
        self.torso = int(self.body_ids[0])
        # the robot's bodies are contiguous in MuJoCo's depth-first order: read them with a slice
        # (a view) instead of a gather when possible
        contiguous = (np.diff(self.body_ids) == 1).all()
        self.rows = slice(int(self.body_ids[0]), int(self.body_ids[-1]) + 1) if contiguous else self.body_ids
        rootids = model.body_rootid[self.body_ids]
        self.com_ids = slice(int(rootids[0]), int(rootids[0]) + 1) if (rootids == rootids[0]).all() else rootids
        # joint slots: flat index into (L*J) for every real joint
        slot, qadr, dadr, lo, span, limited, act_slot, act_ids = [], [], [], [], [], [], [], []
        for i, limb in enumerate(morph.limbs):
            for k, j in enumerate(limb.joints):
                jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j.name)
                slot.append(i * max_joints + k)
                qadr.append(model.jnt_qposadr[jid])
                dadr.append(model.jnt_dofadr[jid])
                lo.append(j.range[0])
                span.append(j.range[1] - j.range[0])
                limited.append(j.limited and j.range[1] > j.range[0])
                if j.actuated:
                    act_slot.append(i * max_joints + k)
                    act_ids.append(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, j.actuator))
        self.slot = np.array(slot, int)
        self.qadr = np.array(qadr, int)
        self.dadr = np.array(dadr, int)
        lo, span, limited = np.array(lo), np.array(span), np.array(limited, bool)
        # qpos_norm = q * qscale + qoffset: 2 (q - lo) / span - 1 for limited joints, q / pi otherwise
        self.qscale = np.where(limited, 2.0 / np.where(limited, span, 1.0), 1.0 / np.pi)
        self.qoffset = np.where(limited, -2.0 * lo / np.where(limited, span, 1.0) - 1.0, 0.0)
        self.action_slot = np.array(act_slot, int)  # flat (L*J) slots of the actuators
        self.actuator_ids = np.array(act_ids, int)  # matching MuJoCo actuator ids
        self.masks = masks(morph, max_limbs, max_joints)
        self.raw_context = limb_context(morph, max_limbs, max_joints, absolute_pos)
        self.S = state_dim(max_joints)
        # flat index into a C-contiguous (L, S) state of each real joint's qpos_norm (qvel follows it)
        self.qpos_idx = (self.slot // max_joints) * self.S + LIMB_STATE_DIM + 2 * (self.slot % max_joints)

    def state(self, data: mujoco.MjData, out: np.ndarray | None = None) -> np.ndarray:
        """Padded proprioceptive state. Returns (L, S) float32 (written into ``out`` if given)."""
        if out is None:
            out = np.zeros((self.max_limbs, self.S), np.float32)
        n, ids = self.n, self.rows
        xpos = data.xpos[ids]  # (n, 3)
        cvel = data.cvel[ids]  # (n, 6) = [ang, lin] about the subtree centre of mass
        r = xpos - data.subtree_com[self.com_ids]  # (n, 3) lever arm from that point to the origin
        w = cvel[:, :3]
        # linear velocity of the body origin: lin + ang x r (np.cross is slow for tiny arrays)
        lin = cvel[:, 3:] + w[:, _CROSS_A] * r[:, _CROSS_B] - w[:, _CROSS_B] * r[:, _CROSS_A]
        out[:n, 0:3] = xpos
        out[:n, 0:2] -= xpos[0, :2]
        out[:n, 3:6] = lin
        out[:n, 6:9] = w
        out[:n, 9:13] = data.xquat[ids]
        flat = out.reshape(-1)  # view, (L * S,)
        flat[self.qpos_idx] = data.qpos[self.qadr] * self.qscale + self.qoffset
        flat[self.qpos_idx + 1] = data.qvel[self.dadr]
        return out

    def apply_action(self, data: mujoco.MjData, action: np.ndarray) -> None:
        """Write a padded (L, J) or flat (L*J,) action into ``data.ctrl`` (MuJoCo clamps to ctrlrange)."""
        data.ctrl[self.actuator_ids] = np.asarray(action).reshape(-1)[self.action_slot]
