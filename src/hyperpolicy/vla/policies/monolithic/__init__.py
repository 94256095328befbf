"""``monolithic``: an Octo-style VLA that runs its whole Transformer at every step."""

from hyperpolicy.vla.policies.monolithic.configuration import MonolithicConfig
from hyperpolicy.vla.policies.monolithic.modeling import MonolithicPolicy, block_attention_mask

__all__ = ["MonolithicConfig", "MonolithicPolicy", "block_attention_mask"]
