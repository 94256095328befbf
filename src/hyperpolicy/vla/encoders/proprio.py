"""Proprioception as one token: the end-effector position and gripper state through a linear layer."""

from __future__ import annotations

import torch
from torch import nn


class ProprioTokenizer(nn.Module):
    """state (B, S) -> one token (B, 1, D). The state is normalised by the policy before it arrives."""

    def __init__(self, state_dim: int, dim: int):
        super().__init__()
        self.proj = nn.Linear(state_dim, dim)

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return self.proj(state)[:, None, :]  # (B, 1, D)
