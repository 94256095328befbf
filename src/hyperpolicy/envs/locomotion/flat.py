"""One robot's locomotion env with plain vector spaces, for single-robot RL libraries (Stable-Baselines3).

:class:`LocomotionEnv` speaks the padded, masked language of morphology control: a dict observation
with (L, S) per-limb state plus masks, and an (L*J,) action with slots that drive no motor.
:class:`FlatSpaces` wraps it for code that knows nothing of limbs:

    observation (n_state [+ 1410],) float32  the real (unmasked) state entries of the padded
                                              per-limb state, in row-major (limb, feature) order,
                                              then the height map for tasks that have one
    action      (n_actuators,)   float32     one entry per motor, in action-slot order, in [-1, 1]

Context is left out: it is constant for one robot. Rewards, terminations and ``info`` are the wrapped
env's, unchanged.

>>> env = make_flat_env("ant.xml", task="flat", max_limbs=13)
>>> obs, info = env.reset(seed=0)
>>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
"""

from __future__ import annotations

import os

import gymnasium as gym
import numpy as np

from hyperpolicy.envs.locomotion.env import LocomotionEnv, load_robot
from hyperpolicy.keys import OBS_HEIGHTMAP, OBS_PROPRIO
from hyperpolicy.morphology.tree import Morphology


class FlatSpaces(gym.Wrapper):
    """A :class:`LocomotionEnv` with a flat Box observation of its real state entries and a Box action
    of its real actuators (see the module docstring for the layout)."""

    def __init__(self, env: LocomotionEnv):
        super().__init__(env)
        base = env.unwrapped
        if not isinstance(base, LocomotionEnv):
            raise TypeError(f"FlatSpaces wraps a LocomotionEnv, got {type(base).__name__}")
        assets = base.assets
        self.state_index = np.flatnonzero(assets.state_mask.reshape(-1))  # into the flattened (L*S,) state
        self.action_index = np.flatnonzero(assets.action_mask)  # into the padded (L*J,) action
        self.heightmap = bool(base.config.heightmap)
        n_obs = len(self.state_index) + (base.observation_space[OBS_HEIGHTMAP].shape[0] if self.heightmap else 0)
        inf = np.float32(np.inf)
        self.observation_space = gym.spaces.Box(-inf, inf, (n_obs,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (len(self.action_index),), np.float32)
        self._padded = np.zeros(base.action_space.shape, np.float64)

    def flatten(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """The flat observation of a ``LocomotionEnv`` observation dict."""
        state = obs[OBS_PROPRIO].reshape(-1)[self.state_index]
        if self.heightmap:
            state = np.concatenate([state, obs[OBS_HEIGHTMAP]])
        return state.astype(np.float32, copy=False)

    def pad_action(self, action) -> np.ndarray:
        """The padded (L*J,) action of a flat (n_actuators,) one (unused slots 0)."""
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != self.action_space.shape:
            raise ValueError(f"action: expected shape {self.action_space.shape} (one entry per motor), "
                             f"got {a.shape}")
        padded = self._padded.copy()
        padded[self.action_index] = a
        return padded

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        return self.flatten(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(self.pad_action(action))
        return self.flatten(obs), reward, terminated, truncated, info


def fitting_padding(robot: str | os.PathLike | Morphology, max_limbs: int = 12, max_joints: int = 2) -> dict[str, int]:
    """``max_limbs``/``max_joints`` overrides that fit ``robot`` (the defaults where it already fits; {} then)."""
    morph = load_robot(robot)
    out = {}
    if morph.num_limbs > max_limbs:
        out["max_limbs"] = morph.num_limbs
    if morph.max_joints_per_limb > max_joints:
        out["max_joints"] = morph.max_joints_per_limb
    return out


def make_flat_env(robot: str | os.PathLike | Morphology, task: str = "flat", **overrides) -> FlatSpaces:
    """``FlatSpaces(LocomotionEnv(robot, task, **overrides))``."""
    return FlatSpaces(LocomotionEnv(robot, task=task, **overrides))
