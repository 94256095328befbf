"""The hypernetwork output head shared by ModuMorph, HyperDistill, HyperVLA and HyperLoRA.

A target network declares ``param_shapes`` (name -> shape, hypnettorch-style); ``HyperHead`` maps a
context embedding ``(B, E)`` to a dict of batched tensors ``{name: (B, *shape)}`` with one linear
head per tensor. Options:

- ``bias_hyperinit`` (Beck et al. 2023): head weights are 0 and head biases are drawn like the
  target layer's own initialisation, so at step 0 every context generates the same parameters (a
  shared-weight network) and diversity grows with training.
- ``normalize_context``: divide the embedding by sqrt(E) before the heads, so that updates of the
  generated parameters keep the scale of direct training (HyperVLA).
- ``chunks``: heads shared across ``n`` chunks (layers, limbs...) of identically shaped tensors,
  selected by a learned index embedding concatenated to the context: one head generates the
  tensors of every chunk, returned as ``(B, n, *shape)``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class ParamSpec:
    """One generated tensor: its shape and how the equivalent directly-trained layer initialises it.

    ``init``: ``"kaiming_uniform"`` (PyTorch ``nn.Linear`` weight), ``"linear_bias"`` (PyTorch
    ``nn.Linear`` bias, U(-1/sqrt(fan_in), 1/sqrt(fan_in))), ``"normal"`` (N(0, 1/fan_in), the
    HyperDistill head init), ``"zeros"`` or ``"ones"``. ``fan_in`` defaults to the last dimension.
    """

    shape: tuple[int, ...]
    init: str = "kaiming_uniform"
    fan_in: int | None = None

    @property
    def numel(self) -> int:
        return math.prod(self.shape)

    def sample(self, generator: torch.Generator | None = None) -> torch.Tensor:
        """A tensor of ``shape`` drawn from this spec's init distribution."""
        fan_in = self.fan_in or self.shape[-1]
        if self.init in ("kaiming_uniform", "linear_bias"):
            # nn.Linear: weight kaiming_uniform(a=sqrt(5)) == U(-1/sqrt(fan_in), 1/sqrt(fan_in)); same bound for bias
            bound = 1.0 / math.sqrt(fan_in)
            return (torch.rand(self.shape, generator=generator) * 2 - 1) * bound
        if self.init == "normal":
            return torch.randn(self.shape, generator=generator) / math.sqrt(fan_in)
        if self.init == "zeros":
            return torch.zeros(self.shape)
        if self.init == "ones":
            return torch.ones(self.shape)
        raise ValueError(f"ParamSpec: unknown init '{self.init}'")


def as_spec(s: ParamSpec | tuple[int, ...]) -> ParamSpec:
    return s if isinstance(s, ParamSpec) else ParamSpec(tuple(s))


class HyperHead(nn.Module):
    """Generate named parameter tensors from a context embedding.

    Args:
        embed_dim: E, width of the context embedding.
        param_shapes: name -> ParamSpec (or plain shape) of every generated tensor (one chunk's).
        bias_hyperinit: head weights 0, head biases drawn like the target init.
        normalize_context: scale the embedding by 1/sqrt(E) before the heads.
        chunks: if > 1, every head is shared by ``chunks`` chunks selected by an index embedding of
            width ``index_dim``; outputs get a chunk dimension.
    """

    def __init__(self, embed_dim: int, param_shapes: Mapping[str, ParamSpec | tuple[int, ...]], *,
                 bias_hyperinit: bool = True, normalize_context: bool = False, chunks: int = 1,
                 index_dim: int = 16, generator: torch.Generator | None = None):
        super().__init__()
        if embed_dim <= 0 or chunks <= 0:
            raise ValueError(f"HyperHead: embed_dim ({embed_dim}) and chunks ({chunks}) must be positive")
        self.specs = {k: as_spec(v) for k, v in param_shapes.items()}
        if not self.specs:
            raise ValueError("HyperHead: param_shapes is empty")
        self.embed_dim, self.chunks = embed_dim, chunks
        self.normalize_context = normalize_context
        in_dim = embed_dim
        if chunks > 1:
            self.index_embedding = nn.Embedding(chunks, index_dim)
            in_dim += index_dim
        # nn.ModuleDict keys may not contain "."
        self.heads = nn.ModuleDict({k.replace(".", "__"): nn.Linear(in_dim, s.numel) for k, s in self.specs.items()})
        if bias_hyperinit:
            with torch.no_grad():
                for k, s in self.specs.items():
                    head = self.heads[k.replace(".", "__")]
                    head.weight.zero_()
                    head.bias.copy_(s.sample(generator).reshape(-1))

    @property
    def num_generated(self) -> int:
        """P: generated parameters per context (all chunks)."""
        return self.chunks * sum(s.numel for s in self.specs.values())

    def forward(self, context: torch.Tensor) -> dict[str, torch.Tensor]:
        """context (B, E) -> {name: (B, *shape)} or, with chunks, {name: (B, n, *shape)}."""
        if context.dim() != 2 or context.shape[1] != self.embed_dim:
            raise ValueError(f"HyperHead: expected context (B, {self.embed_dim}), got {tuple(context.shape)}")
        B = context.shape[0]
        if self.normalize_context:
            context = context / math.sqrt(self.embed_dim)
        if self.chunks > 1:
            idx = self.index_embedding.weight  # (n, index_dim)
            context = torch.cat([context[:, None, :].expand(B, self.chunks, -1),
                                 idx[None].expand(B, -1, -1)], dim=-1)  # (B, n, E + index_dim)
        out = {}
        for k, s in self.specs.items():
            flat = self.heads[k.replace(".", "__")](context)  # (B, P_k) or (B, n, P_k)
            out[k] = flat.reshape(*flat.shape[:-1], *s.shape)
        return out
