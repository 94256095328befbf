"""``hyperlora``: a hypernetwork generates LoRA adapters of a frozen pretrained VLA from the instruction
(thesis ch. 9), and its baselines ``mt-lora`` and ``st-lora`` on the same frozen VLA.

The three share one folder because they share everything but where the adapters come from
(``adapted.AdaptedVLA``: loading and freezing the base, the adapted forward, the trainable action head,
checkpoints of the trainable parts, PEFT export and the module view PEFT loads into).
"""

from hyperpolicy.vla.policies.hyperlora.adapted import AdaptedVLA, MonolithicModuleView, matched_rank
from hyperpolicy.vla.policies.hyperlora.baselines import MTLoRAPolicy, STLoRAPolicy
from hyperpolicy.vla.policies.hyperlora.configuration import (
    HyperLoRAConfig,
    LoRAAdaptConfig,
    MTLoRAConfig,
    STLoRAConfig,
)
from hyperpolicy.vla.policies.hyperlora.modeling import HyperLoRAPolicy, LoRAHyperNetwork

__all__ = ["AdaptedVLA", "HyperLoRAConfig", "HyperLoRAPolicy", "LoRAAdaptConfig", "LoRAHyperNetwork",
           "MTLoRAConfig", "MTLoRAPolicy", "MonolithicModuleView", "STLoRAConfig", "STLoRAPolicy", "matched_rank"]
