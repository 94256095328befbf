"""Behaviour cloning of the VLA policies (``hypervla``, ``monolithic``, ``base``) and adaptation of a pretrained
monolithic VLA with LoRA (``hyperlora``, ``mt-lora``, ``st-lora``, ``--pretrained RUN``): one readable loop.

    # SETUP   dataset (checked: schema, NaNs, images, instructions), the policy with the dataset's dimensions
    #         and statistics (an adapting policy: on the frozen EMA policy of the --pretrained run), AdamW
    #         over the policy's param groups (weight decay 0.05 on the HN heads), the EMA; with
    #         cache_features, the frozen encoder's features of every frame (``vla.features``);
    #         nothing is written before all of it succeeded (no half-written run for bad input)
    # SAMPLE  a task-balanced batch drawn from (seed, step) alone, so a resumed run draws what the
    #         uninterrupted one did; under torchrun each rank takes its share of the one global batch
    # STEP    forward in training mode (paraphrase sampling, image augmentation; ``--precision bf16``: under
    #         bfloat16 autocast), backward, the ranks' mean gradient, clipping, warm-up + rsqrt LR, AdamW, EMA update
    # LOG     metrics.jsonl + TensorBoard every ``log_every`` steps; a tqdm bar on rank 0
    # SAVE    atomic checkpoints (rank 0): training weights, optimizer, the EMA; bit-identical ``--resume``

The run directory (``runs.RunDir``) records ``kind: "vla"``, this config, the policy config actually built
and the environment settings of the dataset (camera, image size, episode limit), which evaluation reuses.
Next to it, ``RUN/lerobot/`` holds what LeRobot writes for a policy (:func:`write_lerobot_folder`, at every
checkpoint): its ``config.json`` (``type``, ``input_features``, ``output_features``, ``normalization_mapping``),
``train_config.json`` and the normaliser statistics of its pre- and post-processor as safetensors files.
:func:`load_vla_run` returns a :class:`~hyperpolicy.runs.Run` whose ``policy`` carries the EMA weights.

Adaptation (a policy whose class ``adapts`` a pretrained type): ``pretrained`` names a finished or unfinished VLA
run of that type; its EMA policy at the newest intact checkpoint is exported once as a ``save_pretrained`` folder
(``RUN/pretrained/<checkpoint>/`` of the pretrained run, :func:`pretrained_folder`), which the adapted policy loads
frozen (``config.base``; its sha256 is recorded). The adapted run's checkpoints and EMA hold the trainable parts
only (``VLAPolicy.saved_state_dict``); the loop is the same loop.

Shapes: B batch, K chunk length, A action width, S state width.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hyperpolicy import keys
from hyperpolicy.data.dataset import DatasetConfig, DemoDataset, TaskBalancedSampler, few_shot_episodes
from hyperpolicy.data.errors import DatasetError
from hyperpolicy.data.lerobot import INFO_PATH, TASKS_PATH
from hyperpolicy.runs import (
    CheckpointError,
    Run,
    RunDir,
    TrainingDivergedError,
    load_checkpoint,
    load_model_weights,
    save_checkpoint,
    training_run,
)
from hyperpolicy.runs.checkpoint import optimizer_from_tensors
from hyperpolicy.runs.layout import LEROBOT
from hyperpolicy.runs.lock import RunStopped, StopRequest
from hyperpolicy.utils.config import check_field_types, config_from_dict, non_finite
from hyperpolicy.utils.dist import (
    average_gradients,
    barrier,
    check_ranks_agree,
    dist_info,
    init_distributed,
    mean_over_ranks,
    shutdown_distributed,
)
from hyperpolicy.utils.io import atomic_dir, atomic_path, atomic_write_json
from hyperpolicy.utils.precision import PRECISIONS, autocast
from hyperpolicy.vla.encoders import TextEncoder
from hyperpolicy.vla.features import check_cacheable, compute_features
from hyperpolicy.vla.policies import POLICIES, PRESET_NAMES, VLAPolicy, make_config, policy_class
from hyperpolicy.vla.policies.common import restoring_weights

KIND = "vla"
WHAT = "VLA run"
"""How messages name a run of this trainer (``runs.layout.KIND_NAMES``)."""
EMA_PREFIX = "ema/"
TIMING_KEYS = ("time", "samples_per_s")
"""Metrics fields that depend on the machine's speed (everything else in a row is reproducible)."""
TRAIN_PRESETS: dict[str, dict[str, Any]] = {
    # the thesis: 100k steps of batch 256, 2k warm-up (REFERENCE.md §5)
    "thesis": {"steps": 100_000, "batch_size": 256, "warmup_steps": 2_000},
    # 2 CPU cores: what the plain image BC needed (12-25 min on one core)
    "cpu": {"steps": 3_000, "batch_size": 64, "warmup_steps": 200},
}


@dataclass(frozen=True)
class VLATrainConfig:
    """``hyperpolicy vla train``: behaviour cloning of one VLA policy on one demonstration dataset."""

    data: str
    """LeRobot v3.0 dataset directory (e.g. from ``hyperpolicy demos collect``)."""
    policy: str = "hypervla"
    """VLA policy to train: hypervla, monolithic, base or task_cnn; or hyperlora, mt-lora or st-lora to adapt
    --pretrained."""
    pretrained: str | None = None
    """VLA run of the pretrained monolithic VLA that hyperlora / mt-lora / st-lora adapt (its EMA weights at the
    newest checkpoint, frozen; the LoRA adapters and the action head are trained)."""
    init_from: str | None = None
    """Full fine-tuning: a VLA run of this same (from-scratch) policy type whose EMA weights at its newest intact
    checkpoint initialise every parameter of this run, all of them trained. The architecture and the normalisation
    statistics are that run's; ``policy_overrides`` may change only the fields that leave the weights' shapes alone
    (augmentation, the action queue, the vision LR)."""
    preset: str = "cpu"
    """Model size and schedule preset: ``thesis`` or ``cpu``."""
    policy_overrides: dict[str, Any] = field(default_factory=dict)
    """Policy config fields changed from the preset (state/action width and image key come from the dataset)."""
    steps: int = 3_000
    """Gradient steps (all ranks together take one step per global batch)."""
    batch_size: int = 64
    """Global batch size (split evenly across torchrun ranks)."""
    lr: float = 3e-4
    """Peak learning rate (the vision backbone gets vision_lr_scale of it)."""
    warmup_steps: int = 200
    """Linear warm-up steps before the inverse-square-root decay."""
    rsqrt_timescale: int = 10_000
    """Octo's rsqrt decay after the warm-up: lr * 1 / sqrt((s + timescale) / timescale), s = steps since warm-up."""
    weight_decay: float = 0.0
    """AdamW weight decay of every parameter outside the HN heads."""
    head_weight_decay: float = 0.05
    """AdamW weight decay of the hypernetwork's output heads (the thesis' 0.05)."""
    ema_decay: float = 0.999
    """Decay of the exponential moving average of the weights that evaluation uses (0: the last weights)."""
    max_grad_norm: float = 1.0
    """Gradient clipping: largest global gradient norm."""
    episodes_per_task: int | None = None
    """K-shot training: only the first K episodes of every task of the dataset (``few_shot_episodes``; None: all);
    normalisation statistics come from those episodes."""
    paraphrase: bool = True
    """Draw each sample's instruction among its task's sentence and paraphrases."""
    balanced: bool = True
    """Task-balanced sampling (every task equally likely); off: frames uniformly."""
    seed: int = 0
    """Seed of the initialisation, the batches and the augmentation."""
    log_every: int = 50
    """Steps per metrics row (the loss is the mean over them)."""
    checkpoint_every: int = 500
    """Steps per checkpoint (and at the end)."""
    keep_checkpoints: int = 3
    """Checkpoints kept on disk (older ones are deleted)."""
    device: str = "cpu"
    """Torch device: cpu, cuda, or auto (cuda when available)."""
    progress: bool = True
    """Show a tqdm progress bar (rank 0)."""
    cache_features: bool = False
    """Run the frozen vision encoder once over the dataset's frames and train on its cached features
    (``vla.features``): a step costs the heads only. Needs a frozen backbone (``freeze_vision``, e.g. a pretrained
    ``vision_dir``; an adapted VLA's base is frozen) and augmentation off; evaluation runs the same encoder live."""
    precision: str = "fp32"
    """fp32, or bf16: the forward pass and the loss under torch.autocast with bfloat16 (LeRobot's use_amp); the
    weights, their gradients, AdamW's state, the EMA and the checkpoints stay float32. On a 2-core CPU bf16 gave no
    clear speed-up (docs/results/precision_bf16.md)."""

    def __post_init__(self) -> None:
        check_field_types(self)
        if self.precision not in PRECISIONS:
            raise ValueError(f"VLATrainConfig.precision: '{self.precision}' is not one of {', '.join(PRECISIONS)}")
        if self.policy not in POLICIES:
            raise ValueError(f"VLATrainConfig.policy: unknown policy '{self.policy}', expected one of "
                             f"{sorted(POLICIES)}")
        if self.preset not in PRESET_NAMES:
            raise ValueError(f"VLATrainConfig.preset: '{self.preset}' not in {PRESET_NAMES}")
        if self.episodes_per_task is not None and self.episodes_per_task < 1:
            raise ValueError(f"VLATrainConfig.episodes_per_task must be >= 1 or None, got {self.episodes_per_task}")
        for f in ("steps", "batch_size", "log_every", "checkpoint_every", "rsqrt_timescale", "keep_checkpoints"):
            if getattr(self, f) < 1:
                raise ValueError(f"VLATrainConfig.{f} must be >= 1, got {getattr(self, f)}")
        if self.warmup_steps < 0 or self.lr <= 0 or self.max_grad_norm <= 0:
            raise ValueError("VLATrainConfig: need warmup_steps >= 0, lr > 0 and max_grad_norm > 0")
        if not 0 <= self.ema_decay < 1:
            raise ValueError(f"VLATrainConfig.ema_decay must be in [0, 1), got {self.ema_decay}")
        if self.weight_decay < 0 or self.head_weight_decay < 0:
            raise ValueError("VLATrainConfig: weight decays must be >= 0")
        if self.device not in ("cpu", "cuda", "auto") and not self.device.startswith("cuda:"):
            raise ValueError(f"VLATrainConfig.device: '{self.device}' is not cpu, cuda[:N] or auto")
        if not isinstance(self.policy_overrides, dict):
            raise ValueError("VLATrainConfig.policy_overrides must be a JSON object")
        adapts = POLICIES[self.policy].adapts
        if adapts is not None and not self.pretrained:
            raise ValueError(f"VLATrainConfig.pretrained: the '{self.policy}' policy adapts a pretrained '{adapts}' "
                             f"VLA; name its run with --pretrained RUN")
        if adapts is None and self.pretrained:
            raise ValueError(f"VLATrainConfig.pretrained: the '{self.policy}' policy is trained from scratch; "
                             f"--pretrained is for {sorted(k for k, c in POLICIES.items() if c.adapts)}")
        if self.init_from is not None and adapts is not None:
            scratch = sorted(k for k, c in POLICIES.items() if not c.adapts)
            raise ValueError(f"VLATrainConfig.init_from: the '{self.policy}' policy adapts --pretrained; --init-from "
                             f"is for the policies trained from scratch ({scratch})")
        if adapts is not None and "base" in self.policy_overrides:
            raise ValueError("VLATrainConfig.policy_overrides: 'base' is set from --pretrained, not given")
        object.__setattr__(self, "data", str(self.data))
        for f in ("pretrained", "init_from"):
            if getattr(self, f) is not None:
                object.__setattr__(self, f, str(getattr(self, f)))

    @classmethod
    def from_dict(cls, data: dict[str, Any], what: str | None = None) -> VLATrainConfig:
        overrides = data.get("policy_overrides")
        if isinstance(overrides, dict):  # a NaN in it names its own field, not 'policy_overrides'
            for k, v in overrides.items():
                bad = non_finite(v)
                if bad is not None:
                    raise ValueError(f"{what or cls.__name__}: field 'policy_overrides.{k}' must be a finite "
                                     f"number, got {bad}")
        return config_from_dict(cls, data, what)

    @classmethod
    def preset_config(cls, preset: str = "cpu", **fields: Any) -> VLATrainConfig:
        """The config of schedule ``preset`` (``TRAIN_PRESETS``) with ``fields`` on top."""
        if preset not in TRAIN_PRESETS:
            raise ValueError(f"unknown preset '{preset}', expected one of {sorted(TRAIN_PRESETS)}")
        return cls.from_dict({**TRAIN_PRESETS[preset], "preset": preset, **fields})

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def lr_factor(step: int, warmup: int, timescale: int) -> float:
    """Multiplier of the peak LR at ``step`` (0-based): linear warm-up from 1/warmup to 1 over ``warmup``
    steps, then Octo's inverse square root ``1 / sqrt((s + timescale) / timescale)``, s = steps after it."""
    if step < warmup:
        return (step + 1) / warmup
    return 1.0 / math.sqrt((step - warmup + timescale) / timescale)


# ---------------------------------------------------------------------------------------------- the data


def env_settings(dataset: DemoDataset, image_key: str) -> dict[str, Any]:
    """What evaluation needs to see what the policy saw: the suite, camera, image size and episode limit of the
    dataset (its ``meta/collection.json`` when it was collected here, else from the image feature)."""
    coll = dataset.meta.collection
    h, w, _ = dataset.meta.features[image_key].image_hwc
    camera = image_key[len(keys.OBS_IMAGES) + 1:]
    settings = {"suite": coll.get("suite"), "camera": coll.get("camera", camera),
                "image_size": int(coll.get("image_size", h)), "max_episode_steps": coll.get("max_episode_steps")}
    env_names = sorted({ep["hyperpolicy/env_name"] for ep in dataset.meta.episodes if ep.get("hyperpolicy/env_name")})
    return {**settings, "env_names": env_names, "has_paraphrases": any(dataset.meta.paraphrases)}


def data_fields(root: Path, overrides: dict[str, Any]) -> dict[str, Any]:
    """Policy config fields the dataset decides: the image key (its one camera, unless ``image_key`` is given),
    ``state_dim`` and ``action_dim``. A dataset without images, state, actions or instructions, or whose widths
    differ from given overrides, raises :class:`DatasetError` naming ``meta/info.json`` and the field."""
    from hyperpolicy.data.lerobot import DatasetMeta

    meta = DatasetMeta.load(root)
    info = root / INFO_PATH
    images = meta.image_keys
    if not images:
        raise DatasetError(f"{info}: features: no image feature ({keys.OBS_IMAGES}.<camera>); the VLA policies "
                           f"need camera frames")
    image_key = overrides.get("image_key")
    if image_key is None:
        if len(images) > 1:
            raise DatasetError(f"{info}: features: several cameras {images}; choose one with --image-key")
        image_key = images[0]
    elif image_key not in images:
        raise DatasetError(f"{info}: features: no '{image_key}' (image features: {images})")
    out = {"image_key": image_key}
    widths = [(keys.OBS_STATE, "state_dim"), (keys.ACTION, "action_dim")]
    if overrides.get("obs") == "state":
        widths.append((keys.OBS_ENV_STATE, "env_state_dim"))
    for key, fld in widths:
        if key not in meta.features:
            raise DatasetError(f"{info}: features: no '{key}' feature")
        shape = meta.features[key].shape
        if len(shape) != 1:
            raise DatasetError(f"{info}: features.{key}.shape: expected one axis, got {list(shape)}")
        if fld in overrides and overrides[fld] != shape[0]:
            raise DatasetError(f"{info}: features.{key}.shape is {list(shape)}, but the policy's {fld} is "
                               f"{overrides[fld]}")
        out[fld] = int(shape[0])
    if not meta.tasks or any(not str(t).strip() for t in meta.tasks):
        raise DatasetError(f"{root / TASKS_PATH}: task: every task needs an instruction (found {meta.tasks!r})")
    return out


def open_dataset(root: str | Path, chunk_size: int, image_key: str, paraphrase: bool,
                 episodes_per_task: int | None = None, obs: str = "image") -> DemoDataset:
    """The training dataset (checked on open by ``check_dataset``: files, schema, NaN/inf values), chunks of
    ``chunk_size`` actions, one camera, the episode's first frame as context (``obs: state``: no camera, the
    environment state and its first value instead); with ``episodes_per_task`` K, the first K episodes of every
    task (``few_shot_episodes``)."""
    episodes = None if episodes_per_task is None else tuple(few_shot_episodes(root, episodes_per_task))
    ds = DemoDataset(root, DatasetConfig(chunk_size=chunk_size, paraphrase=paraphrase, context_frame=True,
                                         image_keys=(image_key,) if obs == "image" else (), episodes=episodes))
    if len(ds) == 0:
        raise DatasetError(f"{Path(root) / INFO_PATH}: the dataset has no frames")
    if obs == "state" and keys.OBS_ENV_STATE not in ds.obs_keys:
        raise DatasetError(f"{Path(root) / INFO_PATH}: features: no '{keys.OBS_ENV_STATE}' (obs 'state' needs the "
                           f"simulator state)")
    return ds


def sample_indices(sampler: TaskBalancedSampler | None, n_items: int, batch_size: int, seed: int, step: int
                   ) -> np.ndarray:
    """(B,) item indices of step ``step``'s global batch: a pure function of (seed, step)."""
    if sampler is not None:
        sampler.set_epoch(step)  # TaskBalancedSampler draws from default_rng([seed, epoch])
        return np.fromiter(sampler, dtype=np.int64, count=batch_size)
    return np.random.default_rng([seed, step]).integers(n_items, size=batch_size)


def to_device(batch: dict[str, Any], device: torch.device) -> dict[str, Any]:
    return {k: v.to(device) if torch.is_tensor(v) else v for k, v in batch.items()}


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"VLATrainConfig.device: '{name}' asked for, but CUDA is not available")
    return torch.device(name)


# ---------------------------------------------------------------------------------------------- the EMA


def make_ema(policy: VLAPolicy, decay: float) -> torch.optim.swa_utils.AveragedModel:
    """The EMA of ``policy``'s weights and buffers (``torch.optim.swa_utils``; decay 0: a copy of the last
    weights). The frozen text encoder is shared, not copied (it is not part of the weights)."""
    from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

    text, policy.text = policy.text, None
    try:
        ema = AveragedModel(policy, multi_avg_fn=get_ema_multi_avg_fn(decay), use_buffers=True)
    finally:
        policy.text = text
    ema.module.text = text
    return ema


def ema_tensors(ema: torch.optim.swa_utils.AveragedModel) -> dict[str, torch.Tensor]:
    """The EMA's saved tensors (``saved_state_dict``: an adapted VLA's frozen base is left out) under ``ema/``."""
    out = {EMA_PREFIX + k: v.detach().cpu().contiguous() for k, v in ema.module.saved_state_dict().items()}
    out[EMA_PREFIX + "n_averaged"] = ema.n_averaged.detach().cpu().clone()
    return out


def load_ema(ema_module: torch.nn.Module, extra: dict[str, torch.Tensor], source: str) -> torch.Tensor:
    """Load the EMA weights of a checkpoint's extra tensors into ``ema_module``; returns ``n_averaged``."""
    tensors = {k[len(EMA_PREFIX):]: v for k, v in extra.items() if k.startswith(EMA_PREFIX)}
    n = tensors.pop("n_averaged", None)
    if n is None:
        raise CheckpointError(f"{source}: extra.safetensors has no EMA weights ('{EMA_PREFIX}n_averaged')")
    load_model_weights(ema_module, tensors, f"{source} (EMA)", expected=ema_module.saved_state_dict())
    return n


# ---------------------------------------------------------------------------------------------- the loop


def vla_run_of(run: str | Path, policy: str, flag: str) -> RunDir:
    """The run directory ``run`` named by ``flag``, checked to be a VLA run of ``policy``; else a
    ``CheckpointError`` naming the folder, or its ``config.json`` and field."""
    rd = RunDir(run)
    if not rd.path.is_dir():
        raise CheckpointError(f"{flag} {rd.path}: no such run directory")
    raw = rd.require_kind(KIND, f"a VLA run ({flag} needs a '{policy}' VLA run)")
    if raw.get("policy") != policy:
        raise CheckpointError(f"{rd.config_path}: policy is {raw.get('policy')!r}; {flag} needs a run of a "
                              f"'{policy}' VLA (hyperpolicy vla train --policy {policy})")
    return rd


def pretrained_folder(run: str | Path, kind: str, text: TextEncoder | None = None
                      ) -> tuple[Path, TextEncoder | None]:
    """The ``save_pretrained`` folder of the EMA policy that VLA run ``run`` holds at its newest intact checkpoint:
    ``RUN/pretrained/<checkpoint>/``, exported once (atomically) and then reused. ``CheckpointError`` naming the
    file and field when ``run`` is not a run of a ``kind`` VLA or has no checkpoint; nothing is written then.
    Returns (the folder, the text encoder the pretrained policy loaded, for reuse)."""
    rd = vla_run_of(run, kind, "--pretrained")
    source = load_vla_run(rd.path, text=text)
    folder = rd.pretrained_path(source.info["checkpoint"])
    if dist_info()[0] == 0 and not folder.is_dir():
        try:
            with atomic_dir(folder) as tmp:
                source.policy.save_pretrained(tmp)
        except OSError:  # another process exported it at the same time
            if not folder.is_dir():
                raise
    barrier()
    return folder, source.policy.text


def prepare(cfg: VLATrainConfig, text: TextEncoder | None = None, policy_config: dict[str, Any] | None = None,
            source: str = "the run's config.json") -> tuple[DemoDataset, VLAPolicy, dict[str, Any]]:
    """The checked dataset, the new policy (seeded, with the dataset's statistics) and the run's env settings.
    An adapting policy is built on the frozen policy of ``cfg.pretrained`` (:func:`pretrained_folder`).
    ``policy_config``: the policy config a run recorded (a resume: the architecture, and an adapted run's base
    folder and hash, come from the run, not from the pretrained run's newest checkpoint)."""
    root = Path(cfg.data)
    cls = policy_class(cfg.policy)
    overrides = dict(cfg.policy_overrides)
    fields = data_fields(root, overrides)  # the dataset's widths and camera
    if policy_config is not None:
        try:
            pcfg = config_from_dict(cls.config_class, policy_config, f"{source}: policy_config")
        except (TypeError, ValueError) as e:
            raise CheckpointError(str(e)) from e
        with restoring_weights():  # a resume: every weight comes from the run's checkpoint, not vision_dir
            return _build(cfg, cls, pcfg, root, text)
    if cfg.init_from is not None:
        return _init_from(cfg, cls, root, overrides, fields, text)
    if cls.adapts is not None:
        assert cfg.pretrained is not None  # VLATrainConfig checks it
        base, text = pretrained_folder(cfg.pretrained, cls.adapts, text)
        fields["base"] = str(base)
    from hyperpolicy.data.lerobot import DatasetMeta

    traits = cls.data_config_fields(DatasetMeta.load(root).tasks)  # e.g. ST-LoRA's tasks, unless given
    try:
        pcfg = make_config(cfg.policy, cfg.preset, **{**traits, **overrides, **fields})
    except TypeError as e:
        raise ValueError(f"policy_overrides: {e}") from e
    return _build(cfg, cls, pcfg, root, text)


def _init_from(cfg: VLATrainConfig, cls: type[VLAPolicy], root: Path, overrides: dict[str, Any],
               fields: dict[str, Any], text: TextEncoder | None) -> tuple[DemoDataset, VLAPolicy, dict[str, Any]]:
    """``prepare`` for full fine-tuning: the policy of run ``cfg.init_from`` (its architecture, EMA weights and
    statistics) on this run's dataset. ``CheckpointError`` naming the run's config when it is another policy type;
    ``ValueError`` naming the field when the dataset's widths or an override differ from the run's."""
    from hyperpolicy.vla.policies.hyperlora.configuration import ADAPTABLE_FIELDS

    rd = vla_run_of(cfg.init_from, cfg.policy, "--init-from")  # a run of the policy being trained
    source = load_vla_run(rd.path, text=text)
    pcfg = source.policy.config
    for f, v in {**fields, **overrides}.items():
        if not hasattr(pcfg, f):
            raise ValueError(f"policy_overrides: '{f}' is not a field of {type(pcfg).__name__}")
        if f not in ADAPTABLE_FIELDS and getattr(pcfg, f) != v:
            what = "the dataset gives" if f in fields else "policy_overrides sets"
            raise ValueError(f"policy_config.{f}: {what} {v!r} but the --init-from run {rd.path} has "
                             f"{getattr(pcfg, f)!r}; fine-tuning keeps that run's architecture and data widths")
    pcfg = dataclasses.replace(pcfg, **{f: v for f, v in overrides.items() if f in ADAPTABLE_FIELDS})
    ds, policy, env = _build(cfg, cls, pcfg, root, source.policy.text)
    policy.load_state_dict(source.policy.state_dict())  # its weights and its normalisation statistics
    return ds, policy, env


def _build(cfg: VLATrainConfig, cls: type[VLAPolicy], pcfg, root: Path, text: TextEncoder | None
           ) -> tuple[DemoDataset, VLAPolicy, dict[str, Any]]:
    """The dataset, the seeded policy of config ``pcfg`` with the dataset's statistics, the env settings."""
    ds = open_dataset(root, pcfg.chunk_size, pcfg.image_key, cfg.paraphrase, cfg.episodes_per_task,
                      getattr(pcfg, "obs", "image"))
    torch.manual_seed(cfg.seed)
    if text is not None and text.name != pcfg.text_encoder:
        text = None
    policy = cls(pcfg, text if cls.uses_text else None)
    policy.set_stats(ds.stats)
    return ds, policy, env_settings(ds, pcfg.image_key)


def train(cfg: VLATrainConfig, out: str | Path, resume: bool = False, log: Callable[[str], None] = print,
          max_steps: int | None = None, text: TextEncoder | None = None,
          resume_changes: Mapping[str, Any] | None = None) -> Path:
    """Train ``cfg.policy`` on ``cfg.data`` into run directory ``out`` (``resume``: continue it from its last
    intact checkpoint, with the config saved in the run, ``cfg`` unused); ``max_steps`` stops this call early (the
    run stays resumable). ``text`` reuses a loaded text encoder of the same name. Returns the run directory. Rank 0
    holds the run folder's lock throughout (:func:`training_run`: a new run that fails before its first checkpoint
    leaves nothing behind, and takes over a folder that such a failure left).

    ``resume_changes``: fields of the saved config that this resume changes (:data:`RESUME_CHANGES`: the budget,
    the dataset's new place, the logging); they reach ``config.json`` only once the resume has built the run's policy
    and loaded its checkpoint, so a resume that fails leaves the run as it was. SIGTERM (a cluster's pre-emption,
    or torchrun's agent): the current step ends, a checkpoint of it is written and :class:`RunStopped` says how to
    resume (the ranks agree on the step)."""
    if int(os.environ.get("RANK", "0")) != 0:  # torchrun: rank 0 alone writes (and locks) the run
        return _train(cfg, out, resume, log, max_steps, text, resume_changes)
    with training_run(out, WHAT, resume, log):
        return _train(cfg, out, resume, log, max_steps, text, resume_changes)


RESUME_CHANGES = ("data", "steps", "progress", "log_every", "checkpoint_every", "keep_checkpoints")
"""Fields that a resume may change (``train(resume_changes=...)``): the dataset's path (the same data, moved), the
budget (the rsqrt schedule does not depend on it) and what does not change what is trained."""


def _resumed_config(rd: RunDir, changes: Mapping[str, Any] | None) -> VLATrainConfig:
    """The saved config of run ``rd`` with ``changes`` (:data:`RESUME_CHANGES`) applied, in memory only."""
    cfg = saved_config(rd)
    if not changes:
        return cfg
    other = sorted(set(changes) - set(RESUME_CHANGES))
    if other:
        raise ValueError(f"resume_changes: {other} cannot change on resume (only {list(RESUME_CHANGES)})")
    return dataclasses.replace(cfg, **changes)


def _train(cfg: VLATrainConfig, out: str | Path, resume: bool, log: Callable[[str], None], max_steps: int | None,
           text: TextEncoder | None, resume_changes: Mapping[str, Any] | None = None) -> Path:
    from torch.utils.tensorboard import SummaryWriter
    from tqdm import tqdm

    rd = RunDir(out)
    started_dist = init_distributed()
    rank, world = dist_info()
    writer = sigterm = bar = None
    try:
        # ---------------------------------------------------------------------------------- SETUP
        if resume:
            cfg = _resumed_config(rd, resume_changes)
        elif rd.has_checkpoint():  # (rank 0 checked it, and took over a failed start, in training_run)
            raise FileExistsError(rd.holds_run_message(WHAT))
        if cfg.batch_size % world:
            raise ValueError(f"VLATrainConfig.batch_size {cfg.batch_size} is not divisible by the {world} ranks")
        device = resolve_device(cfg.device)
        ds, policy, env = prepare(cfg, text, rd.read_config().get("policy_config") if resume else None,
                                  str(rd.config_path))
        policy.to(device)
        feats = None
        if cfg.cache_features:  # before the run folder is written: a config that cannot cache leaves nothing
            check_cacheable(policy, "VLATrainConfig.cache_features")
            feats = compute_features(policy.vision, ds, policy.config.image_key, log=log if rank == 0 else None)
        optimizer = torch.optim.AdamW(policy.param_groups(cfg.lr, cfg.weight_decay, cfg.head_weight_decay))
        base_lrs = [g["lr"] for g in optimizer.param_groups]
        ema = make_ema(policy, cfg.ema_decay)
        sampler = TaskBalancedSampler(ds, num_samples=cfg.batch_size, seed=cfg.seed) if cfg.balanced else None
        step, pending = 0, []
        if resume:
            ckpt = load_checkpoint(rd.path)
            load_model_weights(policy, ckpt["model"], str(ckpt["path"]), expected=policy.saved_state_dict())
            optimizer_from_tensors(optimizer, ckpt["optimizer"], ckpt["optimizer_groups"])
            ema.n_averaged.copy_(load_ema(ema.module, ckpt["extra"], str(ckpt["path"])))
            state = ckpt["state"]
            if int(state.get("world_size", 1)) != world:
                raise CheckpointError(f"{ckpt['path']}: written by {state.get('world_size', 1)} ranks; resume it "
                                      f"with as many (not {world})")
            step, pending = int(state["step"]), list(state.get("pending_losses", []))
            if rank == 0:  # the resume has loaded: only now does the run change
                raw = rd.read_config()
                new = {**raw, **{k: getattr(cfg, k) for k in (resume_changes or {})}}
                if new != raw:
                    new.pop("kind", None)
                    rd.write_config(KIND, new)
                rd.truncate_metrics(step, key="step")
                rd.set_aside_checkpoints_after(ckpt["path"].name)
        elif rank == 0:  # everything above succeeded: only now does the run directory appear
            rd.write_config(KIND, {**cfg.to_dict(), "policy_config": policy.config.to_dict(), "env": env})
        writer = SummaryWriter(str(rd.tb_dir)) if rank == 0 else None
        n_params = sum(p.numel() for p in policy.parameters())
        n_trained = sum(p.numel() for p in policy.parameters() if p.requires_grad)
        if rank == 0 and step == 0:
            log(f"[vla] {cfg.policy} ({cfg.preset}): {n_params:,} params ({n_trained:,} trained); {len(ds):,} frames, "
                f"{len(ds.tasks)} tasks; {cfg.steps:,} steps of batch {cfg.batch_size}, world {world}, device {device}"
                f"{', bf16 autocast' if cfg.precision == 'bf16' else ''}")
        stop = cfg.steps if max_steps is None else min(cfg.steps, step + max_steps)
        bar = tqdm(total=cfg.steps, initial=step, desc=f"vla {cfg.policy}", unit="step",
                   disable=rank != 0 or not cfg.progress)
        t_log, n_log = time.perf_counter(), 0
        policy.train()
        sigterm = StopRequest().__enter__()  # SIGTERM: finish this step, checkpoint, stop
        while step < stop:
            # ------------------------------------------------------------------------------ SAMPLE
            idx = sample_indices(sampler, len(ds), cfg.batch_size, cfg.seed, step)[rank::world]  # this rank's share
            # paraphrase draws, augmentation (and diffusion noise) of this step and rank: a resumed run draws
            # what the uninterrupted one did
            torch.manual_seed(int(np.random.default_rng([cfg.seed, step, rank, 1]).integers(2**62)))
            if feats is None:
                batch = to_device(ds.get_batch(idx), device)
            else:  # the frozen encoder's cached features instead of the frames (no image is read)
                batch = to_device(feats.attach(ds.get_batch(idx, images=False)), device)
            # ------------------------------------------------------------------------------ STEP
            factor = lr_factor(step, cfg.warmup_steps, cfg.rsqrt_timescale)
            for g, base in zip(optimizer.param_groups, base_lrs):
                g["lr"] = base * factor
            with autocast(cfg.precision, device):
                loss, _ = policy(batch)
            loss = loss.float()  # bf16: the reduction may come out of autocast in bfloat16; fp32: unchanged
            if not torch.isfinite(loss):
                raise TrainingDivergedError(f"vla step {step}: loss is {loss.item()}")
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            average_gradients(policy.parameters())
            grad_norm = torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.max_grad_norm)
            if not torch.isfinite(grad_norm):
                raise TrainingDivergedError(f"vla step {step}: gradient norm is {grad_norm.item()}")
            optimizer.step()
            ema.update_parameters(policy)
            (mean_loss,) = mean_over_ranks(loss)
            pending.append(float(mean_loss))
            step += 1
            n_log += len(idx) * world
            bar.update(1)
            # ------------------------------------------------------------------------------ LOG
            if step % cfg.log_every == 0 or step == cfg.steps:
                now = time.perf_counter()
                row = {"step": step, "loss": float(np.mean(pending)), "lr": cfg.lr * factor,
                       "grad_norm": float(grad_norm), "samples_per_s": n_log / max(now - t_log, 1e-9),
                       "time": time.time()}
                pending, t_log, n_log = [], now, 0
                if rank == 0:
                    rd.append_metrics(row)
                    writer.add_scalar("losses/bc", row["loss"], step)
                    writer.add_scalar("charts/learning_rate", row["lr"], step)
                    writer.add_scalar("charts/samples_per_s", row["samples_per_s"], step)
                    writer.add_scalar("train/grad_norm", row["grad_norm"], step)
                    bar.set_postfix(loss=f"{row['loss']:.4f}")
                    if not cfg.progress:
                        log(f"[vla] step {step}/{cfg.steps} loss {row['loss']:.5f} lr {row['lr']:.2e} "
                            f"{row['samples_per_s']:.0f} samples/s")
            # ------------------------------------------------------------------------------ SAVE
            stopping = sigterm.requested() and step < stop  # a collective under torchrun: the ranks stop together
            if rank == 0 and (step % cfg.checkpoint_every == 0 or step == stop or stopping):
                save_checkpoint(rd.path, f"step_{step:07d}", policy, optimizer, ema_tensors(ema),
                                {"step": step, "done": step >= cfg.steps, "world_size": world,
                                 "pending_losses": pending}, keep=cfg.keep_checkpoints,
                                weights=policy.saved_state_dict())
                write_lerobot_folder(rd, cfg, ema.module, env, str(device))
            if stopping:
                barrier()  # the other ranks wait for rank 0's checkpoint
                raise RunStopped(f"stopped by SIGTERM after step {step}/{cfg.steps}; checkpoint step_{step:07d} is "
                                 f"written. Resume with: hyperpolicy vla train --out {rd.path} --resume")
        if world > 1:
            check_ranks_agree(list(policy.parameters()) + list(ema.module.parameters()), rd.path / "ddp_check.json")
    finally:  # also on a failure: the event file is complete (or removed with a failed start's files)
        if bar is not None:
            bar.close()
        if sigterm is not None:
            sigterm.__exit__()
        if writer is not None:
            writer.close()
        shutdown_distributed(started_dist)
    return rd.path


# ---------------------------------------------------------------------------------------------- LeRobot's files


LEROBOT_DIR = LEROBOT
"""``RUN/lerobot/`` (``RunDir.lerobot_dir``): the run's policy as LeRobot describes one (its own ``config.json``,
so that the run's ``config.json`` and its checks stay as they are)."""
PREPROCESSOR, POSTPROCESSOR = "policy_preprocessor", "policy_postprocessor"
PREPROCESSOR_STATS = f"{PREPROCESSOR}_step_0_normalizer_processor.safetensors"
POSTPROCESSOR_STATS = f"{POSTPROCESSOR}_step_0_unnormalizer_processor.safetensors"
NORMALIZATION_MAPPING = {"VISUAL": "IDENTITY", "STATE": "MEAN_STD", "ENV": "MEAN_STD", "ACTION": "MEAN_STD"}
"""LeRobot's FeatureType -> NormalizationMode of the VLA policies: frames enter as floats in [0, 1] (the vision
encoder normalises them itself), states and actions are standardised."""


def normaliser_stats(policy: VLAPolicy) -> dict[str, dict[str, torch.Tensor]]:
    """Feature -> {"mean", "std"}: the statistics ``policy`` standardises with (std already floored), on the CPU:
    ``observation.state``, ``action``, and ``observation.environment_state`` for obs 'state'."""
    out = {keys.OBS_STATE: {"mean": policy.state_mean, "std": policy.state_std},
           keys.ACTION: {"mean": policy.action_mean, "std": policy.action_std}}
    if getattr(policy.config, "obs", "image") == "state":
        out[keys.OBS_ENV_STATE] = {"mean": policy.vision.mean, "std": policy.vision.std}
    return {k: {s: t.detach().cpu().float().clone().contiguous() for s, t in v.items()} for k, v in out.items()}


def lerobot_features(pcfg, image_size: int | None = None) -> tuple[dict[str, dict[str, Any]], dict[str, Any]]:
    """(input_features, output_features) of a VLA policy config in LeRobot's form: key -> {type, shape}, images
    (C, H, W) of ``image_size`` (the frames the policy is fed: the dataset's, which evaluation renders; default the
    config's). The instruction is LeRobot's ``task`` string, not a feature; the context frame is the episode's
    first ``input_features`` image."""
    if getattr(pcfg, "obs", "image") == "state":
        seen = {keys.OBS_ENV_STATE: {"type": "ENV", "shape": [int(pcfg.env_state_dim)]}}
    else:
        size = int(image_size or pcfg.image_size)
        seen = {pcfg.image_key: {"type": "VISUAL", "shape": [3, size, size]}}
    inputs = {**seen, keys.OBS_STATE: {"type": "STATE", "shape": [int(pcfg.state_dim)]}}
    return inputs, {keys.ACTION: {"type": "ACTION", "shape": [int(pcfg.action_dim)]}}


def lerobot_policy_config(policy: VLAPolicy, device: str = "cpu", image_size: int | None = None) -> dict[str, Any]:
    """LeRobot's policy ``config.json``: ``type``, one observation step, the features (:func:`lerobot_features`),
    the normalisation mapping, then every field of the policy's config."""
    inputs, outputs = lerobot_features(policy.config, image_size)
    return {"type": policy.name, "n_obs_steps": 1, "normalization_mapping": dict(NORMALIZATION_MAPPING),
            "input_features": inputs, "output_features": outputs, "device": device, "use_amp": False,
            **policy.config.to_dict()}


def lerobot_train_config(cfg: VLATrainConfig, policy_config: dict[str, Any], env: dict[str, Any],
                         out: Path) -> dict[str, Any]:
    """LeRobot's ``train_config.json`` of this run (dataset, env, policy, schedule, optimiser); ``hyperpolicy``
    holds the exact training config (as in the run's ``config.json``)."""
    env_cfg = None
    if env.get("suite") == "metaworld":
        env_cfg = {"type": "metaworld", "task": ",".join(env.get("env_names") or []) or None,
                   "episode_length": env.get("max_episode_steps")}
    return {"dataset": {"repo_id": Path(cfg.data).name, "root": cfg.data}, "env": env_cfg, "policy": policy_config,
            "output_dir": str(out), "job_name": f"vla_{cfg.policy}", "resume": False, "seed": cfg.seed,
            "num_workers": 0, "batch_size": cfg.batch_size, "steps": cfg.steps, "eval_freq": 0,
            "log_freq": cfg.log_every, "save_checkpoint": True, "save_freq": cfg.checkpoint_every,
            "use_policy_training_preset": False,
            "optimizer": {"type": "adamw", "lr": cfg.lr, "weight_decay": cfg.weight_decay,
                          "grad_clip_norm": cfg.max_grad_norm},
            "scheduler": {"type": "warmup_rsqrt", "num_warmup_steps": cfg.warmup_steps,
                          "timescale": cfg.rsqrt_timescale},
            "hyperpolicy": {"kind": KIND, **cfg.to_dict()}}


def _processor(name: str, registry_name: str, features: dict[str, Any], state_file: str) -> dict[str, Any]:
    """A LeRobot processor pipeline file of one (un)normaliser step whose statistics are in ``state_file``
    (flat ``<feature>.<stat>`` keys). eps 0: the saved std is the one the policy divides by."""
    return {"name": name, "steps": [{"registry_name": registry_name, "config": {
        "eps": 0.0, "features": features, "norm_map": dict(NORMALIZATION_MAPPING)}, "state_file": state_file}]}


def write_lerobot_folder(rd: RunDir, cfg: VLATrainConfig, policy: VLAPolicy, env: dict[str, Any],
                         device: str = "cpu") -> Path:
    """Write ``RUN/lerobot/``: ``config.json`` (:func:`lerobot_policy_config`), ``train_config.json``, and the
    statistics of ``policy`` (:func:`normaliser_stats`) as LeRobot's processors save them:
    ``policy_preprocessor.json`` + its normaliser's safetensors (the observations' and the action's: LeRobot's
    training preprocessor normalises the target too) and ``policy_postprocessor.json`` + its unnormaliser's (the
    action's). Each file atomically, the statistics first; rewritten at every checkpoint (a resume may extend
    ``steps``). Returns the folder."""
    from safetensors.torch import save_file

    folder = rd.lerobot_dir
    stats = normaliser_stats(policy)
    flat = {f"{k}.{s}": t for k, v in stats.items() for s, t in v.items()}  # LeRobot's '<feature>.<stat>' keys
    pcfg = {**lerobot_policy_config(policy, device, env.get("image_size")), "use_amp": cfg.precision == "bf16"}
    inputs, outputs = pcfg["input_features"], pcfg["output_features"]
    for name, tensors in ((PREPROCESSOR_STATS, flat),
                          (POSTPROCESSOR_STATS, {k: v for k, v in flat.items() if k.startswith(keys.ACTION + ".")})):
        with atomic_path(folder / name, suffix=".safetensors") as tmp:
            save_file(tensors, str(tmp))
    atomic_write_json(folder / f"{PREPROCESSOR}.json",
                      _processor(PREPROCESSOR, "normalizer_processor", {**inputs, **outputs}, PREPROCESSOR_STATS))
    atomic_write_json(folder / f"{POSTPROCESSOR}.json",
                      _processor(POSTPROCESSOR, "unnormalizer_processor", outputs, POSTPROCESSOR_STATS))
    atomic_write_json(folder / "config.json", pcfg)
    atomic_write_json(folder / "train_config.json", lerobot_train_config(cfg, pcfg, env, rd.path.resolve()))
    return folder


# ---------------------------------------------------------------------------------------------- loading


def saved_config(rd: RunDir) -> VLATrainConfig:
    """The training config recorded in a VLA run's ``config.json``."""
    raw = rd.require_kind(KIND, "a VLA run")
    raw.pop("policy_config", None)
    raw.pop("env", None)
    try:
        return VLATrainConfig.from_dict(raw, str(rd.config_path))
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"{rd.config_path}: invalid VLA training config: {e}") from e


def load_vla_run(run: str | Path, checkpoint: str | None = None, text: TextEncoder | None = None) -> Run:
    """A VLA run's policy with its EMA weights, in eval mode, from the newest intact checkpoint (or ``checkpoint``).

    The architecture comes from ``RUN/config.json`` (``policy_config``), never from flags. ``Run.info`` holds the
    dataset's environment settings (``env``: suite, camera, image size, episode limit, training tasks)."""
    rd = RunDir(run)
    cfg = saved_config(rd)
    raw = rd.read_config()
    for k in ("policy_config", "env"):
        if not isinstance(raw.get(k), dict):
            raise CheckpointError(f"{rd.config_path}: missing field '{k}'")
    cls = policy_class(cfg.policy)
    try:
        pcfg = config_from_dict(cls.config_class, raw["policy_config"], f"{rd.config_path}: policy_config")
    except (TypeError, ValueError) as e:
        raise CheckpointError(str(e)) from e
    ckpt = load_checkpoint(rd.path, checkpoint)
    if text is not None and text.name != pcfg.text_encoder:
        text = None
    with restoring_weights():  # the checkpoint holds every weight: the run loads without its vision_dir folder
        policy = cls(pcfg, text if cls.uses_text else None)
    load_ema(policy, ckpt["extra"], str(ckpt["path"]))
    policy.eval()
    env = dict(raw["env"])
    return Run(KIND, cfg, policy, None, None, str(env.get("suite") or "unknown"),
               {k: env.get(k) for k in ("camera", "image_size", "max_episode_steps")}, rd.path,
               int(ckpt["state"]["step"]), "step", {"env": env, "checkpoint": ckpt["path"].name})
