"""ModuMorph (thesis ch. 6).

- HN: a 2-layer MLP context encoder (128 units) per limb + one linear head per generated tensor
  (embedding W, b and decoder W, b). Bias-HyperInit: head weights 0, head biases drawn like the
  target layer's init, so at step 0 every limb shares one matrix: the network *is* MetaMorph*.
- FA: a separate 3-layer MLP context encoder; in every layer queries and keys are the layer-normed
  context embeddings and values the node embeddings, so attention depends on morphology only.
- Both are computed once per unique robot in a batch (``TransformerLimbNet.generate``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from hyperpolicy.policies.base import ActorCritic
from hyperpolicy.policies.metamorph.model import MetaMorphStarConfig, TransformerLimbNet


@dataclass(frozen=True)
class ModuMorphConfig(MetaMorphStarConfig):
    fa: bool = True
    """Fixed attention from the morphology context."""
    hn: bool = True
    """Hypernetwork-generated per-limb embedding and decoder."""
    hn_hidden: int = 128
    """Width of the HN context encoder (2 layers)."""
    fa_hidden: int = 128
    """Width of the FA context encoder (3 layers)."""
    hn_context_norm: bool = True
    """Divide the HN context embedding by sqrt(hn_hidden) before the heads. Without it, Adam moves
    every generated weight by ~lr x sum|e| (about 60x the step of a shared weight) and the first
    update already exceeds the KL early-stopping threshold (measured: docs/design.md)."""

    def __post_init__(self):
        super().__post_init__()
        if not (self.fa or self.hn):
            raise ValueError("ModuMorphConfig: at least one of fa and hn must be on (both off is metamorph_star)")


def build_modumorph(cfg: ModuMorphConfig) -> ActorCritic:
    def net(out_dim):
        return TransformerLimbNet(cfg, out_dim, hn=cfg.hn, fa=cfg.fa, hn_hidden=cfg.hn_hidden, fa_hidden=cfg.fa_hidden,
                                  hn_context_norm=cfg.hn_context_norm)

    actor = net(cfg.max_joints)
    if cfg.actor_out_scale is not None:
        actor.scale_output_init_(cfg.actor_out_scale)
    return ActorCritic(cfg, actor, net(1))


@torch.no_grad()
def copy_shared_weights(modumorph: ActorCritic, metamorph_star: ActorCritic) -> None:
    """Make ``modumorph`` share ``metamorph_star``'s weights: the encoder and height-map encoder are
    copied, and the HN head biases are set to the shared embedding/decoder (head weights stay 0)."""
    for dst, src in ((modumorph.actor, metamorph_star.actor), (modumorph.critic, metamorph_star.critic)):
        if not dst.fa:
            dst.encoder.load_state_dict(src.encoder.state_dict())
        if dst.heightmap is not None:
            dst.heightmap.load_state_dict(src.heightmap.state_dict())
        if dst.hn:
            heads = dst.hn_head.heads
            for name, layer in (("embed", src.embed), ("decoder", src.decoder)):
                heads[f"{name}__weight"].weight.zero_()
                heads[f"{name}__weight"].bias.copy_(layer.weight.reshape(-1))
                heads[f"{name}__bias"].weight.zero_()
                heads[f"{name}__bias"].bias.copy_(layer.bias)
        else:
            dst.embed.load_state_dict(src.embed.state_dict())
            dst.decoder.load_state_dict(src.decoder.state_dict())
