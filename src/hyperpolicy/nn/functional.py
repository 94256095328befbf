"""Target layers that run on generated (batched) parameters.

A target network lists ``param_shapes`` and takes ``forward(x, params)``; parameters carry a
leading batch dimension B (one set per robot or task), inputs are ``(B, ..., in)``.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from hyperpolicy.nn.hyper import ParamSpec


def batched_linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None = None) -> torch.Tensor:
    """y = x W^T + b with per-batch W.

    x: (B, ..., in); weight: (B, out, in); bias: (B, out). Returns (B, ..., out).
    """
    B = x.shape[0]
    if weight.shape[0] != B:
        raise ValueError(f"batched_linear: {B} inputs but {weight.shape[0]} weight sets")
    lead = x.shape[1:-1]
    y = torch.bmm(x.reshape(B, -1, x.shape[-1]), weight.transpose(1, 2))  # (B, N, out)
    if bias is not None:
        y = y + bias[:, None, :]
    return y.reshape(B, *lead, weight.shape[1])


class TargetMLP(nn.Module):
    """An MLP whose weights are all generated: ``sizes`` = [in, h1, ..., out].

    ``param_shapes`` names tensors ``l{i}.weight`` (out, in) and ``l{i}.bias`` (out,), with the
    init of an ``nn.Linear`` of the same size (used by Bias-HyperInit).
    """

    def __init__(self, sizes: Sequence[int], activation: type[nn.Module] = nn.ReLU):
        super().__init__()
        if len(sizes) < 2 or min(sizes) <= 0:
            raise ValueError(f"TargetMLP: sizes must list >= 2 positive widths, got {list(sizes)}")
        self.sizes = list(sizes)
        self.act = activation()

    @property
    def param_shapes(self) -> dict[str, ParamSpec]:
        shapes = {}
        for i, (a, b) in enumerate(zip(self.sizes[:-1], self.sizes[1:])):
            shapes[f"l{i}.weight"] = ParamSpec((b, a), "kaiming_uniform")
            shapes[f"l{i}.bias"] = ParamSpec((b,), "linear_bias", fan_in=a)
        return shapes

    def forward(self, x: torch.Tensor, params: dict[str, torch.Tensor]) -> torch.Tensor:
        n = len(self.sizes) - 1
        for i in range(n):
            x = batched_linear(x, params[f"l{i}.weight"], params[f"l{i}.bias"])
            if i < n - 1:
                x = self.act(x)
        return x
