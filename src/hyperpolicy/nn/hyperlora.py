"""HyperLoRA's generator: per-layer context tokens -> the LoRA adapters of every target layer.

The HyperLoRA hypernetwork (thesis ch. 9) runs a Transformer over the instruction tokens plus one learned
token per target layer; this module is its output stage. Layer ``l``'s output token (d) goes through
the ``HyperHead`` shared by all target layers of the same shape (the two MLP layers of a Transformer
block have two shapes, (D, 4D) and (4D, D), so a VLA has two HyperHeads, each with an A and a B head)
and becomes that layer's ``A`` (R, in) and ``B`` (out, R), batched over the B tasks/samples.

Initialisation is Bias-HyperInit (``nn.hyper``): head weights are 0, the ``A`` head's bias is drawn like
PEFT's ``A`` (U(-1/sqrt(in), 1/sqrt(in))) and the ``B`` head's bias is 0, so every context generates
``B = 0`` exactly and the adapted model equals its base at step 0. The ``B`` heads get gradient at once
(through ``A x``), the ``A`` heads once ``B`` is nonzero, as with static LoRA.

Shape legend: B batch (tasks or samples), R LoRA rank, E token width (d).
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import nn

from hyperpolicy.nn.hyper import HyperHead, ParamSpec
from hyperpolicy.nn.lora import LoRALinear, check_rank, lora_layers


class LoRAGenerator(nn.Module):
    """Generate the LoRA adapters of ``layers`` from one context token per layer.

    Args:
        layers: target layer path -> (in_features, out_features), in token order.
        rank: R.
        embed_dim: E, width of the per-layer tokens.
        normalize_context: divide the tokens by sqrt(E) before the heads (HyperVLA's HN normalisation).
    """

    def __init__(self, layers: Mapping[str, tuple[int, int]], rank: int, embed_dim: int, *,
                 normalize_context: bool = False, generator: torch.Generator | None = None):
        super().__init__()
        check_rank(rank, "LoRAGenerator")
        if not layers:
            raise ValueError("LoRAGenerator: no target layers")
        for p, shape in layers.items():
            if len(tuple(shape)) != 2 or min(shape) <= 0:
                raise ValueError(f"LoRAGenerator: layer '{p}' has shape {tuple(shape)}, expected positive "
                                 f"(in_features, out_features)")
        self.paths = list(layers)
        self.shapes = {p: (int(i), int(o)) for p, (i, o) in layers.items()}
        self.rank, self.embed_dim = rank, embed_dim
        groups: dict[tuple[int, int], list[int]] = {}
        for idx, p in enumerate(self.paths):
            groups.setdefault(self.shapes[p], []).append(idx)
        self.groups = list(groups.items())  # [((in, out), [token indices])]
        self.heads = nn.ModuleList(
            HyperHead(embed_dim, {"A": ParamSpec((rank, i), "kaiming_uniform"), "B": ParamSpec((o, rank), "zeros")},
                      bias_hyperinit=True, normalize_context=normalize_context, generator=generator)
            for (i, o), _ in self.groups)

    @classmethod
    def for_model(cls, model: nn.Module, embed_dim: int, *, normalize_context: bool = False,
                  generator: torch.Generator | None = None) -> LoRAGenerator:
        """A generator for every LoRA layer of ``model`` (``inject_lora(..., static=False)``), at their rank."""
        layers: dict[str, LoRALinear] = lora_layers(model)
        if not layers:
            raise ValueError(f"LoRAGenerator.for_model: {type(model).__name__} has no LoRA layers (inject_lora first)")
        ranks = {m.rank for m in layers.values()}
        if len(ranks) > 1:
            raise ValueError(f"LoRAGenerator.for_model: LoRA layers have different ranks {sorted(ranks)}")
        return cls({p: (m.in_features, m.out_features) for p, m in layers.items()}, ranks.pop(), embed_dim,
                   normalize_context=normalize_context, generator=generator)

    @property
    def n_layers(self) -> int:
        return len(self.paths)

    @property
    def num_generated(self) -> int:
        """P: generated adapter parameters per context (all layers)."""
        return sum(self.rank * (i + o) for i, o in self.shapes.values())

    def forward(self, tokens: torch.Tensor) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
        """tokens (B, n_layers, E) -> {path: (A (B, R, in), B (B, out, R))}, ready for ``per_sample_adapters``."""
        if tokens.dim() != 3 or tokens.shape[1:] != (self.n_layers, self.embed_dim):
            raise ValueError(f"LoRAGenerator: expected tokens (B, {self.n_layers}, {self.embed_dim}), "
                             f"got {tuple(tokens.shape)}")
        n = tokens.shape[0]
        out: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}
        for ((i, o), idx), head in zip(self.groups, self.heads):
            ctx = tokens[:, idx, :].reshape(n * len(idx), self.embed_dim)  # (B * n_g, E)
            gen = head(ctx)
            a = gen["A"].reshape(n, len(idx), self.rank, i)  # (B, n_g, R, in)
            b = gen["B"].reshape(n, len(idx), o, self.rank)  # (B, n_g, out, R)
            for j, t in enumerate(idx):
                out[self.paths[t]] = (a[:, j], b[:, j])
        return {p: out[p] for p in self.paths}
