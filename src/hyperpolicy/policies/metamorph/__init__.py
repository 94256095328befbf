"""MetaMorph (Transformer over limb tokens) and MetaMorph* (no positional embedding, no dropout,
trained with KL early stopping)."""

from hyperpolicy.policies.metamorph.model import (
    MetaMorphConfig,
    MetaMorphStarConfig,
    TransformerLimbNet,
    build_metamorph,
)

__all__ = ["MetaMorphConfig", "MetaMorphStarConfig", "TransformerLimbNet", "build_metamorph"]
