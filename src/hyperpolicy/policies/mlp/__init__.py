"""MLP policies: the single-robot MLP (thesis 3x256) and the multi-robot MLP (zero-padded limbs with
context concatenated to each limb's input)."""

from hyperpolicy.policies.mlp.model import MLPConfig, MultiRobotMLPConfig, build_mlp

__all__ = ["MLPConfig", "MultiRobotMLPConfig", "build_mlp"]
