"""A pre-LN Transformer encoder over tokens with key-padding masks and optional external q/k.

``TransformerEncoder(x, key_padding_mask, qk=None)``: with ``qk`` given, every layer computes its
queries and keys from ``qk`` (layer-normed per layer) and its values from the running token stream
``x``. This is ModuMorph's fixed attention: the attention pattern depends on morphology only and
can be computed once per robot (``attention_weights``).

Padded tokens are skipped (``packed``, the default when a batch has padding): every per-token layer
(LayerNorms, q/k/v/o projections, feed-forward) runs on the N real tokens only, ``(N, D)``, and only
the attention product sees the padded ``(B, h, L, L)`` layout. The real tokens' outputs are those of
the padded computation (padded keys are masked out either way); padded tokens come out as 0. With
robots of 8 limbs padded to 12 this skips a third of the work (docs/design.md, "Transformer
throughput").
"""

from __future__ import annotations

import contextlib
import contextvars
import math

import torch
import torch.nn.functional as F
from torch import nn

_PACK = contextvars.ContextVar("hyperpolicy_pack_padded_tokens", default=True)


@contextlib.contextmanager
def padded_tokens():
    """Within this block encoders compute every token, padding included (the thesis' FLOP convention:
    cost tables count all ``max_limbs`` tokens, and eager latency is then timed on the same basis as ONNX)."""
    token = _PACK.set(False)
    try:
        yield
    finally:
        _PACK.reset(token)


class Packing:
    """The real tokens of a padded batch: ``pad`` (B, L), True where padded -> flat indices (N,) of the
    N real tokens, to move per-token tensors between the padded (B, L, D) and packed (N, D) layouts."""

    def __init__(self, pad: torch.Tensor):
        self.B, self.L = pad.shape
        self.pad = pad
        self.index = (~pad).flatten().nonzero().squeeze(1)  # (N,)

    def pack(self, x: torch.Tensor) -> torch.Tensor:
        """(B, L, D) -> (N, D)."""
        return x.reshape(self.B * self.L, x.shape[-1]).index_select(0, self.index)

    def unpack(self, x: torch.Tensor) -> torch.Tensor:
        """(N, D) -> (B, L, D), zeros at padded tokens."""
        return x.new_zeros(self.B * self.L, x.shape[-1]).index_copy(0, self.index, x).view(self.B, self.L, -1)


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
        return self._softmax(q, k, key_padding_mask)

    def _softmax(self, q: torch.Tensor, k: torch.Tensor, key_padding_mask: torch.Tensor | None) -> torch.Tensor:
        """softmax(q k^T / sqrt(dh)) over unpadded keys: q, k (B, h, L, dh) -> (B, h, L, L)."""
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

    def forward_packed(self, x: torch.Tensor, packing: Packing, qk: torch.Tensor | None = None,
                       attn: torch.Tensor | None = None) -> torch.Tensor:
        """``forward`` on packed real tokens x (N, D). Self-attention when ``qk`` and ``attn`` are None
        (one fused q/k/v projection); else ``attn`` (B, h, L, L) or padded external ``qk`` (B, L, Dq).
        Returns (N, D)."""
        B, L, D = packing.B, packing.L, x.shape[-1]
        if attn is None and qk is None:
            w = torch.cat([self.q.weight, self.k.weight, self.v.weight])  # (3D, D)
            b = torch.cat([self.q.bias, self.k.bias, self.v.bias])
            qkv = packing.unpack(F.linear(x, w, b)).view(B, L, 3, self.h, self.dh).permute(2, 0, 3, 1, 4)
            q, k, v = qkv[0], qkv[1], qkv[2]  # (B, h, L, dh) each
            attn = self._softmax(q, k, packing.pad)  # (B, h, L, L)
        else:
            if attn is None:
                attn = self.attention_weights(qk, packing.pad)  # (B, h, L, L)
            v = packing.unpack(self.v(x)).view(B, L, self.h, self.dh).transpose(1, 2)  # (B, h, L, dh)
        if self.training and self.dropout > 0:
            attn = F.dropout(attn, self.dropout)
        y = packing.pack((attn @ v).transpose(1, 2).reshape(B, L, D))  # (N, D)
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

    def forward_packed(self, x: torch.Tensor, packing: Packing, qk=None, attn=None) -> torch.Tensor:
        """``forward`` on packed real tokens x (N, D); ``qk`` padded (B, L, Dq) or None. Returns (N, D)."""
        h = self.ln1(x)
        x = x + self.drop(self.attn.forward_packed(h, packing, None if qk is None else self.ln_qk(qk), attn))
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
                qk: torch.Tensor | None = None, attn: list[torch.Tensor] | None = None,
                packed: bool | None = None) -> torch.Tensor:
        """x (B, L, D); key_padding_mask (B, L) True where padded; qk (B, L, Dq). Returns (B, L, D).

        ``packed``: skip padded tokens (default: when the batch has padding, outside ``padded_tokens()``
        and when the graph is not being traced for export); their outputs are then 0 instead of the values
        the padded computation gives."""
        if self.external_qk and qk is None and attn is None:
            raise ValueError("this encoder uses fixed attention: pass qk (context embeddings) or attn")
        if packed is None:
            packed = (key_padding_mask is not None and _PACK.get() and not torch.jit.is_tracing()
                      and not torch.onnx.is_in_onnx_export() and bool(key_padding_mask.any()))
        if packed:
            packing = Packing(key_padding_mask)
            x = packing.pack(x)  # (N, D)
            for i, layer in enumerate(self.layers):
                x = layer.forward_packed(x, packing, qk, None if attn is None else attn[i])
            return packing.unpack(self.ln(x))  # (B, L, D)
        for i, layer in enumerate(self.layers):
            x = layer(x, key_padding_mask, qk, None if attn is None else attn[i])
        return self.ln(x)
