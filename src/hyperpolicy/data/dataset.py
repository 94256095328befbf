"""PyTorch access to LeRobot v3.0 demonstration datasets: dataset, task-balanced sampler, splits.

One item (keys from :mod:`hyperpolicy.keys`; batched by the default collate)::

    observation.images.<cam>            (C, H, W) float32 in [0, 1]         batch (B, C, H, W)
    observation.state                   (S,) float32                        batch (B, S)
    observation.environment_state       (E,) float32 (when the dataset has it)
    action                              (K, A) float32, chunk of K actions  batch (B, K, A)
    action_is_pad                       (K,) bool, True past the episode end
    context.observation.images.<cam>    (C, H, W): the episode's first frame (HyperVLA context)
    context.observation.environment_state  (E,): the episode's first simulator state (when recorded)
    task / instruction                  str: canonical task / random paraphrase when asked
    task_index, episode_index, frame_index, index    int64

Past the episode end the chunk repeats the last action and ``action_is_pad`` is True.
Decoded frames are cached (``cache="lazy"`` fills the cache on first use, ``"preload"`` decodes
everything when the dataset is built, ``"none"`` decodes every time).

Cameras stored as video features (MP4, dtype ``video``) give the same items as PNG image columns: the same
keys, (C, H, W) float32 in [0, 1]. With a cache, the first use of a frame decodes its whole episode (one seek,
one forward pass) into the cache; ``cache="none"`` decodes only the frames asked for.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from torch.utils.data import Dataset, Sampler

from hyperpolicy import keys
from hyperpolicy.data.errors import DatasetError
from hyperpolicy.data.lerobot import STATS_PATH, DatasetMeta, Feature, stats_problems, stats_shape
from hyperpolicy.data.reader import Frames, load_frames
from hyperpolicy.envs.manipulation.instructions import HELDOUT_SENTENCES
from hyperpolicy.utils.config import config_from_dict


@dataclass
class DatasetConfig:
    """How to read a demonstration dataset for training."""

    chunk_size: int = 1
    """K: actions per item, starting at the item's frame."""
    paraphrase: bool = False
    """Draw ``instruction`` at random among the task and its paraphrases (training)."""
    context_frame: bool = True
    """Add the episode's first frame of every camera under ``context.<image key>`` (and its first environment
    state under ``context.observation.environment_state``)."""
    image_keys: tuple[str, ...] | None = None
    """Cameras to load (None: all image features)."""
    episodes: tuple[int, ...] | None = None
    """Episode indices to use (None: all); see :func:`split_episodes`."""
    cache: Literal["lazy", "preload", "none"] = "lazy"
    """Decoded-frame cache policy."""
    tolerance_s: float = 1e-4
    """Video features: how far (s) the frame found for a timestamp may be from it (LeRobot's ``tolerance_s``)."""
    check: bool = True
    """Run the cheap dataset checks when opening (raise DatasetError on problems)."""

    def __post_init__(self) -> None:
        if self.chunk_size < 1:
            raise ValueError(f"DatasetConfig.chunk_size: {self.chunk_size} < 1")
        if self.cache not in ("lazy", "preload", "none"):
            raise ValueError(f"DatasetConfig.cache: {self.cache!r} not in lazy/preload/none")
        if not self.tolerance_s > 0:
            raise ValueError(f"DatasetConfig.tolerance_s: {self.tolerance_s} is not > 0")
        if self.image_keys is not None:
            self.image_keys = tuple(self.image_keys)
        if self.episodes is not None:
            self.episodes = tuple(int(e) for e in self.episodes)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DatasetConfig:
        return config_from_dict(cls, d)


class DemoDataset(Dataset):
    """Frames of a LeRobot v3.0 dataset as training items; see the module docstring."""

    def __init__(self, root: str | Path, config: DatasetConfig | None = None, **overrides: Any) -> None:
        config = config or DatasetConfig()
        if overrides:
            config = dataclasses.replace(config, **overrides)
        self.config = config
        self.root = Path(root)
        if config.check:
            from hyperpolicy.data.check import require_valid

            require_valid(self.root, full=False)  # what the readers below rely on (see check.py)
        self.meta = DatasetMeta.load(self.root)
        if keys.ACTION not in self.meta.features:
            raise DatasetError(f"{self.root / 'meta/info.json'}: features: no '{keys.ACTION}' feature")
        all_images = self.meta.image_keys
        self.image_keys = list(config.image_keys) if config.image_keys is not None else all_images
        unknown = [k for k in self.image_keys if k not in all_images]
        if unknown:
            raise DatasetError(f"{self.root}: image feature(s) {unknown} not in {all_images}")
        skip = set(all_images) - set(self.image_keys)
        self.frames: Frames = load_frames(self.meta, [k for k in self.meta.features if k not in skip],
                                          tolerance_s=config.tolerance_s)
        self.obs_keys = [
            k
            for k, f in self.meta.features.items()
            if k.startswith("observation.") and not f.is_camera and k in self.frames.numeric
        ]
        n_ep = len(self.meta.episodes)
        episodes = range(n_ep) if config.episodes is None else config.episodes
        bad = [e for e in episodes if not 0 <= e < n_ep]
        if bad:
            raise DatasetError(f"{self.root}: episode(s) {bad[:5]} out of range 0..{n_ep - 1}")
        self.episodes = list(episodes)
        starts, lengths = self.frames.episode_start, self.frames.episode_length
        # (N_selected,) global frame ids of the selected episodes
        self._ids = (
            np.concatenate([np.arange(starts[e], starts[e] + lengths[e]) for e in self.episodes])
            if self.episodes
            else np.zeros(0, dtype=np.int64)
        )
        self.tasks = self.meta.tasks
        # the task's sentence, then its paraphrases less the held-out ones that evaluation tells (an older dataset
        # stored them): a wording evaluated as new is never trained on
        self.instructions = [[t, *(x for x in p if x not in HELDOUT_SENTENCES)]
                             for t, p in zip(self.meta.tasks, self.meta.paraphrases)]
        self._actions = self.frames.numeric[keys.ACTION].astype(np.float32)  # (N, A)
        self._obs = {k: self.frames.numeric[k].astype(np.float32) for k in self.obs_keys}
        self._cache: dict[str, np.ndarray] = {}
        self._cached: dict[str, np.ndarray] = {}
        if config.cache != "none":
            for k in self.image_keys:
                h, w, c = self.meta.features[k].image_hwc
                self._cache[k] = np.empty((len(self.frames), h, w, c), dtype=np.uint8)  # (N, H, W, C)
                self._cached[k] = np.zeros(len(self.frames), dtype=bool)
        if config.cache == "preload":
            self.preload()

    # --- public helpers ------------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self._ids)

    @property
    def stats(self) -> dict[str, dict[str, torch.Tensor]]:
        """Normalisation statistics: key -> {mean, std, min, max} tensors; from meta/stats.json, or, when
        ``config.episodes`` selects episodes, pooled exactly over those episodes (their episode-table stats)."""
        if self.config.episodes is None:
            return load_stats(self.root, self.meta.features)
        from hyperpolicy.data.lerobot import stats_from_episode_rows

        rows = [self.meta.episodes[e] for e in sorted(set(self.episodes))]
        raw = stats_from_episode_rows(rows, self.meta.features)
        where = f"{self.root / 'meta/episodes'}: stats/<key>/<stat> columns of the selected episodes"
        return stats_tensors(raw, self.meta.features, where)

    def frame_task_index(self) -> np.ndarray:
        """(len(self),) task index of every item (for samplers)."""
        return self.frames.task_index[self._ids]

    def preload(self) -> None:
        """Decode every selected frame into the cache (do it before forking DataLoader workers)."""
        ids = self.needed_frames()
        for k in self.image_keys:
            if k in self.frames.video_keys:
                self._fill_video(k, ids)
                continue
            for g in ids:
                self._image(k, int(g))

    # --- items -----------------------------------------------------------------------------------

    def _image(self, key: str, g: int) -> np.ndarray:
        if key in self._cache:
            if not self._cached[key][g]:
                if key in self.frames.video_keys:
                    self._fill_video(key, np.array([g]))
                else:
                    self._cache[key][g] = self.frames.image(key, g)  # checked: DatasetError naming file and row
                    self._cached[key][g] = True
            return self._cache[key][g]
        return self.frames.image(key, g)

    def _fill_video(self, key: str, ids: np.ndarray) -> None:
        """Decode the whole episodes of frames ``ids`` of video feature ``key`` into the cache (one pass each)."""
        f = self.frames
        for e in np.unique(f.episode_index[ids]):
            start, n = int(f.episode_start[e]), int(f.episode_length[e])
            ep_ids = np.arange(start, start + n)
            todo = ep_ids[~self._cached[key][ep_ids]]
            if todo.size:
                self._cache[key][todo] = f.video_frames(key, todo)  # DatasetError naming file, key, episode, time
                self._cached[key][todo] = True

    @staticmethod
    def _chw(image: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).float().div_(255.0)  # (C, H, W)

    def __getitem__(self, i):
        if isinstance(i, list | tuple | np.ndarray | torch.Tensor):
            return self.get_batch(i)
        g = int(self._ids[i])
        e = int(self.frames.episode_index[g])
        start = int(self.frames.episode_start[e])
        end = start + int(self.frames.episode_length[e])  # exclusive
        k = self.config.chunk_size
        idx = g + np.arange(k)  # (K,)
        pad = idx >= end
        idx = np.minimum(idx, end - 1)
        t = int(self.frames.task_index[g])
        item: dict[str, Any] = {
            keys.ACTION: torch.from_numpy(self._actions[idx]),  # (K, A)
            keys.ACTION_IS_PAD: torch.from_numpy(pad),  # (K,)
            keys.TASK_INDEX: t,
            keys.EPISODE_INDEX: e,
            keys.FRAME_INDEX: g - start,
            keys.INDEX: g,
            keys.TASK: self.tasks[t],
        }
        choices = self.instructions[t]
        if self.config.paraphrase and len(choices) > 1:
            item[keys.INSTRUCTION] = choices[int(torch.randint(len(choices), ()).item())]
        else:
            item[keys.INSTRUCTION] = choices[0]
        for key, arr in self._obs.items():
            item[key] = torch.from_numpy(arr[g])
            if self.config.context_frame and key == keys.OBS_ENV_STATE:
                item[keys.context_key(key)] = torch.from_numpy(arr[start])
        for key in self.image_keys:
            item[key] = self._chw(self._image(key, g))
            if self.config.context_frame:
                item[keys.context_key(key)] = self._chw(self._image(key, start))
        return item

    def get_batch(self, indices, images: bool = True) -> dict[str, Any]:
        """A whole batch at once with vectorised gathers (same keys as items, batched; ~5x faster
        than collating items). Used by :func:`make_loader`. ``images`` off: no frames are read (a trainer that
        reads cached features of them, ``vla.features``)."""
        ids = self._ids[np.asarray(indices, dtype=np.int64)]  # (B,) global frame ids
        ep = self.frames.episode_index[ids]
        start = self.frames.episode_start[ep]
        end = start + self.frames.episode_length[ep]  # (B,) exclusive
        grid = ids[:, None] + np.arange(self.config.chunk_size)[None, :]  # (B, K)
        pad = grid >= end[:, None]
        grid = np.minimum(grid, end[:, None] - 1)
        task = self.frames.task_index[ids]
        batch: dict[str, Any] = {
            keys.ACTION: torch.from_numpy(self._actions[grid]),  # (B, K, A)
            keys.ACTION_IS_PAD: torch.from_numpy(pad),  # (B, K)
            keys.TASK_INDEX: torch.from_numpy(task),
            keys.EPISODE_INDEX: torch.from_numpy(ep),
            keys.FRAME_INDEX: torch.from_numpy(ids - start),
            keys.INDEX: torch.from_numpy(ids),
            keys.TASK: [self.tasks[t] for t in task],
        }
        if self.config.paraphrase:
            draws = torch.rand(len(ids)).tolist()
            batch[keys.INSTRUCTION] = [
                self.instructions[t][int(u * len(self.instructions[t]))] for t, u in zip(task, draws)
            ]
        else:
            batch[keys.INSTRUCTION] = [self.instructions[t][0] for t in task]
        for key, arr in self._obs.items():
            batch[key] = torch.from_numpy(arr[ids])
            if self.config.context_frame and key == keys.OBS_ENV_STATE:
                batch[keys.context_key(key)] = torch.from_numpy(arr[start])  # (B, E) the episode's first state
        for key in self.image_keys if images else ():
            batch[key] = self._images_chw(key, ids)  # (B, C, H, W)
            if self.config.context_frame:
                batch[keys.context_key(key)] = self._images_chw(key, start)
        return batch

    def frames_chw(self, key: str, ids: np.ndarray) -> torch.Tensor:
        """(B, C, H, W) float frames in [0, 1] of camera ``key`` at global frame ids ``ids`` (through the cache)."""
        return self._images_chw(key, np.asarray(ids, dtype=np.int64))

    def needed_frames(self) -> np.ndarray:
        """Sorted global ids of every frame a batch may read: the selected items and their episodes' first frames."""
        needed = set(self._ids.tolist())
        needed.update(int(self.frames.episode_start[e]) for e in self.episodes)
        return np.array(sorted(needed), dtype=np.int64)

    def _images_chw(self, key: str, ids: np.ndarray) -> torch.Tensor:
        if key in self._cache:
            if key in self.frames.video_keys:
                self._fill_video(key, ids[~self._cached[key][ids]])
            for g in ids[~self._cached[key][ids]]:
                self._image(key, int(g))
            hwc = self._cache[key][ids]  # (B, H, W, C) uint8
        elif key in self.frames.video_keys:
            hwc = self.frames.video_frames(key, ids)  # (B, H, W, C) uint8
        else:
            hwc = np.stack([self.frames.image(key, int(g)) for g in ids])
        return torch.from_numpy(hwc).permute(0, 3, 1, 2).float().div_(255.0)  # (B, C, H, W)


def make_loader(
    dataset: DemoDataset,
    batch_size: int,
    sampler: Sampler[int] | None = None,
    shuffle: bool = True,
    drop_last: bool = False,
    num_workers: int = 0,
    seed: int = 0,
) -> torch.utils.data.DataLoader:
    """A DataLoader that fetches whole batches with :meth:`DemoDataset.get_batch`.

    ``sampler`` defaults to a seeded random permutation (``shuffle``) or sequential order.
    """
    if sampler is None:
        if shuffle:
            sampler = torch.utils.data.RandomSampler(dataset, generator=torch.Generator().manual_seed(seed))
        else:
            sampler = torch.utils.data.SequentialSampler(dataset)
    batches = torch.utils.data.BatchSampler(sampler, batch_size=batch_size, drop_last=drop_last)
    return torch.utils.data.DataLoader(
        dataset, sampler=batches, batch_size=None, num_workers=num_workers, persistent_workers=num_workers > 0
    )


def load_stats(root: str | Path, features: dict[str, Feature] | None = None) -> dict[str, dict[str, torch.Tensor]]:
    """meta/stats.json -> key -> {mean, std, min, max} float32 tensors of the feature's shape (images (C, 1, 1)),
    checked against ``features`` (default: the dataset's, from meta/info.json) by the rules ``check_dataset``
    applies (``lerobot.stats_problems``): ``DatasetError`` naming the file and field otherwise."""
    import json

    path = Path(root) / STATS_PATH
    if not path.is_file():
        raise DatasetError(f"{path}: missing (needed for normalisation)")
    try:
        raw = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DatasetError(f"{path}: invalid JSON: {e}") from None
    if features is None:
        features = DatasetMeta.load(root).features
    return stats_tensors(raw, features, str(path))


def stats_tensors(raw: Any, features: dict[str, Feature], where: str) -> dict[str, dict[str, torch.Tensor]]:
    """Checked statistics (``lerobot.stats_problems``) -> key -> {mean, std, min, max} float32 tensors of the
    features' statistics shapes; ``DatasetError`` naming ``where`` and the first bad field."""
    problems = stats_problems(raw, features)
    if problems:
        fld, msg = problems[0]
        more = f" (and {len(problems) - 1} more problem(s))" if len(problems) > 1 else ""
        raise DatasetError(f"{where}: {fld}: {msg}{more}" if fld else f"{where}: {msg}{more}")
    out = {}
    for key, feat in features.items():
        st = raw.get(key)
        if not isinstance(st, dict) or feat.dtype in ("string", "video") or key in keys.BOOKKEEPING_KEYS:
            continue
        shape = stats_shape(feat)
        out[key] = {s: torch.tensor(st[s], dtype=torch.float32).reshape(shape) for s in ("mean", "std", "min", "max")}
    return out


def normalize(x: torch.Tensor, stats: dict[str, torch.Tensor], mode: str = "mean_std", eps: float = 1e-8):
    """Normalise ``x`` with one feature's stats: ``mean_std`` -> zero mean unit std, ``min_max`` -> [-1, 1]."""
    if mode == "mean_std":
        return (x - stats["mean"]) / (stats["std"] + eps)
    if mode == "min_max":
        return 2.0 * (x - stats["min"]) / (stats["max"] - stats["min"] + eps) - 1.0
    raise ValueError(f"normalize: unknown mode {mode!r}")


class TaskBalancedSampler(Sampler[int]):
    """Draw items so that every task is equally likely, whatever its number of frames.

    Each epoch yields ``num_samples`` indices (default: ``len(dataset)``), with replacement; call
    :meth:`set_epoch` for a different, reproducible order per epoch.
    """

    def __init__(self, dataset: DemoDataset, num_samples: int | None = None, seed: int = 0) -> None:
        self.task_of_item = dataset.frame_task_index()
        self.tasks = np.unique(self.task_of_item)
        self.items_by_task = [np.flatnonzero(self.task_of_item == t) for t in self.tasks]
        self.num_samples = len(dataset) if num_samples is None else int(num_samples)
        self.seed = seed
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return self.num_samples

    def __iter__(self) -> Iterator[int]:
        rng = np.random.default_rng([self.seed, self.epoch])
        task_draw = rng.integers(len(self.tasks), size=self.num_samples)
        for t in task_draw:
            items = self.items_by_task[t]
            yield int(items[rng.integers(len(items))])


def few_shot_episodes(root_or_meta: str | Path | DatasetMeta, k: int) -> list[int]:
    """The K-shot selection: the first ``k`` episodes of every task, in episode order (for a ``demos collect``
    dataset: its first successful attempts), so the K = 1 set lies in the K = 5 set, which lies in K = 10.
    ``DatasetError`` naming the task when one has fewer than ``k`` episodes."""
    meta = root_or_meta if isinstance(root_or_meta, DatasetMeta) else DatasetMeta.load(root_or_meta)
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise ValueError(f"few_shot_episodes: k must be a positive integer, got {k!r}")
    by_task: dict[str, list[int]] = {}
    for ep in meta.episodes:
        by_task.setdefault(ep["tasks"][0], []).append(int(ep["episode_index"]))
    short = {t: len(e) for t, e in by_task.items() if len(e) < k}
    if short:
        raise DatasetError(f"{meta.root}: {k} episodes per task asked for, but task(s) {short} have fewer "
                           f"(collect more with demos collect --episodes-per-task)")
    return sorted(e for eps in by_task.values() for e in sorted(eps)[:k])


def split_episodes(
    root_or_meta: str | Path | DatasetMeta,
    by: Literal["episode", "task"] = "episode",
    val_fraction: float = 0.1,
    seed: int = 0,
    val_tasks: Sequence[str] | None = None,
) -> tuple[list[int], list[int]]:
    """Divide a dataset's episodes into (train, val) episode-index lists.

    ``by="episode"``: a random ``val_fraction`` of each task's episodes goes to val (every task is
    seen in training). ``by="task"``: whole tasks go to val (``val_tasks`` by name, else a random
    ``val_fraction`` of the tasks), for held-out-task evaluation.
    """
    meta = root_or_meta if isinstance(root_or_meta, DatasetMeta) else DatasetMeta.load(root_or_meta)
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"split_episodes: val_fraction {val_fraction} not in [0, 1)")
    rng = np.random.default_rng(seed)
    by_task: dict[str, list[int]] = {}
    for ep in meta.episodes:
        by_task.setdefault(ep["tasks"][0], []).append(int(ep["episode_index"]))
    val: set[int] = set()
    if by == "episode":
        for eps in by_task.values():
            n_val = int(round(val_fraction * len(eps)))
            val.update(rng.permutation(eps)[:n_val].tolist())
    elif by == "task":
        names = sorted(by_task)
        if val_tasks is not None:
            unknown = [t for t in val_tasks if t not in by_task]
            if unknown:
                raise ValueError(f"split_episodes: val_tasks {unknown} not in the dataset's tasks")
            chosen = list(val_tasks)
        else:
            chosen = rng.permutation(names)[: int(round(val_fraction * len(names)))].tolist()
        for t in chosen:
            val.update(by_task[t])
    else:
        raise ValueError(f"split_episodes: by={by!r}, expected 'episode' or 'task'")
    train = [int(e["episode_index"]) for e in meta.episodes if e["episode_index"] not in val]
    return train, sorted(val)
