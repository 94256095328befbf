"""HyperDistill student (thesis ch. 7): a hypernetwork that generates a compact base MLP per robot.

    context (U, L, C) --encoder--> e (U, L, E) --dropout p--> per-limb HyperHead -> W_in[l], b_in[l], W_out[l], b_out[l]
                                                 \\-- mean over real limbs --> HyperHead -> hidden W_k, b_k

    base MLP of one robot (n real limbs, state s_l of width S):
        h_1 = ReLU( sum_l W_in[l] s_l + b_in[l] )          (H_1)       [+ shared height-map encoder, concatenated]
        h_k = ReLU( W_k h_{k-1} + b_k )                    (H_k)
        a_l = W_out[l] h_K + b_out[l]                      (J) per limb

The encoder is a Transformer over limbs (default, 1 layer as in the reference), a per-limb MLP, or a
GNN over the limb tree (needs ``limb_parent`` in the batch; the distillation dataset provides it).
Head initialisation (REFERENCE section 3): head weights 0, head biases ~ N(0, 1/fan_in) for generated
weights and 0 for generated biases, so at step 0 every robot gets the same base MLP.

``generate`` runs once per robot; ``BaseMLP.apply`` is what a deployed specialist runs (and what
:mod:`hyperpolicy.runtime` re-implements in numpy). ``forward`` groups a batch by robot so that
training never materialises one weight copy per sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from hyperpolicy.keys import OBS_CONTEXT, OBS_HEIGHTMAP, OBS_LIMB_MASK, OBS_PROPRIO
from hyperpolicy.nn.hyper import HyperHead, ParamSpec
from hyperpolicy.nn.transformer import TransformerEncoder
from hyperpolicy.policies.base import ActorCritic, Batch, LimbNetwork, PolicyConfig, mlp

OBS_PARENT = "limb_parent"
"""Optional batch key: (B, L) int64 parent limb index (-1 for the torso and padded limbs); GNN only."""

ENCODERS = ("transformer", "mlp", "gnn")


@dataclass(frozen=True)
class HyperDistillConfig(PolicyConfig):
    """Defaults: the reference student for flat terrain (base MLP 2 x 256, 1-layer TF encoder)."""

    base_hidden: tuple[int, ...] = (256, 256)
    """Widths of the generated base MLP's hidden layers (thesis B.2.3: 2 x 256 flat, 3 x 256 VT/obstacles)."""
    encoder: str = "transformer"
    """Context encoder: transformer | mlp | gnn."""
    embed_dim: int = 64
    """E: width of the per-limb context embedding."""
    encoder_layers: int = 1
    encoder_heads: int = 2
    encoder_ff: int = 128
    context_dropout: float = 0.1
    """Dropout on the context embeddings (task-space regularisation; off in eval mode)."""
    heightmap_hidden: tuple[int, ...] = (64,)
    """Shared (not generated) height-map encoder, used when heightmap_dim > 0."""
    context_norm: bool = False
    """Divide the context embedding by sqrt(embed_dim) before the heads (as ModuMorph's hn_context_norm and
    HyperVLA). Adam moves every generated weight by ~lr x sum|e|: without it the first distillation epoch
    spikes (KL 7.0 vs 0.33) but later epochs reach a lower loss (0.022 vs 0.032 after 6 epochs, measured in
    docs/design.md), so distillation leaves it off; HN-RL (PPO, KL early stopping) turns it on."""

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "base_hidden", tuple(self.base_hidden))
        object.__setattr__(self, "heightmap_hidden", tuple(self.heightmap_hidden))
        if not self.base_hidden or min(self.base_hidden) <= 0:
            raise ValueError(f"HyperDistillConfig.base_hidden must list positive widths, got {self.base_hidden}")
        if self.encoder not in ENCODERS:
            raise ValueError(f"HyperDistillConfig.encoder must be one of {ENCODERS}, got '{self.encoder}'")
        if self.embed_dim % self.encoder_heads:
            raise ValueError("HyperDistillConfig: embed_dim must be divisible by encoder_heads")
        if not 0 <= self.context_dropout < 1:
            raise ValueError(f"HyperDistillConfig.context_dropout must be in [0, 1), got {self.context_dropout}")


def tree_adjacency(parent: torch.Tensor) -> torch.Tensor:
    """(U, L) parent indices (-1: none) -> symmetric (U, L, L) adjacency of the limb tree."""
    U, L = parent.shape
    adj = torch.zeros(U, L, L, dtype=torch.float32)
    u, child = torch.nonzero(parent >= 0, as_tuple=True)
    adj[u, child, parent[u, child]] = 1.0
    adj[u, parent[u, child], child] = 1.0
    return adj


class GNNEncoder(nn.Module):
    """Mean-aggregation message passing over the limb tree: h <- ReLU(W_s h + W_n mean_{nb} h)."""

    def __init__(self, in_dim: int, dim: int, layers: int):
        super().__init__()
        self.inp = nn.Linear(in_dim, dim)
        self.self_lin = nn.ModuleList(nn.Linear(dim, dim) for _ in range(layers))
        self.nb_lin = nn.ModuleList(nn.Linear(dim, dim, bias=False) for _ in range(layers))

    def forward(self, ctx: torch.Tensor, pad: torch.Tensor, parent: torch.Tensor) -> torch.Tensor:
        adj = tree_adjacency(parent).to(ctx.dtype)  # (U, L, L)
        deg = adj.sum(-1, keepdim=True).clamp_min(1.0)  # (U, L, 1)
        h = torch.relu(self.inp(ctx))  # (U, L, E)
        for s, n in zip(self.self_lin, self.nb_lin):
            h = torch.relu(s(h) + n(adj @ h / deg))
        return h * (~pad)[..., None].to(h.dtype)


class BaseMLP:
    """The generated specialist: parameter names and the forward pass on generated tensors."""

    def __init__(self, cfg: HyperDistillConfig, out_dim: int):
        self.S, self.J, self.hidden, self.L = cfg.state_dim, out_dim, cfg.base_hidden, cfg.max_limbs
        self.hm_dim = cfg.heightmap_hidden[-1] if cfg.heightmap_dim else 0

    def limb_specs(self) -> dict[str, ParamSpec]:
        H1, HK = self.hidden[0], self.hidden[-1]
        # the first layer's fan-in is the whole padded state (L * S): its inputs are summed over limbs
        return {"in.weight": ParamSpec((H1, self.S), "normal", fan_in=self.L * self.S),
                "in.bias": ParamSpec((H1,), "zeros"),
                "out.weight": ParamSpec((self.J, HK), "normal"), "out.bias": ParamSpec((self.J,), "zeros")}

    def hidden_specs(self) -> dict[str, ParamSpec]:
        specs, widths = {}, list(self.hidden)
        for k in range(len(widths) - 1):
            fan_in = widths[k] + (self.hm_dim if k == 0 else 0)
            specs[f"h{k}.weight"] = ParamSpec((widths[k + 1], fan_in), "normal")
            specs[f"h{k}.bias"] = ParamSpec((widths[k + 1],), "zeros")
        return specs

    def apply(self, params: dict[str, torch.Tensor], x: torch.Tensor, limb_mask: torch.Tensor,
              hm_feat: torch.Tensor | None = None) -> torch.Tensor:
        """Base MLPs of U robots on C states each: params {name: (U, ...)}; x (U, C, L, S); limb_mask (U, L);
        hm_feat (U, C, Hm) or None. Returns (U, C, L, J)."""
        U, C, L, S = x.shape
        m = limb_mask.to(x.dtype)  # (U, L)
        w_in = (params["in.weight"] * m[:, :, None, None]).permute(0, 1, 3, 2).reshape(U, L * S, -1)  # (U, L*S, H1)
        b_in = (params["in.bias"] * m[:, :, None]).sum(1)  # (U, H1): padded limbs contribute nothing
        h = torch.relu(torch.bmm(x.reshape(U, C, L * S), w_in) + b_in[:, None, :])  # (U, C, H1)
        for k in range(len(self.hidden) - 1):
            if k == 0 and hm_feat is not None:
                h = torch.cat([h, hm_feat], dim=-1)  # (U, C, H1 + Hm)
            h = torch.relu(torch.bmm(h, params[f"h{k}.weight"].transpose(1, 2)) + params[f"h{k}.bias"][:, None, :])
        w_out = params["out.weight"].reshape(U, L * self.J, -1)  # (U, L*J, HK)
        y = torch.bmm(h, w_out.transpose(1, 2)) + params["out.bias"].reshape(U, 1, L * self.J)  # (U, C, L*J)
        return y.view(U, C, L, self.J)


class HyperDistillNet(LimbNetwork):
    """Maps an observation batch to per-limb outputs (B, L, out_dim) through generated base MLPs."""

    def __init__(self, cfg: HyperDistillConfig, out_dim: int):
        super().__init__()
        self.cfg, self.out_dim = cfg, out_dim
        E = cfg.embed_dim
        self.base = BaseMLP(cfg, out_dim)
        if cfg.encoder == "transformer":
            self.ctx_embed = nn.Linear(cfg.context_dim, E)
            self.ctx_encoder = TransformerEncoder(E, cfg.encoder_layers, cfg.encoder_heads, cfg.encoder_ff, 0.0)
        elif cfg.encoder == "mlp":
            self.ctx_embed = mlp([cfg.context_dim, E, E], last_activation=True)
        else:
            self.ctx_embed = GNNEncoder(cfg.context_dim, E, max(1, cfg.encoder_layers))
        self.ctx_drop = nn.Dropout(cfg.context_dropout)
        norm = cfg.context_norm
        self.limb_head = HyperHead(E, self.base.limb_specs(), bias_hyperinit=True, normalize_context=norm)
        hidden = self.base.hidden_specs()
        self.hidden_head = HyperHead(E, hidden, bias_hyperinit=True, normalize_context=norm) if hidden else None
        self.heightmap = (mlp([cfg.heightmap_dim, *cfg.heightmap_hidden], last_activation=True)
                          if cfg.heightmap_dim else None)

    def embed(self, ctx: torch.Tensor, pad: torch.Tensor, parent: torch.Tensor | None = None) -> torch.Tensor:
        """Context (U, L, C), padding (U, L) True where padded -> embeddings (U, L, E) (dropout in train mode)."""
        if self.cfg.encoder == "transformer":
            e = self.ctx_encoder(self.ctx_embed(ctx), pad)
        elif self.cfg.encoder == "mlp":
            e = self.ctx_embed(ctx)
        else:
            if parent is None:
                raise ValueError(f"HyperDistill GNN encoder: the batch has no '{OBS_PARENT}' (limb tree)")
            e = self.ctx_embed(ctx, pad, parent)
        return self.ctx_drop(e)

    def generate(self, ctx: torch.Tensor, limb_mask: torch.Tensor,
                 parent: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """The base-MLP tensors of U robots: limb tensors (U, L, ...) and hidden tensors (U, ...)."""
        U, L, _ = ctx.shape
        pad = ~limb_mask.bool()
        e = self.embed(ctx, pad, parent)  # (U, L, E)
        flat = self.limb_head(e.reshape(U * L, -1))  # {name: (U*L, ...)}
        params = {k: v.reshape(U, L, *v.shape[1:]) for k, v in flat.items()}
        if self.hidden_head is not None:
            m = limb_mask.to(e.dtype)[..., None]  # (U, L, 1)
            pooled = (e * m).sum(1) / m.sum(1).clamp_min(1.0)  # (U, E)
            params.update(self.hidden_head(pooled))
        return params

    def heightmap_features(self, hm: torch.Tensor | None) -> torch.Tensor | None:
        return None if self.heightmap is None or hm is None else self.heightmap(hm)

    def forward(self, obs: Batch) -> torch.Tensor:
        x, limb_mask = obs[OBS_PROPRIO], obs[OBS_LIMB_MASK]  # (B, L, S), (B, L)
        ctx = obs[OBS_CONTEXT]
        B, L, _ = x.shape
        key = torch.cat([ctx.reshape(B, -1), limb_mask.to(ctx.dtype)], dim=1)  # one row per robot
        _, first, inverse = _unique_rows(key)
        parent = obs[OBS_PARENT][first] if OBS_PARENT in obs else None
        params = self.generate(ctx[first], limb_mask[first], parent)  # {name: (U, ...)}
        hm = self.heightmap_features(obs.get(OBS_HEIGHTMAP))  # (B, Hm) | None
        # group the batch by robot into a padded (U, C, ...) block: one bmm per layer for all robots
        U = len(first)
        counts = torch.bincount(inverse, minlength=U)  # (U,)
        order = torch.argsort(inverse, stable=True)  # samples sorted by robot
        rob = inverse[order]
        rank = torch.arange(B) - (torch.cumsum(counts, 0) - counts)[rob]  # position inside its robot's group
        C = int(counts.max())
        x_pad = x.new_zeros(U, C, L, x.shape[-1])
        x_pad[rob, rank] = x[order]
        hm_pad = None
        if hm is not None:
            hm_pad = hm.new_zeros(U, C, hm.shape[-1])
            hm_pad[rob, rank] = hm[order]
        y = self.base.apply(params, x_pad, limb_mask[first], hm_pad)  # (U, C, L, out)
        out = torch.empty(B, L, self.out_dim, dtype=y.dtype)
        out[order] = y[rob, rank]
        return out


def _unique_rows(key: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Unique rows of (B, K): (unique rows (U, K), index of each one's first occurrence (U,), inverse (B,))."""
    uniq, inverse = torch.unique(key, dim=0, return_inverse=True)
    first = torch.full((len(uniq),), key.shape[0], dtype=torch.long)
    first.scatter_reduce_(0, inverse, torch.arange(key.shape[0]), reduce="amin")
    return uniq, first, inverse


def build_hyperdistill(cfg: HyperDistillConfig) -> ActorCritic:
    """HyperDistill as an actor-critic (the HN-RL baseline trains it with PPO directly)."""
    return ActorCritic(cfg, HyperDistillNet(cfg, cfg.max_joints), HyperDistillNet(cfg, 1))
