"""Target layers that run on generated (batched) parameters, and grouping a batch by robot.

A target network (hypnettorch's contract) lists ``param_shapes`` and takes ``forward(x, params)``;
parameters carry a leading batch dimension (one set per robot or task), inputs are ``(N, ..., in)``
with the same leading N. Per-limb targets (``LimbLinear``) have one tensor per limb.

A training batch holds many samples of few robots. ``group_by_robot`` finds the robots of a batch
(identical context and limb mask), so that a hypernetwork generates once per robot, and
``RobotGroups.pad`` / ``unpad`` move the samples into ``(U, C, ...)`` blocks (U robots, C samples
per robot at most) so that a target runs on U parameter sets without one copy per sample.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cached_property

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

    ``param_shapes`` names tensors ``{prefix}{i}.weight`` (out, in) and ``{prefix}{i}.bias`` (out,).
    Their init (what Bias-HyperInit draws) is an ``nn.Linear``'s by default, or ``weight_init`` /
    ``bias_init`` (``ParamSpec`` init names). ``last_activation``: activation after the last layer too.
    """

    def __init__(self, sizes: Sequence[int], activation: type[nn.Module] = nn.ReLU, *, last_activation: bool = False,
                 prefix: str = "l", weight_init: str = "kaiming_uniform", bias_init: str = "linear_bias"):
        super().__init__()
        if len(sizes) < 2 or min(sizes) <= 0:
            raise ValueError(f"TargetMLP: sizes must list >= 2 positive widths, got {list(sizes)}")
        self.sizes, self.prefix, self.last_activation = list(sizes), prefix, last_activation
        self.weight_init, self.bias_init = weight_init, bias_init
        self.act = activation()

    @property
    def param_shapes(self) -> dict[str, ParamSpec]:
        shapes = {}
        for i, (a, b) in enumerate(zip(self.sizes[:-1], self.sizes[1:])):
            shapes[f"{self.prefix}{i}.weight"] = ParamSpec((b, a), self.weight_init)
            shapes[f"{self.prefix}{i}.bias"] = ParamSpec((b,), self.bias_init, fan_in=a)
        return shapes

    def forward(self, x: torch.Tensor, params: dict[str, torch.Tensor]) -> torch.Tensor:
        """x (N, ..., in); params {name: (N, *shape)}. Returns (N, ..., out)."""
        n = len(self.sizes) - 1
        for i in range(n):
            x = batched_linear(x, params[f"{self.prefix}{i}.weight"], params[f"{self.prefix}{i}.bias"])
            if i < n - 1 or self.last_activation:
                x = self.act(x)
        return x


class LimbLinear(nn.Module):
    """A linear layer with its own generated weights per limb (ModuMorph's HN embedding and decoder).

    ``param_shapes`` is one limb's: ``weight`` (out, in) and ``bias`` (out,), with an ``nn.Linear``'s
    init; ``forward`` takes them for every limb: weight (N, L, out, in), bias (N, L, out).
    """

    def __init__(self, in_dim: int, out_dim: int):
        super().__init__()
        self.in_dim, self.out_dim = in_dim, out_dim

    @property
    def param_shapes(self) -> dict[str, ParamSpec]:
        return {"weight": ParamSpec((self.out_dim, self.in_dim)),
                "bias": ParamSpec((self.out_dim,), "linear_bias", fan_in=self.in_dim)}

    def forward(self, x: torch.Tensor, params: dict[str, torch.Tensor]) -> torch.Tensor:
        """x (N, L, in) or (N, C, L, in): N parameter sets, C samples each. Returns (N, [C,] L, out)."""
        w, b = params["weight"], params["bias"]  # (N, L, out, in), (N, L, out)
        if x.dim() == 3:
            return torch.einsum("bli,bloi->blo", x, w) + b
        return torch.einsum("ucli,uloi->uclo", x, w) + b[:, None]


class RobotGroups:
    """The samples of a batch grouped by robot: ``inverse`` (B,) gives each sample's robot in [0, U),
    ``first`` (U,) (when known) one sample of each robot."""

    def __init__(self, inverse: torch.Tensor, num_robots: int, first: torch.Tensor | None = None):
        self.inverse, self.num_robots, self.first = inverse, num_robots, first

    @cached_property
    def _layout(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, int]:
        B = self.inverse.shape[0]
        counts = torch.bincount(self.inverse, minlength=self.num_robots)  # (U,)
        order = torch.argsort(self.inverse, stable=True)  # samples sorted by robot
        rob = self.inverse[order]
        rank = torch.arange(B) - (torch.cumsum(counts, 0) - counts)[rob]  # position inside its robot's group
        return order, rob, rank, int(counts.max())

    def pad(self, x: torch.Tensor) -> torch.Tensor:
        """Samples (B, ...) -> zero-padded per-robot blocks (U, C, ...)."""
        order, rob, rank, C = self._layout
        out = x.new_zeros(self.num_robots, C, *x.shape[1:])
        out[rob, rank] = x[order]
        return out

    def unpad(self, y: torch.Tensor) -> torch.Tensor:
        """Per-robot blocks (U, C, ...) -> samples (B, ...) in the batch's order."""
        order, rob, rank, _ = self._layout
        out = y.new_empty(self.inverse.shape[0], *y.shape[2:])
        out[order] = y[rob, rank]
        return out


def group_by_robot(context: torch.Tensor, limb_mask: torch.Tensor) -> RobotGroups:
    """Group a batch by robot: samples with identical context (B, L, C) and limb mask (B, L) are one
    robot. Robots are numbered in ``torch.unique``'s (sorted) order; ``first`` is each one's first sample."""
    B = context.shape[0]
    key = torch.cat([context.reshape(B, -1), limb_mask.to(context.dtype)], dim=1)  # (B, L*C + L)
    uniq, inverse = torch.unique(key, dim=0, return_inverse=True)
    first = torch.full((len(uniq),), B, dtype=torch.long)
    first.scatter_reduce_(0, inverse, torch.arange(B), reduce="amin")
    return RobotGroups(inverse, len(uniq), first)
