"""numpy <-> torch for observation batches, in one place."""

from __future__ import annotations

import numpy as np
import torch


def to_torch(batch: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    """{key: array} -> {key: tensor} sharing memory where the array is contiguous (a copy otherwise)."""
    return {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in batch.items()}
