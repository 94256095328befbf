"""The simulator state in place of the camera frame (the benchmark's ``--obs state`` variant).

:class:`StateEncoder` has the vision encoders' interface (``tokens (B, N, D), pooled (B, D)``), so every VLA
policy runs unchanged on it: the full Meta-World observation (39-D: hand, gripper, object poses, the previous
step's copy and the goal) is standardised with the dataset's statistics, then an MLP maps it to N tokens.
HyperVLA's hypernetwork reads the pooled token of the episode's first state instead of the first image's class
token. Shapes: B batch, E state width, N tokens, D width.
"""

from __future__ import annotations

import torch
from torch import nn

STD_FLOOR = 1e-2
"""Smallest standard deviation used (Meta-World's unused object slots are constant in the demonstrations)."""
CLIP = 10.0
"""Standardised values are clipped to +- this (a constant training feature that moves at evaluation)."""


class StateEncoder(nn.Module):
    """``forward(state (B, E) raw) -> (tokens (B, N, D), pooled (B, D))``; ``set_stats`` takes the mean and std."""

    def __init__(self, state_dim: int = 39, dim: int = 64, num_tokens: int = 4, hidden: int = 256):
        super().__init__()
        if min(state_dim, dim, num_tokens, hidden) <= 0:
            raise ValueError(f"StateEncoder: widths must be positive (state_dim {state_dim}, dim {dim}, "
                             f"num_tokens {num_tokens}, hidden {hidden})")
        self.state_dim, self.dim, self.num_tokens, self.image_size = state_dim, dim, num_tokens, 0
        self.register_buffer("mean", torch.zeros(state_dim))
        self.register_buffer("std", torch.ones(state_dim))
        self.net = nn.Sequential(nn.Linear(state_dim, hidden), nn.GELU(), nn.Linear(hidden, hidden), nn.GELU(),
                                 nn.Linear(hidden, num_tokens * dim))

    def set_stats(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        if mean.shape != (self.state_dim,) or std.shape != (self.state_dim,):
            raise ValueError(f"StateEncoder.set_stats: expected ({self.state_dim},) mean and std, got "
                             f"{tuple(mean.shape)} and {tuple(std.shape)}")
        self.mean.copy_(mean)
        self.std.copy_(std.clamp_min(STD_FLOOR))

    def forward(self, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if state.dim() != 2 or state.shape[1] != self.state_dim:
            raise ValueError(f"StateEncoder: expected a (B, {self.state_dim}) state, got {tuple(state.shape)}")
        B = state.shape[0]
        x = ((state.float() - self.mean) / self.std).clamp(-CLIP, CLIP)  # (B, E)
        tokens = self.net(x).view(B, self.num_tokens, self.dim)  # (B, N, D)
        return tokens, tokens.mean(1)
