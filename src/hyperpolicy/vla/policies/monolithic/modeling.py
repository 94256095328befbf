"""The monolithic VLA (the stand-in for RT-1-X, Octo and OpenVLA, which cannot be loaded here).

Octo-style, for one observation step: tokens [T instruction tokens, N image tokens, 1 proprio token,
1 readout token], each group projected to ``d_model`` with learned positions, through a pre-LN
Transformer with Octo's block attention (instruction tokens attend to instruction tokens only,
observation tokens to instruction and observation tokens, the readout to everything, and nothing
attends to the readout); the action head on the readout predicts the chunk (linear + MSE, or diffusion). Everything runs
at every step: that is the per-step cost HyperVLA is compared against.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import nn

from hyperpolicy.nn import DirectParams, TargetTransformer
from hyperpolicy.vla.encoders import ProprioTokenizer, TextEncoder
from hyperpolicy.vla.policies.common import Batch, VLAPolicy
from hyperpolicy.vla.policies.monolithic.configuration import MonolithicConfig


def block_attention_mask(n_task: int, n_obs: int) -> torch.Tensor:
    """(L, L) bool, True where query i may NOT attend key j, for [n_task task, n_obs observation, 1 readout]."""
    L = n_task + n_obs + 1
    blocked = torch.zeros(L, L, dtype=torch.bool)
    blocked[:n_task, n_task:] = True  # task tokens see task tokens only
    blocked[:-1, -1] = True  # nobody but the readout itself sees the readout
    return blocked


class MonolithicPolicy(VLAPolicy):
    """Octo-style VLA with LeRobot's policy API."""

    name = "monolithic"
    label = "monolithic VLA (MSE)"
    zero_shot = True
    config_class = MonolithicConfig

    def __init__(self, config: MonolithicConfig, text_encoder: TextEncoder | None = None):
        super().__init__(config, text_encoder)
        c, d = config, config.d_model
        assert self.text is not None
        self.text_proj = nn.Linear(self.text.dim, d)
        self.image_proj = nn.Linear(self.vision.dim, d)
        self.proprio = ProprioTokenizer(c.state_dim, d)
        self.text_pos = nn.Parameter(torch.randn(1, c.max_text_tokens, d) * 0.02)
        self.obs_pos = nn.Parameter(torch.randn(1, self.vision.num_tokens + 1, d) * 0.02)
        self.readout = nn.Parameter(torch.randn(1, 1, d) * 0.02)
        self.transformer = TargetTransformer(d, c.layers, c.heads, c.mlp)
        self.action_head = self.make_action_head(d)
        self.weights = DirectParams({**self.transformer.param_shapes, **self.action_head.param_shapes})

    def tokens(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The Transformer's input for ``batch``: tokens x (B, L, d) = [T instruction, N image, proprio, readout],
        key_padding_mask (B, L) and the block attention mask (L, L)."""
        text, text_pad = self.text_tokens(batch)  # (B, T, D_t), (B, T)
        B, T, _ = text.shape
        tokens, _ = self.encode(batch)  # (B, N, D_v)
        N = tokens.shape[1]
        obs = torch.cat([self.image_proj(tokens), self.proprio(self.state(batch))], 1) + self.obs_pos  # (B, N+1, d)
        x = torch.cat([self.text_proj(text) + self.text_pos[:, :T], obs, self.readout.expand(B, -1, -1)], 1)
        pad = torch.cat([text_pad, text_pad.new_zeros(B, N + 2)], 1)  # (B, T + N + 2)
        return x, pad, block_attention_mask(T, N + 1).to(x.device)

    def embed(self, batch: Batch, *, lora: Mapping[str, tuple[torch.Tensor, torch.Tensor]] | None = None,
              lora_scale: float = 1.0) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """(readout (B, d), the weights). ``lora``: adapters of Transformer linear layers by their name in
        ``transformer.linear_shapes`` (``layers.{i}.ff1``, ...), static or per sample (HyperLoRA)."""
        x, pad, mask = self.tokens(batch)
        params = self.weights.params()
        x = self.transformer(x, params, key_padding_mask=pad, attn_mask=mask, lora=lora,
                             lora_scale=lora_scale)  # (B, L, d)
        return x[:, -1], params  # readout (B, d)
