"""The shared vocabulary: batch, dataset and observation keys used by every floor of the package.

This module is the ground floor: it imports nothing from ``hyperpolicy``, so environments, datasets,
policies and trainers can all import it without pointing an import arrow upwards. Import the
constants instead of spelling the strings: a typo then fails at import time, not silently at the
first batch.

Two groups of names live here:

- manipulation datasets and batches, named after LeRobot's conventions so that a dataset written
  here reads like any LeRobot v3.0 dataset;
- locomotion observations, per robot (the batched env adds a leading N): L limbs, J joint slots,
  S state, C context.
"""

from __future__ import annotations

# ---- manipulation datasets and batches (LeRobot v3.0) ----

# Per-frame features (columns of the data parquet files and keys of a batch).
OBS_STATE = "observation.state"  # (B, S) proprioception: end-effector position + gripper
OBS_ENV_STATE = "observation.environment_state"  # (B, E) full simulator observation (Meta-World 39-D)
OBS_JOINT_STATE = "observation.joint_state"  # (B, J) joint positions (imported LIBERO/robomimic data)
OBS_IMAGES = "observation.images"  # prefix: observation.images.<camera>, (B, C, H, W) float in [0, 1]
ACTION = "action"  # (B, K, A) action chunk of length K in a batch; (A,) per frame on disk
REWARD = "next.reward"
DONE = "next.done"
SUCCESS = "next.success"

# Bookkeeping columns every LeRobot v3.0 frame carries.
TIMESTAMP = "timestamp"
FRAME_INDEX = "frame_index"
EPISODE_INDEX = "episode_index"
INDEX = "index"
TASK_INDEX = "task_index"
BOOKKEEPING_KEYS = (TIMESTAMP, FRAME_INDEX, EPISODE_INDEX, INDEX, TASK_INDEX)

# Keys that exist only in batches.
TASK = "task"  # str: the canonical instruction of the frame's task
INSTRUCTION = "instruction"  # str: the task or, when training asks for it, a random paraphrase
ACTION_IS_PAD = "action_is_pad"  # (B, K) bool, True where the chunk ran past the episode end
CONTEXT_PREFIX = "context."  # context.observation.images.<camera>: the episode's first frame


def image_key(camera: str) -> str:
    """``observation.images.<camera>``."""
    return f"{OBS_IMAGES}.{camera}"


def context_key(key: str) -> str:
    """Key of the episode's first frame of feature ``key`` (HyperVLA context), e.g.
    ``context.observation.images.corner``."""
    return CONTEXT_PREFIX + key


FEATURES_PREFIX = "features."
"""features.<key>.tokens (B, N, D) / features.<key>.pooled (B, D): a frozen vision encoder's output for the frames
under <key> (a camera, or its context key), cached by the trainer (``vla.features``) instead of the frames."""


def feature_keys(key: str) -> tuple[str, str]:
    """The batch keys of the cached (tokens, pooled) features of the frames under ``key``."""
    return f"{FEATURES_PREFIX}{key}.tokens", f"{FEATURES_PREFIX}{key}.pooled"


def is_image_key(key: str) -> bool:
    return key.startswith(OBS_IMAGES + ".")


# ---- locomotion observations (shared by the envs, policies, trainers and teacher datasets) ----

OBS_PROPRIO = "proprioceptive"  # (L, S) float32 per-limb state
OBS_CONTEXT = "context"  # (L, C) float32 morphology context (scaled to [-1, 1] with ContextBounds)
OBS_LIMB_MASK = "limb_mask"  # (L,) bool real limbs
OBS_STATE_MASK = "state_mask"  # (L, S) bool state elements that carry data
OBS_ACTION_MASK = "action_mask"  # (L * J,) bool action slots that drive a motor
OBS_HEIGHTMAP = "heightmap"  # (1410,) float32 terrain heights around the torso (VT, obstacles)

OBS_KEYS = (OBS_PROPRIO, OBS_CONTEXT, OBS_LIMB_MASK, OBS_STATE_MASK, OBS_ACTION_MASK, OBS_HEIGHTMAP)

REWARD_PREFIX = "reward/"


def reward_key(term: str) -> str:
    """``reward/<term>``: the info key of one reward term."""
    return REWARD_PREFIX + term
