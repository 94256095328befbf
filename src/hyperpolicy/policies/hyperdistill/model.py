"""HyperDistill student (thesis ch. 7): a hypernetwork that generates a compact base MLP per robot.

    context (U, L, C) --encoder--> e (U, L, E) --dropout p--> per-limb HyperHead -> W_in[l], b_in[l], W_out[l], b_out[l]
                                                 \\-- mean over real limbs --> HyperHead -> hidden W_k, b_k

    base MLP of one robot (n real limbs, state s_l of width S):
        h_1 = ReLU( sum_l W_in[l] s_l + b_in[l] )          (H_1)       [+ shared height-map encoder, concatenated]
        h_k = ReLU( W_k h_{k-1} + b_k )                    (H_k)
        a_l = W_out[l] h_K + b_out[l]                      (J) per limb

The encoder is a Transformer over limbs (default, 1 layer as in the reference), a per-limb MLP, or a
GNN over the limb tree (needs ``limb_parent`` in the batch; the distillation dataset provides it).
Head initialisation (thesis ch. 7, HyperDistill student): head weights 0, head biases ~ N(0, 1/fan_in) for generated
weights and 0 for generated biases, so at step 0 every robot gets the same base MLP.

``generate`` runs once per robot; ``BaseMLP`` (a hypernetwork target: ``param_shapes``,
``forward(x, params, ...)``) is what a deployed specialist runs (and what :mod:`hyperpolicy.runtime`
re-implements in numpy). ``forward`` groups a batch by robot (``nn.group_by_robot``) so that
training never materialises one weight copy per sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from hyperpolicy.keys import OBS_CONTEXT, OBS_HEIGHTMAP, OBS_LIMB_MASK, OBS_PROPRIO
from hyperpolicy.nn.flops import count_params
from hyperpolicy.nn.functional import RobotGroups, TargetMLP, group_by_robot
from hyperpolicy.nn.hyper import HyperHead, ParamSpec
from hyperpolicy.nn.transformer import TransformerEncoder
from hyperpolicy.policies.base import ActorCritic, Batch, LimbNetwork, PolicyConfig, mlp

OBS_PARENT = "limb_parent"
"""Optional batch key: (B, L) int64 parent limb index (-1 for the torso and padded limbs); GNN only."""

ENCODERS = ("transformer", "mlp", "gnn")


@dataclass(frozen=True)
class HyperDistillConfig(PolicyConfig):
    """Defaults: the reference student for flat terrain (base MLP 2 x 256, 1-layer TF encoder). One size for
    every preset (``presets()`` is the base class's): the thesis student is already CPU-sized."""

    base_hidden: tuple[int, ...] = (256, 256)
    """Widths of the generated base MLP's hidden layers (thesis B.2.3: 2 x 256 flat, 3 x 256 VT/obstacles)."""
    encoder: str = "transformer"
    """Context encoder: transformer | mlp | gnn."""
    embed_dim: int = 64
    """E: width of the per-limb context embedding."""
    encoder_layers: int = 1
    """Layers of the context encoder (Transformer or GNN; the MLP encoder has 2)."""
    encoder_heads: int = 2
    """Attention heads of the Transformer context encoder."""
    encoder_ff: int = 128
    """Feed-forward width of the Transformer context encoder."""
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
    """The generated specialist, a hypernetwork target: ``param_shapes`` and ``forward(x, params, ...)``.

    Its tensors come in two parts: per-limb ones (``limb_specs``: input and output layer of each limb,
    generated by one head from each limb's embedding) and per-robot ones (``hidden_specs``: the hidden
    layers, an ``nn.TargetMLP``, generated from the pooled embedding). ``param_shapes`` lists them with
    their full shapes. It holds no parameters: a plain object, not an ``nn.Module``.
    """

    def __init__(self, cfg: HyperDistillConfig, out_dim: int):
        self.S, self.J, self.hidden, self.L = cfg.state_dim, out_dim, cfg.base_hidden, cfg.max_limbs
        self.hm_dim = cfg.heightmap_hidden[-1] if cfg.heightmap_dim else 0
        widths = list(self.hidden)
        # hidden layers h_k = ReLU(W_k h_{k-1} + b_k); the height-map features join the first one's input
        self.hidden_mlp = (TargetMLP([widths[0] + self.hm_dim, *widths[1:]], last_activation=True, prefix="h",
                                     weight_init="normal", bias_init="zeros") if len(widths) > 1 else None)

    def limb_specs(self) -> dict[str, ParamSpec]:
        """One limb's tensors."""
        H1, HK = self.hidden[0], self.hidden[-1]
        # the first layer's fan-in is the whole padded state (L * S): its inputs are summed over limbs
        return {"in.weight": ParamSpec((H1, self.S), "normal", fan_in=self.L * self.S),
                "in.bias": ParamSpec((H1,), "zeros"),
                "out.weight": ParamSpec((self.J, HK), "normal"), "out.bias": ParamSpec((self.J,), "zeros")}

    def hidden_specs(self) -> dict[str, ParamSpec]:
        """One robot's hidden-layer tensors."""
        return self.hidden_mlp.param_shapes if self.hidden_mlp is not None else {}

    @property
    def param_shapes(self) -> dict[str, tuple[int, ...]]:
        """Full shapes of one robot's tensors: per-limb ones with a leading L."""
        return {**{k: (self.L, *s.shape) for k, s in self.limb_specs().items()},
                **{k: s.shape for k, s in self.hidden_specs().items()}}

    def forward(self, x: torch.Tensor, params: dict[str, torch.Tensor], limb_mask: torch.Tensor,
                hm_feat: torch.Tensor | None = None) -> torch.Tensor:
        """Base MLPs of U robots on C states each: params {name: (U, ...)}; x (U, C, L, S); limb_mask (U, L);
        hm_feat (U, C, Hm) or None. Returns (U, C, L, J)."""
        U, C, L, S = x.shape
        m = limb_mask.to(x.dtype)  # (U, L)
        w_in = (params["in.weight"] * m[:, :, None, None]).permute(0, 1, 3, 2).reshape(U, L * S, -1)  # (U, L*S, H1)
        b_in = (params["in.bias"] * m[:, :, None]).sum(1)  # (U, H1): padded limbs contribute nothing
        h = torch.relu(torch.bmm(x.reshape(U, C, L * S), w_in) + b_in[:, None, :])  # (U, C, H1)
        if self.hidden_mlp is not None:
            if hm_feat is not None:
                h = torch.cat([h, hm_feat], dim=-1)  # (U, C, H1 + Hm)
            h = self.hidden_mlp(h, params)  # (U, C, HK)
        w_out = params["out.weight"].reshape(U, L * self.J, -1)  # (U, L*J, HK)
        y = torch.bmm(h, w_out.transpose(1, 2)) + params["out.bias"].reshape(U, 1, L * self.J)  # (U, C, L*J)
        return y.view(U, C, L, self.J)

    __call__ = forward

    def apply(self, params: dict[str, torch.Tensor], x: torch.Tensor, limb_mask: torch.Tensor,
              hm_feat: torch.Tensor | None = None) -> torch.Tensor:
        """``forward`` with the parameters first (the argument order of earlier versions)."""
        return self.forward(x, params, limb_mask, hm_feat)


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

    def _generate_batch(self, obs: Batch) -> tuple[dict[str, torch.Tensor], RobotGroups]:
        """(base-MLP tensors {name: (U, ...)} of the robots of ``obs``, the batch grouped by robot)."""
        limb_mask = obs[OBS_LIMB_MASK]
        groups = group_by_robot(obs[OBS_CONTEXT], limb_mask)
        parent = obs[OBS_PARENT][groups.first] if OBS_PARENT in obs else None
        return self.generate(obs[OBS_CONTEXT][groups.first], limb_mask[groups.first], parent), groups

    def generation(self, obs: Batch) -> dict[str, torch.Tensor]:
        """The base-MLP tensors of the robots of ``obs`` (what an exported specialist stores)."""
        return self._generate_batch(obs)[0]

    def step_params(self) -> int:
        """Per step only the generated base MLP runs (all ``max_limbs`` limbs) and the height-map encoder."""
        L = self.cfg.max_limbs
        generated = (L * sum(s.numel for s in self.base.limb_specs().values())
                     + sum(s.numel for s in self.base.hidden_specs().values()))
        return generated + (count_params(self.heightmap) if self.heightmap is not None else 0)

    def analytic_flops(self) -> int:
        return base_mlp_flops(self.cfg, self.out_dim)

    def forward(self, obs: Batch, generated: dict[str, torch.Tensor] | None = None) -> torch.Tensor:
        """(B, L, out_dim). ``generated``: ``generation(obs)`` of the same robots, reused instead of generating."""
        x, limb_mask = obs[OBS_PROPRIO], obs[OBS_LIMB_MASK]  # (B, L, S), (B, L)
        if generated is None:
            params, groups = self._generate_batch(obs)  # {name: (U, ...)}
        else:
            params, groups = generated, group_by_robot(obs[OBS_CONTEXT], limb_mask)
        hm = self.heightmap_features(obs.get(OBS_HEIGHTMAP))  # (B, Hm) | None
        # the batch as padded (U, C, ...) blocks, one per robot: one bmm per layer for all robots
        hm_pad = groups.pad(hm) if hm is not None else None
        y = self.base(groups.pad(x), params, limb_mask[groups.first], hm_pad)  # (U, C, L, out)
        return groups.unpad(y)  # (B, L, out)


def base_mlp_flops(cfg: HyperDistillConfig, out_dim: int | None = None) -> int:
    """Analytic FLOPs (2 M N per layer) of the generated base MLP with all ``max_limbs`` limbs, the
    height-map encoder included; ``out_dim`` per limb (default J, the actor)."""
    S, J, H = cfg.state_dim, out_dim or cfg.max_joints, cfg.base_hidden
    f = 2 * cfg.max_limbs * S * H[0]
    for a, b in zip(H[:-1], H[1:]):
        f += 2 * (a + (cfg.heightmap_hidden[-1] if cfg.heightmap_dim and a == H[0] else 0)) * b
    f += 2 * cfg.max_limbs * H[-1] * J
    if cfg.heightmap_dim:
        sizes = [cfg.heightmap_dim, *cfg.heightmap_hidden]
        f += sum(2 * a * b for a, b in zip(sizes[:-1], sizes[1:]))
    return f


def build_hyperdistill(cfg: HyperDistillConfig) -> ActorCritic:
    """HyperDistill as an actor-critic (the HN-RL baseline trains it with PPO directly)."""
    return ActorCritic(cfg, HyperDistillNet(cfg, cfg.max_joints), HyperDistillNet(cfg, 1))
