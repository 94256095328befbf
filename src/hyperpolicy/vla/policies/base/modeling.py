"""The base policy (HyperVLA's generated network) and the "base network alone" ablation that trains it directly.

:class:`PolicyHeadNet` is a target network (``param_shapes`` + ``forward(x, params)``): image tokens
``(B, N, D_v)`` -> linear projection to ``d`` -> a pre-LN Transformer over [N image tokens, 1 proprio
token, 1 action token] with learned positions -> linear action head on the action token -> a chunk of
``K`` actions. HyperVLA generates all of its tensors per episode; :class:`BasePolicy` holds them as
``nn.Parameter`` s (:class:`hyperpolicy.nn.DirectParams`) and sees no instruction at all, which is what
the thesis' "training the base network alone" ablation measures (9 % vs 63 % on SIMPLER).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from hyperpolicy.nn import DirectParams, ParamSpec, TargetTransformer
from hyperpolicy.nn.functional import batched_linear
from hyperpolicy.vla.encoders import TextEncoder
from hyperpolicy.vla.policies.common import PRESET_NAMES, Batch, VLAConfig, VLAPolicy, std_normal_spec_fan_in

EMBED_FAN_IN = std_normal_spec_fan_in(0.02)  # learned tokens and positions start as N(0, 0.02^2)


@dataclass(frozen=True)
class BaseConfig(VLAConfig):
    """The base policy's sizes (thesis: 4 layers, 4 heads, d 64, MLP 128)."""

    head_dim: int = 64
    """d: width of the policy-head Transformer (image tokens are projected to it)."""
    head_layers: int = 4
    """Policy-head Transformer layers."""
    head_heads: int = 4
    """Policy-head attention heads."""
    head_mlp: int = 128
    """Policy-head MLP width."""

    def __post_init__(self) -> None:
        super().__post_init__()
        for f in ("head_dim", "head_layers", "head_heads", "head_mlp"):
            if getattr(self, f) <= 0:
                raise ValueError(f"{type(self).__name__}.{f} must be positive, got {getattr(self, f)}")
        if self.head_dim % self.head_heads:
            raise ValueError(f"{type(self).__name__}: head_dim {self.head_dim} not divisible by head_heads "
                             f"{self.head_heads}")

    @classmethod
    def presets(cls) -> dict[str, dict[str, Any]]:
        return {"thesis": {}, "cpu": {"head_dim": 32, "head_layers": 2, "head_heads": 2, "head_mlp": 64}}


assert set(BaseConfig.presets()) == set(PRESET_NAMES)


def _apply(x: torch.Tensor, w: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return torch.nn.functional.linear(x, w, b) if w.dim() == 2 else batched_linear(x, w, b)


class PolicyHeadNet(nn.Module):
    """Target network: (image tokens (B, N, D_v), normalised state (B, S), params) -> chunk (B, K, A).

    Parameters may be per sample (leading B, generated) or shared (directly trained)."""

    def __init__(self, vision_dim: int, num_image_tokens: int, state_dim: int, action_dim: int, chunk_size: int,
                 d: int, layers: int, heads: int, mlp: int):
        super().__init__()
        self.vision_dim, self.num_image_tokens, self.state_dim = vision_dim, num_image_tokens, state_dim
        self.action_dim, self.chunk_size, self.d = action_dim, chunk_size, d
        self.transformer = TargetTransformer(d, layers, heads, mlp, prefix="tf.")

    @property
    def param_shapes(self) -> dict[str, ParamSpec]:
        d, L = self.d, self.num_image_tokens + 2
        out = self.chunk_size * self.action_dim
        return {
            "img_proj.weight": ParamSpec((d, self.vision_dim)),
            "img_proj.bias": ParamSpec((d,), "linear_bias", fan_in=self.vision_dim),
            "proprio.weight": ParamSpec((d, self.state_dim)),
            "proprio.bias": ParamSpec((d,), "linear_bias", fan_in=self.state_dim),
            "action_token": ParamSpec((d,), "normal", fan_in=EMBED_FAN_IN),
            "pos": ParamSpec((L, d), "normal", fan_in=EMBED_FAN_IN),
            **self.transformer.param_shapes,
            "head.weight": ParamSpec((out, d)),
            "head.bias": ParamSpec((out,), "linear_bias", fan_in=d),
        }

    def forward(self, image_tokens: torch.Tensor, state: torch.Tensor, params: dict[str, torch.Tensor]) -> torch.Tensor:
        B, N, _ = image_tokens.shape
        if self.num_image_tokens != N:
            raise ValueError(f"PolicyHeadNet: {N} image tokens, built for {self.num_image_tokens}")
        img = _apply(image_tokens, params["img_proj.weight"], params["img_proj.bias"])  # (B, N, d)
        prop = _apply(state[:, None, :], params["proprio.weight"], params["proprio.bias"])  # (B, 1, d)
        act = params["action_token"]
        act = act.expand(B, 1, self.d) if act.dim() == 1 else act[:, None, :]  # (B, 1, d)
        pos = params["pos"]
        pos = pos[None] if pos.dim() == 2 else pos  # (1 or B, N + 2, d)
        x = torch.cat([img, prop, act], dim=1) + pos  # (B, N + 2, d)
        x = self.transformer(x, params)  # (B, N + 2, d)
        y = _apply(x[:, -1:], params["head.weight"], params["head.bias"])  # (B, 1, K*A)
        return y.reshape(B, self.chunk_size, self.action_dim)  # (B, K, A)


def make_head_net(config: BaseConfig, vision_dim: int, num_image_tokens: int) -> PolicyHeadNet:
    c = config
    return PolicyHeadNet(vision_dim, num_image_tokens, c.state_dim, c.action_dim, c.chunk_size, c.head_dim,
                         c.head_layers, c.head_heads, c.head_mlp)


class BasePolicy(VLAPolicy):
    """The base network trained directly: vision encoder -> PolicyHeadNet with its own weights, no instruction."""

    name = "base"
    config_class = BaseConfig
    uses_text = False

    def __init__(self, config: BaseConfig, text_encoder: TextEncoder | None = None):
        super().__init__(config, text_encoder)
        self.head_net = make_head_net(config, self.vision.dim, self.vision.num_tokens)
        self.weights = DirectParams(self.head_net.param_shapes)

    def predict_normalized(self, batch: Batch) -> torch.Tensor:
        tokens, _ = self.vision(self.images(batch))  # (B, N, D_v)
        return self.head_net(tokens, self.state(batch), self.weights.params())  # (B, K, A)
