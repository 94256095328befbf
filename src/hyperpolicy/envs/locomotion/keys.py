"""Observation keys of the locomotion environments (shared with policies and datasets).

Shapes per robot (the batched env adds a leading N): L limbs, J joint slots, S state, C context.
"""

from __future__ import annotations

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
