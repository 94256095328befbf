"""What the three VLA policies share: the config fields, the encoders, normalisation and LeRobot's API.

Policy API (LeRobot's)::

    loss, info = policy(batch)                 # forward: masked MSE on the normalised action chunk
    chunk = policy.predict_action_chunk(batch) # (B, K, A) actions, unnormalised, no gradients
    action = policy.select_action(batch)       # (B, A), from a queue of n_action_steps actions per chunk
    policy.reset()                             # at every episode start
    policy.save_pretrained(dir); Policy.from_pretrained(dir)   # config.json + model.safetensors

Batch keys (:mod:`hyperpolicy.keys`)::

    observation.images.<cam>            (B, 3, H, W) float in [0, 1]   (config.image_key)
    context.observation.images.<cam>    (B, 3, H, W) the episode's first frame (HyperVLA's HN)
    observation.state                   (B, S) end-effector xyz + gripper
    instruction                         list of B strings (falls back to ``task``)
    action, action_is_pad               (B, K, A), (B, K) (training only)

Normalisation: ``set_stats`` takes the dataset's statistics (``DemoDataset.stats``); states and actions
are standardised inside the policy and the statistics are saved with its weights (identity until set).
The frozen text encoder is not part of the weights: ``config.text_encoder`` names its folder.
"""

from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import json
import math
import os
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from torch import nn

from hyperpolicy import keys
from hyperpolicy.runs.checkpoint import architecture_mismatch, weights_mismatch
from hyperpolicy.runs.errors import CheckpointError
from hyperpolicy.utils.config import check_field_types, config_from_dict
from hyperpolicy.utils.io import atomic_path, atomic_write_json, sha256_file
from hyperpolicy.vla.encoders import VISION_KINDS, ImageAugment, StateEncoder, TextEncoder, build_vision
from hyperpolicy.vla.encoders.vision import ARCH_FIELDS, load_encoder_folder
from hyperpolicy.vla.policies.heads import HEAD_KINDS, ActionHead

Batch = dict[str, Any]
CONFIG_FILE, WEIGHTS_FILE = "config.json", "model.safetensors"
OBS_KINDS = ("image", "state")
"""``VLAConfig.obs``: the camera frame, or the simulator's full state in its place."""
_RESTORING = contextvars.ContextVar("hyperpolicy_vla_restoring", default=False)
PRESET_NAMES = ("thesis", "cpu")
"""Model-size presets every VLA policy answers (``VLAConfig.presets``): ``thesis`` is the thesis' size
(Octo-Small's for the monolithic VLA), ``cpu`` fits a 2-core machine."""


@dataclass(frozen=True)
class VLAConfig:
    """Fields every VLA policy has: data dimensions, encoders, augmentation. Subclasses add the model."""

    state_dim: int = 4
    """S: proprioceptive state width (Meta-World: end-effector xyz + gripper opening)."""
    action_dim: int = 4
    """A: action width (Meta-World: dx, dy, dz, gripper)."""
    chunk_size: int = 4
    """K: actions predicted per step (an action chunk)."""
    n_action_steps: int = 1
    """Actions of each predicted chunk that ``select_action`` executes before predicting again (<= K)."""
    image_key: str = "observation.images.corner"
    """Batch key of the camera image the policy sees."""
    obs: str = "image"
    """What replaces proprio's missing object information: ``image`` (the camera frame through the vision encoder)
    or ``state`` (the simulator's full state, ``observation.environment_state``, through an MLP tokenizer: the
    benchmark's fast check; no camera is rendered)."""
    env_state_dim: int = 39
    """E: width of ``observation.environment_state`` (``obs: state``; Meta-World 39)."""
    state_tokens: int = 4
    """``obs: state``: tokens the state tokenizer makes (they stand where the image tokens stand)."""
    state_token_dim: int = 64
    """``obs: state``: width of those tokens."""
    text_encoder: str = "minilm"
    """Frozen text encoder: ``minilm`` (the packaged all-MiniLM-L6-v2) or a local transformers folder (e.g. T5)."""
    max_text_tokens: int = 32
    """Instructions are truncated to this many tokens."""
    text_noise: float = 0.0
    """Training only: Gaussian noise added to the frozen instruction tokens, its std this multiple of the batch's
    token RMS, so that the policy reads a neighbourhood of the sentence embedding rather than one exact point (a
    new wording lands near it). 0: off; evaluation never adds it."""
    vision: str = "cnn"
    """Vision encoder: ``cnn`` or ``vit`` (from scratch) or ``dinov2`` (from ``vision_dir``)."""
    vision_dir: str | None = None
    """Local folder of a pretrained vision encoder: a transformers Dinov2Model (``vision: dinov2``, required), or a
    folder written by ``hyperpolicy vla pretrain-vision`` (``vision: cnn`` / ``vit``: the encoder starts from its
    weights; its kind, image_size and cnn_channels / vit_* must be the ones it was trained with). None: from
    scratch."""
    image_size: int = 64
    """Frames are resized to this side before the vision encoder (dinov2: a multiple of its patch size)."""
    cnn_channels: tuple[int, ...] = (32, 64, 128, 128)
    """CNN: output channels of each stride-2 conv; the last is the token width."""
    vit_patch: int = 8
    """ViT: patch side in pixels."""
    vit_dim: int = 128
    """ViT: token width."""
    vit_layers: int = 4
    """ViT: Transformer layers."""
    vit_heads: int = 4
    """ViT: attention heads."""
    vit_mlp: int = 256
    """ViT: MLP width."""
    freeze_vision: bool = False
    """Freeze the vision backbone (ablation; no gradients reach it)."""
    vision_lr_scale: float = 0.1
    """LR of the vision backbone relative to the rest (``param_groups``; the thesis fine-tunes DINOv2 at 0.1)."""
    aug_shift: int = 4
    """Training augmentation: random shift by up to this many pixels (0: off)."""
    aug_crop_scale: float = 1.0
    """Training augmentation: random resized crop of side >= this fraction (1: off)."""
    aug_brightness: float = 0.1
    """Training augmentation: brightness jitter factor range 1 +- this (0: off)."""
    aug_contrast: float = 0.1
    """Training augmentation: contrast jitter factor range 1 +- this (0: off)."""
    aug_saturation: float = 0.1
    """Training augmentation: saturation jitter factor range 1 +- this (0: off)."""
    head: str = "mse"
    """Action head: ``mse`` (linear, MSE loss) or ``diffusion`` (DDPM noise-prediction MLP; the thesis' ablation)."""
    diffusion_steps: int = 20
    """Diffusion head: denoising steps (Octo: 20)."""
    diffusion_hidden: int = 256
    """Diffusion head: width of the two hidden layers of the noise-prediction MLP."""
    diffusion_time_dim: int = 32
    """Diffusion head: width of the sinusoidal step embedding."""
    diffusion_clip: float = 5.0
    """Diffusion head: predicted (normalised) chunks are clipped to +- this during sampling."""

    def __post_init__(self) -> None:
        name = type(self).__name__
        check_field_types(self)  # a string where a number belongs is named, not compared with '<='
        for f in ("state_dim", "action_dim", "chunk_size", "n_action_steps", "max_text_tokens", "image_size"):
            if getattr(self, f) <= 0:
                raise ValueError(f"{name}.{f} must be positive, got {getattr(self, f)}")
        if not math.isfinite(self.text_noise) or self.text_noise < 0:
            raise ValueError(f"{name}.text_noise must be a finite number >= 0, got {self.text_noise}")
        if self.n_action_steps > self.chunk_size:
            raise ValueError(f"{name}.n_action_steps ({self.n_action_steps}) > chunk_size ({self.chunk_size})")
        if self.obs not in OBS_KINDS:
            raise ValueError(f"{name}.obs: '{self.obs}' not in {OBS_KINDS}")
        if min(self.env_state_dim, self.state_tokens, self.state_token_dim) <= 0:
            raise ValueError(f"{name}: env_state_dim, state_tokens and state_token_dim must be positive")
        if self.vision not in VISION_KINDS:
            raise ValueError(f"{name}.vision: '{self.vision}' not in {VISION_KINDS}")
        if self.vision == "dinov2" and not self.vision_dir:
            raise ValueError(f"{name}.vision_dir: vision 'dinov2' needs a local Dinov2Model folder")
        if self.vision_dir and self.obs != "image":
            raise ValueError(f"{name}.vision_dir: a pretrained vision encoder needs obs 'image', not '{self.obs}'")
        if not keys.is_image_key(self.image_key):
            raise ValueError(f"{name}.image_key: '{self.image_key}' is not an image key ({keys.OBS_IMAGES}.<camera>)")
        if self.head not in HEAD_KINDS:
            raise ValueError(f"{name}.head: '{self.head}' not in {HEAD_KINDS}")
        if min(self.diffusion_steps, self.diffusion_hidden, self.diffusion_time_dim) <= 0 or self.diffusion_clip <= 0:
            raise ValueError(f"{name}: diffusion_steps, diffusion_hidden, diffusion_time_dim and diffusion_clip "
                             f"must be positive")
        if self.vision_lr_scale < 0:
            raise ValueError(f"{name}.vision_lr_scale must be >= 0, got {self.vision_lr_scale}")

    @classmethod
    def presets(cls) -> dict[str, dict[str, Any]]:
        """Preset name (``PRESET_NAMES``) -> config fields; subclasses set their model sizes."""
        return {name: {} for name in PRESET_NAMES}

    @classmethod
    def from_dict(cls, data: dict[str, Any], what: str | None = None) -> VLAConfig:
        return config_from_dict(cls, data, what)

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> VLAConfig:
        """The config of preset ``name`` with ``overrides`` on top (unknown fields are errors)."""
        presets = cls.presets()
        if name not in presets:
            raise ValueError(f"{cls.__name__}: unknown preset '{name}', expected one of {sorted(presets)}")
        return cls.from_dict({**presets[name], **overrides})

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@contextlib.contextmanager
def restoring_weights() -> Iterator[None]:
    """Policies built inside this block get all their weights from a checkpoint next: a ``cnn`` / ``vit`` encoder is
    not initialised from ``vision_dir`` (``from_pretrained`` uses it, so a saved policy loads without that folder; a
    ``dinov2`` encoder still reads its folder, which holds its architecture)."""
    token = _RESTORING.set(True)
    try:
        yield
    finally:
        _RESTORING.reset(token)


def batch_key(batch: Batch, key: str, what: str) -> Any:
    """``batch[key]``; a KeyError naming the key and the batch's keys when it is missing."""
    if key not in batch:
        raise KeyError(f"{what}: the batch has no '{key}' (keys: {sorted(batch)})")
    return batch[key]


def instructions_of(batch: Batch) -> list[str]:
    """The batch's instructions (``instruction``, else the canonical ``task``) as a list of strings."""
    value = batch.get(keys.INSTRUCTION, batch.get(keys.TASK))
    if value is None:
        raise KeyError(f"the batch has no '{keys.INSTRUCTION}' or '{keys.TASK}' (keys: {sorted(batch)})")
    return [value] if isinstance(value, str) else list(value)


def tasks_of(batch: Batch) -> list[str]:
    """The batch's canonical tasks (``task``, else its ``instruction``) as a list of strings: what the policies
    that look a task up by name (ST-LoRA's adapters, the task-embedding CNN's rows) key on."""
    task = batch.get(keys.TASK)
    if task is None:
        return instructions_of(batch)
    return [task] if isinstance(task, str) else list(task)


class VLAPolicy(nn.Module):
    """Base of the VLA policies: vision encoder, augmentation, normalisation, action queue, checkpoints.

    Subclasses set ``name`` / ``config_class`` / ``label`` / ``zero_shot`` / ``uses_text``, build
    ``self.action_head`` (``make_action_head``) and implement ``embed``: the readout embedding and the action head's
    tensors for a batch.
    """

    name: ClassVar[str]
    config_class: ClassVar[type[VLAConfig]]
    label: ClassVar[str]
    """Human-readable method name, as the benches and reports print it (``policy_class(name).label``)."""
    zero_shot: ClassVar[bool]
    """Whether the policy can act on a task it was not trained on: it is told the task by its instruction and holds
    no per-task weights (the base policy reads no instruction; the task-embedding CNN and ST-LoRA hold one
    embedding or adapter per training task)."""
    uses_text: ClassVar[bool] = True
    adapts: ClassVar[str | None] = None
    """The policy type of the pretrained run this policy adapts (``vla train --pretrained RUN``); None: trained
    from scratch."""
    hn_calls_per_episode: ClassVar[int] = 0
    """Hypernetwork calls per closed-loop episode (:meth:`episode_predictor`): 1 for the generating policies."""

    def __init__(self, config: VLAConfig, text_encoder: TextEncoder | None = None):
        super().__init__()
        if type(config) is not self.config_class:
            raise TypeError(f"{type(self).__name__} needs a {self.config_class.__name__}, got {type(config).__name__}")
        self.config = config
        c = config
        self.text: TextEncoder | None = None
        if self.uses_text:
            if text_encoder is not None and text_encoder.name != c.text_encoder:
                raise ValueError(f"text encoder '{text_encoder.name}' given, but config.text_encoder is "
                                 f"'{c.text_encoder}'")
            self.text = text_encoder or TextEncoder(c.text_encoder, c.max_text_tokens)
        if c.obs == "state":
            self.vision = StateEncoder(c.env_state_dim, c.state_token_dim, c.state_tokens)
        else:
            self.vision = build_vision(c.vision, image_size=c.image_size, cnn_channels=c.cnn_channels,
                                       vit_patch=c.vit_patch, vit_dim=c.vit_dim, vit_layers=c.vit_layers,
                                       vit_heads=c.vit_heads, vit_mlp=c.vit_mlp, folder=c.vision_dir)
            if c.vision in ARCH_FIELDS and c.vision_dir and not _RESTORING.get():
                load_encoder_folder(self.vision, c.vision, c.to_dict(), c.vision_dir, type(c).__name__)
        if c.freeze_vision:
            self.vision.requires_grad_(False)
        self.augment = ImageAugment(c.aug_shift, c.aug_crop_scale, c.aug_brightness, c.aug_contrast,
                                    c.aug_saturation)
        self.register_buffer("state_mean", torch.zeros(c.state_dim))
        self.register_buffer("state_std", torch.ones(c.state_dim))
        self.register_buffer("action_mean", torch.zeros(c.action_dim))
        self.register_buffer("action_std", torch.ones(c.action_dim))
        self._queue: deque[torch.Tensor] = deque()

    # --- normalisation ----------------------------------------------------------------------------------

    def set_stats(self, stats: dict[str, dict[str, torch.Tensor]], eps: float = 1e-3) -> None:
        """Standardise states and actions with a dataset's statistics (``DemoDataset.stats``)."""
        for key, mean, std, dim in ((keys.OBS_STATE, self.state_mean, self.state_std, self.config.state_dim),
                                    (keys.ACTION, self.action_mean, self.action_std, self.config.action_dim)):
            if key not in stats:
                raise KeyError(f"set_stats: no statistics for '{key}' (have {sorted(stats)})")
            m, s = torch.as_tensor(stats[key]["mean"]).float(), torch.as_tensor(stats[key]["std"]).float()
            if m.shape != (dim,) or s.shape != (dim,):
                raise ValueError(f"set_stats: '{key}' statistics have shape {tuple(m.shape)}, expected ({dim},)")
            mean.copy_(m)
            std.copy_(s.clamp_min(eps))
        if self.config.obs == "state":
            if keys.OBS_ENV_STATE not in stats:
                raise KeyError(f"set_stats: obs 'state' needs statistics for '{keys.OBS_ENV_STATE}' (have "
                               f"{sorted(stats)})")
            st = stats[keys.OBS_ENV_STATE]
            self.vision.set_stats(torch.as_tensor(st["mean"]).float(), torch.as_tensor(st["std"]).float())

    def normalize_state(self, state: torch.Tensor) -> torch.Tensor:
        return (state - self.state_mean) / self.state_std

    def unnormalize_action(self, action: torch.Tensor) -> torch.Tensor:
        return action * self.action_std + self.action_mean

    # --- batch access -----------------------------------------------------------------------------------

    @property
    def observation_key(self) -> str:
        """Batch key of what the vision encoder reads: ``config.image_key``, or the environment state (``obs``)."""
        return keys.OBS_ENV_STATE if self.config.obs == "state" else self.config.image_key

    def images(self, batch: Batch, key: str | None = None) -> torch.Tensor:
        """The batch's frames under ``key`` (default: ``observation_key``), augmented in training; with ``obs:
        state`` the (B, E) environment states, as they are."""
        key = key or self.observation_key
        x = batch_key(batch, key, type(self).__name__)
        if self.config.obs == "state":
            if not torch.is_tensor(x) or x.dim() != 2:
                raise ValueError(f"{type(self).__name__}: '{key}' must be a (B, {self.config.env_state_dim}) "
                                 f"tensor, got {tuple(x.shape) if torch.is_tensor(x) else type(x).__name__}")
            return x.float()
        if not torch.is_tensor(x) or x.dim() != 4:
            raise ValueError(f"{type(self).__name__}: '{key}' must be a (B, 3, H, W) tensor in [0, 1], got "
                             f"{tuple(x.shape) if torch.is_tensor(x) else type(x).__name__}")
        return self.augment(x.float())

    def encode(self, batch: Batch, key: str | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """The one way a policy sees its observation: (tokens (B, N, D_v), pooled (B, D_v)) of the frames under
        ``key`` (default: ``observation_key``). The cached features of a frozen encoder where the batch carries them
        (``keys.feature_keys``, written by the trainer with ``cache_features``: ``vla.features``), else
        ``self.vision`` on the (augmented) frames."""
        key = key or self.observation_key
        tk, pk = keys.feature_keys(key)
        if tk in batch:
            return batch[tk], batch[pk]
        return self.vision(self.images(batch, key))

    def state(self, batch: Batch) -> torch.Tensor:
        s = batch_key(batch, keys.OBS_STATE, type(self).__name__).float()
        if s.dim() != 2 or s.shape[1] != self.config.state_dim:
            raise ValueError(f"{type(self).__name__}: '{keys.OBS_STATE}' must be (B, {self.config.state_dim}), "
                             f"got {tuple(s.shape)}")
        return self.normalize_state(s)  # (B, S)

    def text_tokens(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, T, D_text) frozen instruction tokens and their (B, T) padding mask."""
        return self.encode_text(instructions_of(batch))

    def encode_text(self, instructions: Sequence[str]) -> tuple[torch.Tensor, torch.Tensor]:
        """The one way a policy reads instructions: (B, T, D_text) frozen tokens, and ``text_noise`` on them in
        training mode; (B, T) padding mask."""
        assert self.text is not None
        tokens, pad = self.text.encode(list(instructions), device=self.state_mean.device)
        noise = self.config.text_noise
        if self.training and noise > 0:  # the global RNG: vla.train seeds it from (seed, step, rank)
            rms = tokens[~pad].pow(2).mean().sqrt()  # scalar over valid tokens (the encoder is frozen: no grad)
            tokens = tokens + noise * rms * torch.randn_like(tokens)
        return tokens, pad

    # --- the policy API ---------------------------------------------------------------------------------

    def make_action_head(self, d: int) -> ActionHead:
        """The config's action head (``head``) on a readout of width ``d``."""
        c = self.config
        return ActionHead(c.head, d, c.chunk_size, c.action_dim, diffusion_steps=c.diffusion_steps,
                          diffusion_hidden=c.diffusion_hidden, diffusion_time_dim=c.diffusion_time_dim,
                          diffusion_clip=c.diffusion_clip)

    def embed(self, batch: Batch) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:  # pragma: no cover - interface
        """(readout (B, d), the action head's tensors: shared, or generated (B, *shape)) for ``batch``."""
        raise NotImplementedError

    def predict_normalized(self, batch: Batch) -> torch.Tensor:
        """The normalised action chunk (B, K, A) for ``batch`` (a DDPM sample with the diffusion head)."""
        z, params = self.embed(batch)
        return self.action_head.predict(z, params)

    def forward(self, batch: Batch) -> tuple[torch.Tensor, dict[str, float]]:
        """Behaviour-cloning loss over the chunk steps that are not padding, on normalised actions: the MSE of
        the predicted chunk (``mse`` head) or the DDPM noise MSE (``diffusion``). Returns (loss, {"loss"})."""
        c = self.config
        target = batch_key(batch, keys.ACTION, type(self).__name__).float()
        if target.dim() != 3 or target.shape[1:] != (c.chunk_size, c.action_dim):
            raise ValueError(f"{type(self).__name__}: '{keys.ACTION}' must be (B, {c.chunk_size}, {c.action_dim}), "
                             f"got {tuple(target.shape)} (the dataset's chunk_size must equal the policy's)")
        pad = batch.get(keys.ACTION_IS_PAD)
        valid = torch.ones(target.shape[:2]) if pad is None else (~pad.bool()).float()  # (B, K)
        valid = valid.to(target.device)
        z, params = self.embed(batch)  # (B, d), head tensors
        loss = self.action_head.loss(z, params, (target - self.action_mean) / self.action_std, valid)
        return loss, {"loss": float(loss.detach())}

    @torch.no_grad()
    def predict_action_chunk(self, batch: Batch) -> torch.Tensor:
        """(B, K, A) actions in the environment's units."""
        return self.unnormalize_action(self.predict_normalized(batch))

    @torch.no_grad()
    def select_action(self, batch: Batch) -> torch.Tensor:
        """(B, A): the next action; a new chunk is predicted every ``n_action_steps`` calls."""
        if not self._queue:
            chunk = self.predict_action_chunk(batch)  # (B, K, A)
            self._queue.extend(chunk[:, : self.config.n_action_steps].unbind(1))
        return self._queue.popleft()

    def reset(self) -> None:
        """Forget the episode: the action queue (and, for HyperVLA, the generated specialist)."""
        self._queue.clear()

    @classmethod
    def data_config_fields(cls, tasks: Sequence[str]) -> dict[str, Any]:
        """Config fields that the training data decides besides its widths, from its canonical task instructions
        (ST-LoRA: one adapter per task); the trainer passes them unless the user set them."""
        return {}

    def episode_predictor(self, instruction: str, first_frame: torch.Tensor
                          ) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
        """For one closed-loop episode: ``predict(frame (1, 3, H, W), state (1, S)) -> chunk (1, K, A)`` in env
        units, no gradients. This default runs the whole network at every step; a generating policy (HyperVLA,
        HyperLoRA) calls its hypernetwork here, once for the episode."""
        key = self.observation_key  # the camera, or the environment state for obs 'state'

        @torch.no_grad()
        def predict(frame: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
            batch = {key: frame, keys.context_key(key): first_frame, keys.OBS_STATE: state,
                     keys.INSTRUCTION: [instruction]}
            return self.predict_action_chunk(batch)

        return predict

    # --- optimisation -----------------------------------------------------------------------------------

    def head_parameters(self) -> list[nn.Parameter]:
        """Parameters that get the hypernetwork-head weight decay (HyperVLA: the HN's output heads)."""
        return []

    def param_groups(self, lr: float, weight_decay: float = 0.0, head_weight_decay: float = 0.05
                     ) -> list[dict[str, Any]]:
        """AdamW parameter groups: ``vision`` at ``lr * vision_lr_scale`` (absent when frozen), ``heads``
        (HN output heads) with ``head_weight_decay``, and ``rest``. Each dict has a ``name``."""
        vision = [p for p in self.vision.parameters() if p.requires_grad]
        heads = [p for p in self.head_parameters() if p.requires_grad]
        taken = {id(p) for p in vision + heads}
        rest = [p for p in self.parameters() if p.requires_grad and id(p) not in taken]
        groups = [{"name": "vision", "params": vision, "lr": lr * self.config.vision_lr_scale,
                   "weight_decay": weight_decay},
                  {"name": "heads", "params": heads, "lr": lr, "weight_decay": head_weight_decay},
                  {"name": "rest", "params": rest, "lr": lr, "weight_decay": weight_decay}]
        return [g for g in groups if g["params"]]

    # --- checkpoints ------------------------------------------------------------------------------------

    def load_state_dict(self, state_dict, strict: bool = True, assign: bool = False):
        """``nn.Module.load_state_dict``; a tensor whose shape differs from this policy's (weights trained with
        another architecture than the config that built the policy) raises ``CheckpointError`` naming the tensor
        and the config fields that may have changed, not torch's list of size mismatches."""
        own = self.state_dict()
        wrong = [(k, tuple(v.shape), tuple(own[k].shape)) for k, v in state_dict.items()
                 if k in own and tuple(v.shape) != tuple(own[k].shape)]
        if wrong:
            raise CheckpointError(architecture_mismatch(self.config, wrong))
        return super().load_state_dict(state_dict, strict=strict, assign=assign)

    def saved_state_dict(self) -> dict[str, torch.Tensor]:
        """The tensors ``save_pretrained`` writes (all of them; an adapted policy leaves out its frozen base)."""
        return self.state_dict()

    def save_pretrained(self, directory: str | os.PathLike) -> Path:
        """Write ``config.json`` (policy type, config, sha256 of the weights) and ``model.safetensors``,
        each atomically (temp file + rename); the weights go first, so an interrupted save never leaves a
        config describing weights that are not there. Non-finite weights are refused."""
        directory = Path(directory)
        tensors = {k: v.detach().cpu().contiguous() for k, v in self.saved_state_dict().items()}
        bad = [k for k, v in tensors.items() if v.is_floating_point() and not torch.isfinite(v).all()]
        if bad:
            raise ValueError(f"save_pretrained: refusing to save non-finite weights {bad[:5]}")
        with atomic_path(directory / WEIGHTS_FILE) as tmp:
            save_file(tensors, str(tmp))
            digest = sha256_file(tmp)
        atomic_write_json(directory / CONFIG_FILE, {"type": self.name, **self.config.to_dict(),
                                                    "model_sha256": digest})
        return directory

    @classmethod
    def from_pretrained(cls, directory: str | os.PathLike, text_encoder: TextEncoder | None = None) -> VLAPolicy:
        """The policy saved in ``directory`` by ``save_pretrained``; ``CheckpointError`` naming the file when
        it is missing, truncated, corrupt, of another policy type or does not fit the architecture."""
        _, config, tensors, path = read_pretrained(directory, cls.name)
        with restoring_weights():
            policy = cls(config_from_dict(cls.config_class, config, f"{Path(directory) / CONFIG_FILE}"),
                         text_encoder)
        mismatch = weights_mismatch(policy.state_dict(), tensors)
        if mismatch:
            raise CheckpointError(f"{path}: weights do not fit the {cls.name} config in {CONFIG_FILE} ({mismatch})")
        policy.load_state_dict(tensors)
        return policy.eval()


def read_pretrained_config(directory: str | os.PathLike) -> tuple[str, dict[str, Any]]:
    """(policy type, the rest of config.json) of a ``save_pretrained`` folder; ``CheckpointError`` naming the
    file when a file is missing or config.json is not a JSON object with a policy ``type``."""
    directory = Path(directory)
    cfg_path = directory / CONFIG_FILE
    for p in (cfg_path, directory / WEIGHTS_FILE):
        if not p.is_file():
            raise CheckpointError(f"{p}: missing (expected a folder written by save_pretrained)")
    try:
        config = json.loads(cfg_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CheckpointError(f"{cfg_path}: not valid JSON ({e})") from None
    if not isinstance(config, dict) or "type" not in config:
        raise CheckpointError(f"{cfg_path}: no policy 'type'")
    return config.pop("type"), config


def read_pretrained(directory: str | os.PathLike, expected_type: str | None = None
                    ) -> tuple[str, dict[str, Any], dict[str, torch.Tensor], Path]:
    """(policy type, config fields, weights, weights path) of a ``save_pretrained`` folder, checked: files present,
    config valid JSON of the expected policy type, weights' sha256 as recorded."""
    directory = Path(directory)
    cfg_path, path = directory / CONFIG_FILE, directory / WEIGHTS_FILE
    kind, config = read_pretrained_config(directory)
    if expected_type is not None and kind != expected_type:
        raise CheckpointError(f"{cfg_path}: a '{kind}' policy, not '{expected_type}'")
    digest = config.pop("model_sha256", None)
    if digest is not None and sha256_file(path) != digest:
        raise CheckpointError(f"{path}: sha256 does not match {cfg_path} (truncated or corrupt file)")
    try:
        tensors = load_file(str(path))
    except (SafetensorError, OSError, ValueError) as e:
        raise CheckpointError(f"{path}: unreadable safetensors file ({e})") from None
    return kind, config, tensors, path


def std_normal_spec_fan_in(std: float) -> int:
    """The ``fan_in`` that makes ``ParamSpec(..., "normal", fan_in)`` draw N(0, std^2)."""
    return int(round(1.0 / std**2))


