"""MetaMorph: shared linear embedding of [state, context] per limb (x sqrt(d)), optional learned
positional embedding + embedding dropout, pre-LN Transformer encoder with key-padding masks,
optional height-map MLP concatenated to every token, shared linear decoder per limb.

The same network class serves ModuMorph (:mod:`hyperpolicy.policies.modumorph`), which swaps the
shared embedding/decoder for hypernetwork-generated per-limb ones and can fix the attention.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from hyperpolicy.keys import OBS_CONTEXT, OBS_LIMB_MASK
from hyperpolicy.nn.flops import count_params, transformer_flops
from hyperpolicy.nn.functional import LimbLinear, RobotGroups, group_by_robot
from hyperpolicy.nn.hyper import HyperHead
from hyperpolicy.nn.transformer import TransformerEncoder
from hyperpolicy.policies.base import ActorCritic, Batch, LimbNetwork, PolicyConfig, mlp, token_inputs


@dataclass(frozen=True)
class MetaMorphConfig(PolicyConfig):
    """MetaMorph. Defaults are the thesis size (preset ``thesis``); ``cpu`` shrinks it."""

    d_model: int = 128
    """Token width d."""
    n_layers: int = 5
    """Transformer encoder layers."""
    n_heads: int = 2
    """Attention heads per layer (d_model must be divisible by it)."""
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
    actor_out_scale: float | None = None
    """Scale the actor decoder's initial weights by this and zero its bias, so initial action means are
    near 0 (Andrychowicz et al., 2021; Stable-Baselines3 uses 0.01). With the HN (ModuMorph) the
    Bias-HyperInit biases of the generated decoder are scaled. None: PyTorch's default init (thesis)."""

    @classmethod
    def presets(cls) -> dict[str, dict[str, Any]]:
        return {"thesis": {"d_model": 128, "n_layers": 5, "n_heads": 2, "d_ff": 1024},
                "cpu": {"d_model": 64, "n_layers": 3, "n_heads": 2, "d_ff": 256, "actor_out_scale": 0.01}}

    @classmethod
    def ppo_overrides(cls, preset: str = "cpu") -> dict[str, Any]:
        # cpu: constant LR and plain value MSE, as for the cpu MLP (docs/design.md, "PPO sample efficiency")
        return {} if preset == "thesis" else {"cosine": False, "value_clip": None}

    def __post_init__(self):
        super().__post_init__()
        if self.d_model % self.n_heads:
            raise ValueError(f"{type(self).__name__}: d_model {self.d_model} not divisible by n_heads {self.n_heads}")
        if self.actor_out_scale is not None and self.actor_out_scale < 0:
            raise ValueError(f"{type(self).__name__}.actor_out_scale must be >= 0 or None, got {self.actor_out_scale}")
        if not 0 <= self.embed_dropout < 1:
            raise ValueError(f"{type(self).__name__}.embed_dropout must be in [0, 1), got {self.embed_dropout}")
        object.__setattr__(self, "heightmap_hidden", tuple(self.heightmap_hidden))


@dataclass(frozen=True)
class MetaMorphStarConfig(MetaMorphConfig):
    """MetaMorph*: no positional embedding, no dropout (PPO KL early stopping is a trainer setting)."""

    pos_embedding: bool = False
    embed_dropout: float = 0.0


def grouped_linear(x: torch.Tensor, layer: LimbLinear, params: dict[str, torch.Tensor],
                   groups: RobotGroups) -> torch.Tensor:
    """Per-robot, per-limb linear ``layer`` without materialising one weight copy per sample.

    x (B, L, i); params weight (U, L, o, i), bias (U, L, o) of the batch's U robots. Returns (B, L, o).
    """
    if x.shape[0] <= 2 * groups.num_robots:  # nearly one robot per sample: a single batched einsum is cheapest
        return layer(x, {k: v[groups.inverse] for k, v in params.items()})
    # group the samples of each robot into a padded (U, C, L, i) block: one batched einsum for all robots
    return groups.unpad(layer(groups.pad(x), params))  # (U, C, L, o) -> (B, L, o)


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
        if hn:  # the HN's targets: per-limb embedding and decoder (they hold no parameters)
            self.hn_targets = nn.ModuleDict({"embed": LimbLinear(token_dim, d),
                                             "decoder": LimbLinear(self.dec_in, out_dim)})
            self.hn_context = mlp([cfg.context_dim, hn_hidden, hn_hidden], last_activation=True)
            specs = {f"{t}.{k}": v for t, target in self.hn_targets.items() for k, v in target.param_shapes.items()}
            self.hn_head = HyperHead(hn_hidden, specs, bias_hyperinit=True, normalize_context=hn_context_norm)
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

    @torch.no_grad()
    def scale_output_init_(self, scale: float) -> None:
        """Multiply the decoder's initial weights by ``scale`` and zero its bias (the generated decoder's
        Bias-HyperInit biases with the HN)."""
        if self.hn:
            self.hn_head.heads["decoder__weight"].bias.mul_(scale)
            self.hn_head.heads["decoder__bias"].bias.zero_()
        else:
            self.decoder.weight.mul_(scale)
            self.decoder.bias.zero_()

    def generate(self, obs: Batch, pad: torch.Tensor):
        """Per-robot quantities, computed once per unique robot in the batch: HN parameters
        {target: {name: (U, L, ...)}}, fixed-attention weights [(U, h, L, L)] per layer, and the grouping."""
        groups = group_by_robot(obs[OBS_CONTEXT], ~pad)
        ctx_u, pad_u = obs[OBS_CONTEXT][groups.first], pad[groups.first]  # (U, L, C), (U, L)
        U, L, _ = ctx_u.shape
        params = None
        if self.hn:
            e = self.hn_context(ctx_u)  # (U, L, hn_hidden)
            flat = self.hn_head(e.reshape(U * L, -1))  # {"embed.weight": (U*L, ...), ...}
            params = {t: {k: flat[f"{t}.{k}"].reshape(U, L, *flat[f"{t}.{k}"].shape[1:]) for k in target.param_shapes}
                      for t, target in self.hn_targets.items()}
        attn = self.encoder.attention_weights(self.fa_context(ctx_u), pad_u) if self.fa else None
        return params, attn, groups

    def generation(self, obs: Batch):
        """HN parameters and fixed attention of the robots of ``obs`` (``generate``); None with neither."""
        return self.generate(obs, ~obs[OBS_LIMB_MASK].bool()) if (self.hn or self.fa) else None

    def step_params(self) -> int:
        """Parameters used every control step. With HN, the generated embedding/decoder of this robot run, not
        the HN itself; with fixed attention, the attention is computed once per robot, so its context MLP and
        every layer's q/k projections (and their LayerNorm) do not run per step."""
        n = count_params(self)
        if self.hn:
            n += self.hn_head.num_generated * self.cfg.max_limbs - count_params(self.hn_context) \
                - count_params(self.hn_head)
        if self.fa:
            n -= count_params(self.fa_context)
            n -= sum(count_params(m) for layer in self.encoder.layers for m in (layer.attn.q, layer.attn.k,
                                                                                  layer.ln_qk))
        return n

    def analytic_flops(self) -> int:
        return transformer_analytic_flops(self.cfg, self.fa, self.out_dim)

    def forward(self, obs: Batch, generated=None) -> torch.Tensor:
        """(B, L, out_dim). ``generated``: ``generation(obs)`` of the same robots, reused instead of generating."""
        tokens, pad, hm = token_inputs(obs)  # (B, L, S+C), (B, L), (B, H) | None
        B, L, _ = tokens.shape
        if generated is None:
            generated = self.generate(obs, pad) if (self.hn or self.fa) else (None, None, None)
        params, attn, groups = generated
        if params is not None:
            x = grouped_linear(tokens, self.hn_targets["embed"], params["embed"], groups)  # (B, L, d)
        else:
            x = self.embed(tokens)  # (B, L, d)
        x = x * math.sqrt(self.cfg.d_model)
        if self.pos_embedding is not None:
            x = x + self.pos_embedding[:L]
        x = self.drop(x)
        if attn is not None:
            attn = [a[groups.inverse] for a in attn]  # (B, h, L, L) per layer
        h = self.encoder(x, pad, attn=attn)  # (B, L, d)
        if self.heightmap is not None:
            h = torch.cat([h, self.heightmap(hm)[:, None, :].expand(B, L, -1)], dim=-1)  # (B, L, dec_in)
        if params is not None:
            return grouped_linear(h, self.hn_targets["decoder"], params["decoder"], groups)  # (B, L, out)
        return self.decoder(h)  # (B, L, out)


def transformer_analytic_flops(cfg: MetaMorphConfig, fa: bool = False, out_dim: int | None = None) -> int:
    """2 M N FLOPs of a TransformerLimbNet (actor: ``out_dim`` = J) over all ``max_limbs`` tokens
    (padding included). With fixed attention the q/k projections and the attention scores depend on
    morphology only and are computed once per robot (generation): per step only softmax(...) @ V remains."""
    in_dim = cfg.state_dim + cfg.context_dim
    fa_hidden = cfg.fa_hidden if fa else None  # only a ModuMorphConfig has fixed attention
    f = transformer_flops(cfg.max_limbs, cfg.d_model, cfg.d_ff, cfg.n_layers, in_dim, out_dim or cfg.max_joints,
                          qk_dim=fa_hidden)
    if fa:
        L, d = cfg.max_limbs, cfg.d_model
        f -= cfg.n_layers * (2 * fa_hidden * d * 2 * L + 2 * L * L * d)
    return f


def build_metamorph(cfg: MetaMorphConfig) -> ActorCritic:
    actor = TransformerLimbNet(cfg, cfg.max_joints)
    if cfg.actor_out_scale is not None:
        actor.scale_output_init_(cfg.actor_out_scale)
    return ActorCritic(cfg, actor, TransformerLimbNet(cfg, 1))
