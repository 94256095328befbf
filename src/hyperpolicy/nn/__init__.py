"""Neural building blocks shared by all four methods.

- :mod:`hyperpolicy.nn.hyper`: ``HyperHead``, the one hypernetwork output head (generation,
  Bias-HyperInit, 1/sqrt(d) context normalisation, heads shared across chunks).
- :mod:`hyperpolicy.nn.functional`: target layers that run on generated parameters (``TargetMLP``,
  ``LimbLinear``, ``TargetTransformer``: hypnettorch's ``param_shapes`` + ``forward(x, params)``; the
  Transformer also takes LoRA adapters (``lora=``) and has an ``nn.Linear`` module view, ``to_module``),
  ``DirectParams`` (the same tensors trained directly) and ``group_by_robot``.
- :mod:`hyperpolicy.nn.diffusion`: DDPM maths (cosine schedule, forward process, ancestral sampling) for
  diffusion action heads.
- :mod:`hyperpolicy.nn.flops`: analytic parameter/FLOPs accounting (2·M·N per linear layer).
- :mod:`hyperpolicy.nn.lora`: LoRA on frozen ``nn.Linear`` layers (``LoRALinear``): static adapters
  (merge/unmerge) and per-sample generated ones (``per_sample_adapters``), ``inject_lora`` by module
  path or regex (``MLP_PATTERN``), ``freeze_base``, ``parameter_report``.
- :mod:`hyperpolicy.nn.hyperlora`: ``LoRAGenerator``, per-layer tokens -> every target layer's A and B
  through shared ``HyperHead`` s (B exactly 0 at initialisation).
- :mod:`hyperpolicy.nn.peft_format`: PEFT's LoRA adapter folder, written atomically and read back.

Shape legend: B batch, T time, L limbs/tokens, J joint slots, D width, P generated parameters,
R LoRA rank, E context-embedding width.
"""

from hyperpolicy.nn.functional import (
    DirectParams,
    LimbLinear,
    RobotGroups,
    TargetMLP,
    TargetTransformer,
    batched_linear,
    group_by_robot,
)
from hyperpolicy.nn.hyper import HyperHead, ParamSpec
from hyperpolicy.nn.hyperlora import LoRAGenerator
from hyperpolicy.nn.lora import MLP_PATTERN, LoRALinear, freeze_base, inject_lora, parameter_report, per_sample_adapters

__all__ = ["MLP_PATTERN", "DirectParams", "HyperHead", "LimbLinear", "LoRAGenerator", "LoRALinear", "ParamSpec",
           "RobotGroups", "TargetMLP", "TargetTransformer", "batched_linear", "freeze_base", "group_by_robot",
           "inject_lora", "parameter_report", "per_sample_adapters"]
