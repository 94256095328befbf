"""A pre-LN Transformer encoder over tokens with key-padding masks and optional external q/k.

``TransformerEncoder(x, key_padding_mask, qk=None)``: with ``qk`` given, every layer computes its
queries and keys from ``qk`` (layer-normed per layer) and its values from the running token stream
``x``. This is ModuMorph's fixed attention: the attention pattern depends on morphology only and
can be computed once per robot (``attention_weights``).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


class MultiHeadAttention(nn.Module):
    def __init__(self, d_model: int, n_heads: int, dropout: float = 0.0, qk_dim: int | None = None):
        super().__init__()
        if d_model % n_heads:
            raise ValueError(f"d_model {d_model} must be divisible by n_heads {n_heads}")
        self.h, self.dh = n_heads, d_model // n_heads
        qk_dim = qk_dim or d_model
        self.q = nn.Linear(qk_dim, d_model)
        self.k = nn.Linear(qk_dim, d_model)
        self.v = nn.Linear(d_model, d_model)
        self.o = nn.Linear(d_model, d_model)
        self.dropout = dropout

    def attention_weights(self, qk: torch.Tensor, key_padding_mask: torch.Tensor | None) -> torch.Tensor:
        """Softmax attention of (B, L, Dq) queries/keys. Returns (B, h, L, L)."""
        B, L, _ = qk.shape
        q = self.q(qk).view(B, L, self.h, self.dh).transpose(1, 2)  # (B, h, L, dh)
        k = self.k(qk).view(B, L, self.h, self.dh).transpose(1, 2)  # (B, h, L, dh)
        scores = q @ k.transpose(-1, -2) / math.sqrt(self.dh)  # (B, h, L, L)
        if key_padding_mask is not None:  # True = padded
            scores = scores.masked_fill(key_padding_mask[:, None, None, :], float("-inf"))
        return scores.softmax(-1)

    def forward(self, x: torch.Tensor, qk: torch.Tensor, key_padding_mask: torch.Tensor | None = None,
                attn: torch.Tensor | None = None) -> torch.Tensor:
        B, L, D = x.shape
        if attn is None:
            attn = self.attention_weights(qk, key_padding_mask)  # (B, h, L, L)
        if self.training and self.dropout > 0:
            attn = F.dropout(attn, self.dropout)
        v = self.v(x).view(B, L, self.h, self.dh).transpose(1, 2)  # (B, h, L, dh)
        y = (attn @ v).transpose(1, 2).reshape(B, L, D)  # (B, L, D)
        return self.o(y)


class EncoderLayer(nn.Module):
    def __init__(self, d_model: int, n_heads: int, d_ff: int, dropout: float = 0.0, qk_dim: int | None = None):
        super().__init__()
        self.ln1 = nn.LayerNorm(d_model)
        self.ln_qk = nn.LayerNorm(qk_dim) if qk_dim else None
        self.attn = MultiHeadAttention(d_model, n_heads, dropout, qk_dim)
        self.ln2 = nn.LayerNorm(d_model)
        self.ff = nn.Sequential(nn.Linear(d_model, d_ff), nn.ReLU(), nn.Linear(d_ff, d_model))
        self.drop = nn.Dropout(dropout)

    def qk_input(self, h: torch.Tensor, qk: torch.Tensor | None) -> torch.Tensor:
        return self.ln_qk(qk) if qk is not None else h

    def forward(self, x, key_padding_mask=None, qk=None, attn=None):
        h = self.ln1(x)
        x = x + self.drop(self.attn(h, self.qk_input(h, qk), key_padding_mask, attn))
        return x + self.drop(self.ff(self.ln2(x)))


class TransformerEncoder(nn.Module):
    """Pre-LN encoder: ``n_layers`` x (LN -> MHA -> residual, LN -> FF -> residual) -> final LN.

    ``qk_dim``: width of external queries/keys (fixed attention); ``None`` for self-attention.
    """

    def __init__(self, d_model: int, n_layers: int, n_heads: int, d_ff: int, dropout: float = 0.0,
                 qk_dim: int | None = None):
        super().__init__()
        self.layers = nn.ModuleList(EncoderLayer(d_model, n_heads, d_ff, dropout, qk_dim) for _ in range(n_layers))
        self.ln = nn.LayerNorm(d_model)
        self.external_qk = qk_dim is not None

    def attention_weights(self, qk: torch.Tensor, key_padding_mask: torch.Tensor | None) -> list[torch.Tensor]:
        """Per-layer attention from external q/k only (fixed attention). Each (B, h, L, L)."""
        if not self.external_qk:
            raise ValueError("attention_weights needs an encoder built with qk_dim (fixed attention)")
        return [layer.attn.attention_weights(layer.ln_qk(qk), key_padding_mask) for layer in self.layers]

    def forward(self, x: torch.Tensor, key_padding_mask: torch.Tensor | None = None,
                qk: torch.Tensor | None = None, attn: list[torch.Tensor] | None = None) -> torch.Tensor:
        """x (B, L, D); key_padding_mask (B, L) True where padded; qk (B, L, Dq). Returns (B, L, D)."""
        if self.external_qk and qk is None and attn is None:
            raise ValueError("this encoder uses fixed attention: pass qk (context embeddings) or attn")
        for i, layer in enumerate(self.layers):
            x = layer(x, key_padding_mask, qk, None if attn is None else attn[i])
        return self.ln(x)
