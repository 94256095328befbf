"""Cached features of a frozen vision encoder: the frames of a dataset go through the encoder once, not at every step.

With ``VLATrainConfig.cache_features`` (``vla train --cache-features``) and a policy whose vision backbone is frozen
(``freeze_vision``, typically a pretrained ``vision_dir`` encoder: the thesis' frozen DINOv2), the trainer computes
:class:`FrameFeatures` for every frame a batch may read (the sampled frames and their episodes' first frames), in
eval mode without gradients, and hands the policies ``features.<key>.tokens`` / ``features.<key>.pooled`` (and the
same under the context key) instead of the frames (``keys.feature_keys``). ``VLAPolicy.encode`` reads them where
they are present; closed-loop evaluation, which has no cache, runs the same frozen encoder on the live frames and
gets the same numbers (tested). A step then costs the heads only, so runs of 20k+ steps fit on a CPU.

Cached features hold no image augmentation: :func:`check_cacheable` refuses a policy config that augments
(``aug_*``), trains its encoder, or reads the simulator state, naming the fields.

Shapes: M cached frames, N tokens, D feature width.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from hyperpolicy import keys

AUG_OFF = {"aug_shift": 0, "aug_crop_scale": 1.0, "aug_brightness": 0.0, "aug_contrast": 0.0, "aug_saturation": 0.0}
"""The policy config's augmentation fields, all off: what cached features require."""


def check_cacheable(policy: torch.nn.Module, what: str = "cache_features") -> None:
    """ValueError naming ``what`` and the policy config fields that stop the features of ``policy``'s frames from
    being cached: an observation other than images, a vision backbone that trains (``freeze_vision`` off; an adapted
    VLA's base encoder is always frozen), augmentation on, or HN gradients into the backbone (``hn_image_grad``)."""
    config = policy.config
    name = type(config).__name__
    problems = []
    if getattr(config, "obs", "image") != "image":
        problems.append(f"{name}.obs is '{config.obs}' (features are of frames: obs 'image')")
    if any(p.requires_grad for p in policy.vision.parameters()):
        problems.append(f"{name}.freeze_vision is off (a backbone that trains changes its features every step)")
    on = [f"{f}={getattr(config, f)!r}" for f, off in AUG_OFF.items() if getattr(config, f, off) != off]
    if on:
        problems.append(f"augmentation is on ({', '.join(on)}; cached features are of the frames as recorded: set "
                        f"{', '.join(AUG_OFF)} to {', '.join(repr(v) for v in AUG_OFF.values())})")
    if getattr(config, "hn_image_grad", False):
        problems.append(f"{name}.hn_image_grad is on (HN gradients would reach the backbone)")
    if problems:
        raise ValueError(f"{what}: cannot cache the frozen encoder's features: " + "; ".join(problems))


@dataclass
class FrameFeatures:
    """A frozen encoder's output for some frames of a dataset, addressed by global frame id.

    Attributes: ``key`` (the camera), ``tokens`` (M, N, D), ``pooled`` (M, D), ``row`` (total frames,) int64: the
    row of each global frame id in ``tokens`` / ``pooled``, -1 where it was not computed.
    """

    key: str
    tokens: torch.Tensor
    pooled: torch.Tensor
    row: np.ndarray

    def lookup(self, ids: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """(tokens (B, N, D), pooled (B, D)) of global frame ids ``ids`` (B,)."""
        rows = self.row[np.asarray(ids, dtype=np.int64)]
        if (rows < 0).any():
            raise KeyError(f"features of {self.key}: frames {np.asarray(ids)[rows < 0][:5].tolist()} were not cached")
        r = torch.from_numpy(rows)
        return self.tokens[r], self.pooled[r]

    def attach(self, batch: dict[str, Any]) -> dict[str, Any]:
        """``batch`` (from ``DemoDataset.get_batch``, with its ``index`` and ``frame_index``) with the features of its
        frames and of their episodes' first frames under ``keys.feature_keys`` of the camera and its context key."""
        ids = batch[keys.INDEX].numpy()
        start = ids - batch[keys.FRAME_INDEX].numpy()  # (B,) the episodes' first frames
        for key, where in ((self.key, ids), (keys.context_key(self.key), start)):
            tk, pk = keys.feature_keys(key)
            batch[tk], batch[pk] = self.lookup(where)
        return batch


@torch.no_grad()
def compute_features(encoder: torch.nn.Module, dataset: Any, key: str, batch_size: int = 256,
                     log: Any = None) -> FrameFeatures:
    """Run the frozen ``encoder`` (eval mode, no gradients) over every frame of camera ``key`` that a batch of
    ``dataset`` (a ``DemoDataset``) may read. ``log``: called with a line when done."""
    ids = dataset.needed_frames()  # (M,) sorted global frame ids
    was_training = encoder.training
    encoder.eval()
    tokens, pooled = [], []
    try:
        for i in range(0, len(ids), batch_size):
            t, p = encoder(dataset.frames_chw(key, ids[i:i + batch_size]))  # (b, N, D), (b, D)
            tokens.append(t.float())
            pooled.append(p.float())
    finally:
        encoder.train(was_training)
    row = np.full(int(dataset.frames.episode_index.shape[0]), -1, dtype=np.int64)
    row[ids] = np.arange(len(ids))
    feats = FrameFeatures(key, torch.cat(tokens), torch.cat(pooled), row)
    if log is not None:
        t = feats.tokens
        log(f"[vla] cached the frozen encoder's features of {len(ids):,} frames ({tuple(t.shape[1:])} tokens, "
            f"{(t.numel() + feats.pooled.numel()) * 4 / 2**20:.0f} MiB)")
    return feats
