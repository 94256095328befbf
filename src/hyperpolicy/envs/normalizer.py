"""Running observation normaliser that ignores padded entries.

Statistics are kept per element of the padded observation (e.g. (L, S) for the proprioceptive state)
with a per-element count, so a limb slot that only some robots fill is normalised with the samples
of those robots only; padded entries (mask False) never enter the statistics and normalise to 0.
The update is the exact parallel (Chan et al.) combination of batch moments, so the mean and variance
equal those of all masked samples seen so far.

>>> norm = RunningNormalizer((L, S))
>>> norm.update(obs[OBS_PROPRIO], obs[OBS_STATE_MASK])        # (B, L, S) values and mask
>>> x = norm.normalize(obs[OBS_PROPRIO], obs[OBS_STATE_MASK])  # (B, L, S), clipped to +-10

``state_dict()`` returns numpy arrays only (safetensors-ready); ``load_state_dict`` checks shapes.
``to_tensors(prefix)`` / ``RunningNormalizer.from_tensors(tensors, prefix)`` are how checkpoints store
and restore one (under ``obs/`` for observations); :func:`normalize_obs` applies one to an observation dict.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from hyperpolicy.keys import OBS_PROPRIO, OBS_STATE_MASK


class RunningNormalizer:
    def __init__(self, shape: tuple[int, ...] | int, clip: float = 10.0, eps: float = 1e-8):
        self.shape = (shape,) if isinstance(shape, int) else tuple(shape)
        if clip <= 0 or eps <= 0:
            raise ValueError(f"normalizer: clip and eps must be > 0, got clip={clip}, eps={eps}")
        self.clip, self.eps = float(clip), float(eps)
        self.mean = np.zeros(self.shape)
        self.var = np.ones(self.shape)
        self.count = np.zeros(self.shape)

    def _check(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        if x.shape[-len(self.shape) :] != self.shape:
            raise ValueError(f"normalizer: expected (..., {', '.join(map(str, self.shape))}), got {x.shape}")
        return x.reshape((-1,) + self.shape)

    def update(self, x: np.ndarray, mask: np.ndarray | None = None) -> None:
        """Add a batch ``x`` (..., *shape); only entries where ``mask`` (broadcastable) is True count."""
        shape = np.shape(x)
        x = self._check(x)
        m = (
            np.ones(x.shape, bool)
            if mask is None
            else np.broadcast_to(np.asarray(mask, bool), shape).reshape(x.shape)
        )
        if not np.isfinite(x[m]).all():
            raise ValueError("normalizer: non-finite values in the unmasked entries")
        w = m.astype(np.float64)
        n_b = w.sum(0)
        has = n_b > 0
        safe = np.where(has, n_b, 1.0)
        xm = np.where(m, x, 0.0)
        mean_b = xm.sum(0) / safe
        var_b = (w * (xm - mean_b) ** 2).sum(0) / safe
        n = self.count
        tot = n + n_b
        tot_safe = np.where(has, tot, 1.0)
        delta = mean_b - self.mean
        new_mean = self.mean + delta * n_b / tot_safe
        # with no previous samples the prior var (1) must not leak in: weight it by n = 0
        m2 = np.where(n > 0, self.var * n, 0.0) + var_b * n_b + delta**2 * n * n_b / tot_safe
        self.mean = np.where(has, new_mean, self.mean)
        self.var = np.where(has, m2 / tot_safe, self.var)
        self.count = tot

    def normalize(self, x: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """(x - mean) / sqrt(var + eps), clipped to +-clip; masked entries are 0. Keeps x's dtype."""
        x = np.asarray(x)
        out = np.clip((x - self.mean) / np.sqrt(self.var + self.eps), -self.clip, self.clip)
        if mask is not None:
            out = np.where(mask, out, 0.0)
        return out.astype(x.dtype if np.issubdtype(x.dtype, np.floating) else np.float32)

    def state_dict(self) -> dict[str, np.ndarray]:
        return {
            "mean": self.mean.copy(),
            "var": self.var.copy(),
            "count": self.count.copy(),
            "clip": np.array(self.clip),
            "eps": np.array(self.eps),
        }

    def to_tensors(self, prefix: str) -> dict[str, np.ndarray]:
        """The state under ``prefix`` (e.g. ``obs/mean``), ready to go into a checkpoint's extra tensors."""
        return {f"{prefix}{k}": v for k, v in self.state_dict().items()}

    @classmethod
    def from_tensors(cls, tensors: Mapping[str, Any], prefix: str, source: str = "checkpoint"
                     ) -> RunningNormalizer | None:
        """The normaliser stored under ``prefix`` in ``tensors`` (numpy arrays or torch tensors), or None if
        there is none. A malformed entry raises ``ValueError`` naming ``source``."""
        state = {k[len(prefix):]: np.asarray(v) for k, v in tensors.items() if k.startswith(prefix)}
        if not state:
            return None
        if "mean" not in state:
            raise ValueError(f"{source}: normaliser '{prefix}' has no '{prefix}mean'")
        norm = cls(tuple(state["mean"].shape))
        try:
            norm.load_state_dict(state)
        except ValueError as e:
            raise ValueError(f"{source}: {e}") from e
        return norm

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        missing = {"mean", "var", "count"} - set(state)
        if missing:
            raise ValueError(f"normalizer state: missing keys {sorted(missing)}")
        for k in ("mean", "var", "count"):
            if np.shape(state[k]) != self.shape:
                raise ValueError(
                    f"normalizer state '{k}': expected shape {self.shape}, got {np.shape(state[k])}"
                )
        self.mean = np.array(state["mean"], np.float64)
        self.var = np.array(state["var"], np.float64)
        self.count = np.array(state["count"], np.float64)
        if "clip" in state:
            self.clip = float(state["clip"])
        if "eps" in state:
            self.eps = float(state["eps"])


def normalize_obs(obs: dict[str, np.ndarray], norm: RunningNormalizer | None) -> dict[str, np.ndarray]:
    """``obs`` with its proprioceptive state normalised (float32; padded entries 0); unchanged if no ``norm``."""
    if norm is None:
        return obs
    return {**obs, OBS_PROPRIO: norm.normalize(obs[OBS_PROPRIO], obs[OBS_STATE_MASK]).astype(np.float32)}
