"""Parameter and FLOPs accounting.

Analytic counting follows thesis B.2.2: a linear layer of M inputs and N outputs costs 2·M·N FLOPs
per input row (multiply + add); activations, norms and biases are ignored. ``measured_flops`` runs
a module under ``torch.utils.flop_counter.FlopCounterMode`` (which counts matmuls the same way) to
cross-check the analytic numbers.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from torch import nn
from torch.utils.flop_counter import FlopCounterMode


def linear_flops(m: int, n: int, rows: int = 1) -> int:
    return 2 * m * n * rows


def mlp_flops(sizes: Sequence[int], rows: int = 1) -> int:
    """FLOPs of an MLP with widths ``sizes`` applied to ``rows`` inputs."""
    return sum(linear_flops(a, b, rows) for a, b in zip(sizes[:-1], sizes[1:]))


def count_params(module: nn.Module, trainable_only: bool = False) -> int:
    return sum(p.numel() for p in module.parameters() if p.requires_grad or not trainable_only)


def measured_flops(fn: Callable[[], object]) -> int:
    """Total FLOPs torch counts while running ``fn()`` (no gradients)."""
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        fn()
    return int(counter.get_total_flops())
