"""HyperVLA: a hypernetwork reads the instruction and the episode's first image once and generates a
small task-specific policy (the specialist) that runs alone at every step.

    HN:   [T instruction tokens (frozen text encoder) -> d_hn,  first-image class token -> d_hn,
           one learned context token] + type/position embeddings -> pre-LN Transformer
          -> context token (B, d_hn) -> HyperHead (1/sqrt(d_hn), Bias-HyperInit) -> {name: (B, *shape)}
    base: PolicyHeadNet(image tokens, proprio, generated params) -> action token (B, d_head)
          -> ActionHead(generated params) -> chunk (B, K, A)

The vision backbone is shared: it gives the base policy its image tokens at every step and the HN the
first frame's class token (detached unless ``hn_image_grad``); with ``hn_frozen_vision`` the HN reads the first
frame through its own frozen copy of the pretrained ``vision_dir`` encoder instead (the thesis' frozen DINOv2).
Training generates one parameter set per sample (each sample is its own episode); deployment calls
:meth:`HyperVLAPolicy.generate` once per episode and keeps the :class:`Specialist` until ``reset()``.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import torch
from torch import nn

from hyperpolicy import keys
from hyperpolicy.nn import HyperHead
from hyperpolicy.nn.transformer import TransformerEncoder
from hyperpolicy.vla.encoders import TextEncoder, VisionEncoder
from hyperpolicy.vla.policies.base.modeling import PolicyHeadNet, base_param_shapes, make_head_net
from hyperpolicy.vla.policies.common import Batch, VLAPolicy, batch_key, instructions_of
from hyperpolicy.vla.policies.heads import ActionHead
from hyperpolicy.vla.policies.hypervla.configuration import HyperVLAConfig


class HyperNetwork(nn.Module):
    """[instruction tokens, first-image class token, context token] -> generated base-policy parameters."""

    def __init__(self, config: HyperVLAConfig, text_dim: int, vision_dim: int, param_shapes: dict):
        super().__init__()
        c, d = config, config.hn_dim
        self.use_image = c.hn_first_image
        self.text_proj = nn.Linear(text_dim, d)
        self.text_pos = nn.Parameter(torch.randn(1, c.max_text_tokens, d) * 0.02)
        self.image_proj = nn.Linear(vision_dim, d) if self.use_image else None
        self.context_token = nn.Parameter(torch.randn(1, 1, d) * 0.02)
        self.type_embed = nn.Parameter(torch.randn(3, d) * 0.02)  # text, image, context
        self.encoder = TransformerEncoder(d, c.hn_layers, c.hn_heads, c.hn_mlp)
        self.head = HyperHead(d, param_shapes, bias_hyperinit=c.bias_hyperinit,
                              normalize_context=c.normalize_context)

    def embed(self, text: torch.Tensor, text_pad: torch.Tensor, image_cls: torch.Tensor | None) -> torch.Tensor:
        """text (B, T, D_t), text_pad (B, T), image_cls (B, D_v) or None -> context embedding (B, d)."""
        B, T, _ = text.shape
        parts = [self.text_proj(text) + self.text_pos[:, :T] + self.type_embed[0]]  # (B, T, d)
        pads = [text_pad]
        if self.use_image:
            if image_cls is None:
                raise ValueError("HyperNetwork: built with hn_first_image but given no first image")
            parts.append((self.image_proj(image_cls) + self.type_embed[1])[:, None])  # (B, 1, d)
            pads.append(text_pad.new_zeros(B, 1))
        parts.append((self.context_token + self.type_embed[2]).expand(B, 1, -1))  # (B, 1, d)
        pads.append(text_pad.new_zeros(B, 1))
        x = self.encoder(torch.cat(parts, 1), key_padding_mask=torch.cat(pads, 1))  # (B, T + 1 [+ 1], d)
        return x[:, -1]  # (B, d)

    def forward(self, text: torch.Tensor, text_pad: torch.Tensor, image_cls: torch.Tensor | None
                ) -> dict[str, torch.Tensor]:
        return self.head(self.embed(text, text_pad, image_cls))  # {name: (B, *shape)}


class Specialist(nn.Module):
    """The compact per-episode policy: the shared vision encoder + the base head with generated tensors.

    ``forward(images (U, 3, H, W) in [0, 1], state (U, S) raw) -> chunk (U, K, A)`` in env units, one
    parameter set per episode (U episodes, e.g. parallel envs). It holds references to the policy's vision
    encoder and normalisation statistics, not copies."""

    def __init__(self, vision: VisionEncoder, head_net: PolicyHeadNet, action_head: ActionHead,
                 params: dict[str, torch.Tensor], policy: VLAPolicy):
        super().__init__()
        self.vision, self.head_net, self.action_head = vision, head_net, action_head
        self.params = {k: v.detach() for k, v in params.items()}
        self._policy = [policy]  # normalisation only; a list keeps it out of this module's children

    @property
    def num_params(self) -> int:
        """Generated parameters per episode."""
        return sum(v[0].numel() for v in self.params.values())

    @torch.no_grad()
    def forward(self, images: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        policy = self._policy[0]
        tokens, _ = self.vision(images.float())  # (U, N, D_v)
        z = self.head_net(tokens, policy.normalize_state(state.float()), self.params)  # (U, d)
        return policy.unnormalize_action(self.action_head.predict(z, self.params))  # (U, K, A)


class HyperVLAPolicy(VLAPolicy):
    """HyperVLA with LeRobot's policy API; ``generate`` gives the per-episode specialist."""

    name = "hypervla"
    label = "HyperVLA"
    zero_shot = True
    config_class = HyperVLAConfig
    hn_calls_per_episode = 1

    def __init__(self, config: HyperVLAConfig, text_encoder: TextEncoder | None = None):
        super().__init__(config, text_encoder)
        self.head_net = make_head_net(config, self.vision.dim, self.vision.num_tokens)
        self.action_head = self.make_action_head(config.head_dim)
        assert self.text is not None
        self.hn = HyperNetwork(config, self.text.dim, self.vision.dim, base_param_shapes(self.head_net,
                                                                                         self.action_head))
        self._specialist: Specialist | None = None
        self.hn_vision: VisionEncoder | None = None
        if config.hn_frozen_vision:  # the pretrained weights vision_dir gave the shared encoder, before any update
            self.hn_vision = copy.deepcopy(self.vision).requires_grad_(False).eval()

    def train(self, mode: bool = True) -> HyperVLAPolicy:
        super().train(mode)
        if self.hn_vision is not None:
            self.hn_vision.eval()  # frozen: always in eval mode
        return self

    def head_parameters(self) -> list[nn.Parameter]:
        return list(self.hn.head.parameters())

    @property
    def num_generated(self) -> int:
        """P: parameters the HN generates per episode."""
        return self.hn.head.num_generated

    def _first_image_cls(self, first_image: torch.Tensor) -> torch.Tensor | None:
        if not self.config.hn_first_image:
            return None
        if self.config.hn_image_grad:
            return self.vision(first_image)[1]
        encoder = self.hn_vision if self.hn_vision is not None else self.vision
        with torch.no_grad():
            return encoder(first_image)[1].detach()  # (B, D_v)

    def generated_params(self, instructions: Sequence[str], first_image: torch.Tensor | None,
                         first_cls: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """The HN's output for B instructions and first frames (B, 3, H, W) (None when ``hn_first_image``
        is off), or their frozen encoder's pooled features ``first_cls`` (B, D_v) (cached: ``vla.features``):
        {name: (B, *shape)}."""
        text, pad = self.encode_text(instructions)  # (B, T, D_t), (B, T); text_noise in training
        if first_cls is not None:
            cls = first_cls if self.config.hn_first_image else None
        else:
            cls = self._first_image_cls(first_image) if first_image is not None else None
        if cls is not None and cls.shape[0] != text.shape[0]:
            raise ValueError(f"HyperVLA: {text.shape[0]} instructions but {cls.shape[0]} first images")
        return self.hn(text, pad, cls)

    def first_image(self, batch: Batch) -> torch.Tensor | None:
        """The episode's first frame for the HN: ``context.<image_key>`` (augmented in training; with ``obs:
        state`` the episode's first environment state)."""
        if not self.config.hn_first_image:
            return None
        return self.images(batch, keys.context_key(self.observation_key))

    def embed(self, batch: Batch) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        _, cached_first = keys.feature_keys(keys.context_key(self.observation_key))
        if cached_first in batch:  # the frozen encoder's cached features of the first frames (B, D_v)
            params = self.generated_params(instructions_of(batch), None, batch[cached_first])
        else:
            params = self.generated_params(instructions_of(batch), self.first_image(batch))  # {name: (B, *shape)}
        tokens, _ = self.encode(batch)  # (B, N, D_v)
        return self.head_net(tokens, self.state(batch), params), params  # (B, d), generated tensors

    @torch.no_grad()
    def generate(self, instruction: str | Sequence[str], first_image: torch.Tensor | None = None) -> Specialist:
        """One HN call for U episodes: instruction(s) (U strings, or one for a (1, 3, H, W) frame) and their
        first frames (U, 3, H, W) in [0, 1] -> the :class:`Specialist` that acts for the whole episode."""
        instructions = [instruction] if isinstance(instruction, str) else list(instruction)
        if first_image is not None and first_image.dim() == (3 if self.config.obs == "image" else 1):
            first_image = first_image[None]
        if self.config.hn_first_image and first_image is None:
            raise ValueError("HyperVLA.generate: this policy reads the episode's first image (hn_first_image)")
        was_training = self.training
        self.eval()
        try:
            params = self.generated_params(instructions, first_image.float() if first_image is not None else None)
        finally:
            self.train(was_training)
        return Specialist(self.vision, self.head_net, self.action_head, params, self)

    def episode_predictor(self, instruction: str, first_frame: torch.Tensor) -> Specialist:
        """One HN call for the episode; the generated :class:`Specialist` acts alone at every step."""
        return self.generate([instruction], first_frame)

    @property
    def specialist(self) -> Specialist | None:
        """The specialist of the current episode (generated by the first ``select_action`` after ``reset``)."""
        return self._specialist

    @torch.no_grad()
    def select_action(self, batch: Batch) -> torch.Tensor:
        """(B, A). The first call after ``reset()`` generates the specialist from the batch's instruction
        and first frame (``context.<image_key>``, else the current frame: at an episode's first step they
        are the same); later calls run the cached specialist only."""
        if self._specialist is None:
            key = self.observation_key
            first = batch.get(keys.context_key(key), batch.get(key))
            self._specialist = self.generate(instructions_of(batch), first)
        if not self._queue:
            images = self.images(batch)  # eval mode: no augmentation
            state = batch_key(batch, keys.OBS_STATE, "HyperVLA.select_action")
            chunk = self._specialist(images, state)  # (B, K, A)
            self._queue.extend(chunk[:, : self.config.n_action_steps].unbind(1))
        return self._queue.popleft()

    def reset(self) -> None:
        super().reset()
        self._specialist = None
