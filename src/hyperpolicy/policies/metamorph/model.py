"""MetaMorph: shared linear embedding of [state, context] per limb (x sqrt(d)), optional learned
positional embedding + embedding dropout, pre-LN Transformer encoder with key-padding masks,
optional height-map MLP concatenated to every token, shared linear decoder per limb.

The same network class serves ModuMorph (:mod:`hyperpolicy.policies.modumorph`), which swaps the
shared embedding/decoder for hypernetwork-generated per-limb ones and can fix the attention.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from hyperpolicy.keys import OBS_CONTEXT
from hyperpolicy.nn.hyper import HyperHead, ParamSpec
from hyperpolicy.nn.transformer import TransformerEncoder
from hyperpolicy.policies.base import ActorCritic, Batch, LimbNetwork, PolicyConfig, mlp, token_inputs


@dataclass(frozen=True)
class MetaMorphConfig(PolicyConfig):
    """MetaMorph. Defaults are the thesis size (preset ``thesis``); ``cpu`` shrinks it."""

    d_model: int = 128
    """Token width d."""
    n_layers: int = 5
    n_heads: int = 2
    d_ff: int = 1024
    """Feed-forward width of each encoder layer."""
    pos_embedding: bool = True
    """Learned positional embedding per token index."""
    embed_dropout: float = 0.1
    """Dropout after the embedding (+PE)."""
    resample_dropout: bool = False
    """Reference behaviour (thesis A.3): roll out with dropout on, so PPO's update sees freshly
    resampled masks. False: roll out in eval mode (no dropout)."""
    heightmap_hidden: tuple[int, ...] = (64, 64)
    """Height-map encoder widths (used when heightmap_dim > 0)."""

    def __post_init__(self):
        super().__post_init__()
        if self.d_model % self.n_heads:
            raise ValueError(f"{type(self).__name__}: d_model {self.d_model} not divisible by n_heads {self.n_heads}")
        if not 0 <= self.embed_dropout < 1:
            raise ValueError(f"{type(self).__name__}.embed_dropout must be in [0, 1), got {self.embed_dropout}")
        object.__setattr__(self, "heightmap_hidden", tuple(self.heightmap_hidden))


@dataclass(frozen=True)
class MetaMorphStarConfig(MetaMorphConfig):
    """MetaMorph*: no positional embedding, no dropout (PPO KL early stopping is a trainer setting)."""

    pos_embedding: bool = False
    embed_dropout: float = 0.0


def unique_robots(obs: Batch, pad: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Group a batch by robot: identical (context, mask) rows are one robot.

    Returns (context of unique robots (U, L, C), their padding masks (U, L), inverse (B,) in [0, U)).
    """
    ctx = obs[OBS_CONTEXT]  # (B, L, C)
    B, L, C = ctx.shape
    key = torch.cat([ctx.reshape(B, -1), pad.to(ctx.dtype)], dim=1)  # (B, L*C + L)
    uniq, inverse = torch.unique(key, dim=0, return_inverse=True)  # (U, L*C + L), (B,)
    return uniq[:, : L * C].reshape(-1, L, C), uniq[:, L * C:].bool(), inverse


def grouped_linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor, inverse: torch.Tensor) -> torch.Tensor:
    """Per-robot, per-limb linear layer without materialising one weight copy per sample.

    x (B, L, i); weight (U, L, o, i); bias (U, L, o); inverse (B,). Returns (B, L, o).
    """
    U = weight.shape[0]
    if x.shape[0] <= 2 * U:  # nearly one robot per sample: a single batched einsum is cheapest
        return torch.einsum("bli,bloi->blo", x, weight[inverse]) + bias[inverse]
    # group the samples of each robot into a padded (U, C, L, i) block: one batched einsum for all robots
    B = x.shape[0]
    counts = torch.bincount(inverse, minlength=U)  # (U,)
    order = torch.argsort(inverse, stable=True)
    rob = inverse[order]
    rank = torch.arange(B) - (torch.cumsum(counts, 0) - counts)[rob]  # position inside the robot's group
    x_pad = x.new_zeros(U, int(counts.max()), *x.shape[1:])
    x_pad[rob, rank] = x[order]
    y = torch.einsum("ucli,uloi->uclo", x_pad, weight) + bias[:, None]  # (U, C, L, o)
    out = x.new_empty(B, x.shape[1], weight.shape[2])
    out[order] = y[rob, rank]
    return out


class TransformerLimbNet(LimbNetwork):
    """MetaMorph / MetaMorph* / ModuMorph network producing (B, L, out_dim).

    ``hn``: per-limb embedding and decoder generated from the limb's context (ModuMorph HN).
    ``fa``: queries/keys of every layer from a separate context encoder (ModuMorph fixed attention).
    """

    def __init__(self, cfg: MetaMorphConfig, out_dim: int, hn: bool = False, fa: bool = False,
                 hn_hidden: int = 128, fa_hidden: int = 128, hn_context_norm: bool = False):
        super().__init__()
        self.cfg, self.out_dim, self.hn, self.fa = cfg, out_dim, hn, fa
        d, token_dim = cfg.d_model, cfg.state_dim + cfg.context_dim
        self.dec_in = d + (cfg.heightmap_hidden[-1] if cfg.heightmap_dim else 0)
        if hn:
            self.hn_context = mlp([cfg.context_dim, hn_hidden, hn_hidden], last_activation=True)
            self.hn_head = HyperHead(hn_hidden, {
                "embed.weight": ParamSpec((d, token_dim)),
                "embed.bias": ParamSpec((d,), "linear_bias", fan_in=token_dim),
                "decoder.weight": ParamSpec((out_dim, self.dec_in)),
                "decoder.bias": ParamSpec((out_dim,), "linear_bias", fan_in=self.dec_in),
            }, bias_hyperinit=True, normalize_context=hn_context_norm)
        else:
            self.embed = nn.Linear(token_dim, d)
            self.decoder = nn.Linear(self.dec_in, out_dim)
        if fa:
            self.fa_context = mlp([cfg.context_dim, fa_hidden, fa_hidden, fa_hidden])
        self.pos_embedding = nn.Parameter(torch.randn(cfg.max_limbs, d) * 0.02) if cfg.pos_embedding else None
        self.drop = nn.Dropout(cfg.embed_dropout)
        self.encoder = TransformerEncoder(d, cfg.n_layers, cfg.n_heads, cfg.d_ff, 0.0, qk_dim=fa_hidden if fa else None)
        self.heightmap = (mlp([cfg.heightmap_dim, *cfg.heightmap_hidden], last_activation=True)
                          if cfg.heightmap_dim else None)

    def generate(self, obs: Batch, pad: torch.Tensor):
        """Per-robot quantities, computed once per unique robot in the batch: HN parameters
        {name: (U, L, ...)}, fixed-attention weights [(U, h, L, L)] per layer, and the inverse index."""
        ctx_u, pad_u, inverse = unique_robots(obs, pad)
        U, L, _ = ctx_u.shape
        params = None
        if self.hn:
            e = self.hn_context(ctx_u)  # (U, L, hn_hidden)
            flat = self.hn_head(e.reshape(U * L, -1))  # {name: (U*L, ...)}
            params = {k: v.reshape(U, L, *v.shape[1:]) for k, v in flat.items()}
        attn = self.encoder.attention_weights(self.fa_context(ctx_u), pad_u) if self.fa else None
        return params, attn, inverse

    def forward(self, obs: Batch) -> torch.Tensor:
        tokens, pad, hm = token_inputs(obs)  # (B, L, S+C), (B, L), (B, H) | None
        B, L, _ = tokens.shape
        params, attn, inverse = self.generate(obs, pad) if (self.hn or self.fa) else (None, None, None)
        if params is not None:
            x = grouped_linear(tokens, params["embed.weight"], params["embed.bias"], inverse)  # (B, L, d)
        else:
            x = self.embed(tokens)  # (B, L, d)
        x = x * math.sqrt(self.cfg.d_model)
        if self.pos_embedding is not None:
            x = x + self.pos_embedding[:L]
        x = self.drop(x)
        if attn is not None:
            attn = [a[inverse] for a in attn]  # (B, h, L, L) per layer
        h = self.encoder(x, pad, attn=attn)  # (B, L, d)
        if self.heightmap is not None:
            h = torch.cat([h, self.heightmap(hm)[:, None, :].expand(B, L, -1)], dim=-1)  # (B, L, dec_in)
        if params is not None:
            return grouped_linear(h, params["decoder.weight"], params["decoder.bias"], inverse)
        return self.decoder(h)  # (B, L, out)


def build_metamorph(cfg: MetaMorphConfig) -> ActorCritic:
    return ActorCritic(cfg, TransformerLimbNet(cfg, cfg.max_joints), TransformerLimbNet(cfg, 1))
