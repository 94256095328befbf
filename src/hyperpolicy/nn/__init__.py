"""Neural building blocks shared by all four methods.

- :mod:`hyperpolicy.nn.hyper`: ``HyperHead``, the one hypernetwork output head (generation,
  Bias-HyperInit, 1/sqrt(d) context normalisation, heads shared across chunks).
- :mod:`hyperpolicy.nn.functional`: target layers that run on generated parameters (``TargetMLP``,
  ``LimbLinear``, ``TargetTransformer``: hypnettorch's ``param_shapes`` + ``forward(x, params)``),
  ``DirectParams`` (the same tensors trained directly) and ``group_by_robot``.
- :mod:`hyperpolicy.nn.diffusion`: DDPM maths (cosine schedule, forward process, ancestral sampling) for
  diffusion action heads.
- :mod:`hyperpolicy.nn.flops`: analytic parameter/FLOPs accounting (2·M·N per linear layer).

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

__all__ = ["DirectParams", "HyperHead", "LimbLinear", "ParamSpec", "RobotGroups", "TargetMLP", "TargetTransformer",
           "batched_linear", "group_by_robot"]
