"""Load the frames of a LeRobot v3.0 dataset into memory (numeric columns as arrays, images as bytes).

Works on any v3.0 dataset, not only ours: files may hold several episodes or be shared between
episodes, chunking may differ, extra columns are ignored, and images may be ``binary`` or
``struct<bytes, path>`` columns.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from hyperpolicy import keys
from hyperpolicy.data.errors import DatasetError
from hyperpolicy.data.lerobot import DatasetMeta, Feature, decode_image, image_bytes, numeric_array


def read_data_file(path, columns: list[str] | None = None) -> pa.Table:
    if not path.is_file():
        raise DatasetError(f"{path}: missing data file")
    try:
        pf = pq.ParquetFile(path)
        present = set(pf.schema_arrow.names)
        if columns is not None:
            missing = [c for c in columns if c not in present]
            if missing:
                raise DatasetError(f"{path}: missing column(s) {missing} declared in meta/info.json features")
        return pf.read(columns=columns)
    except (pa.ArrowException, OSError) as e:
        raise DatasetError(f"{path}: unreadable data file (truncated or not parquet): {e}") from None


@dataclass
class Frames:
    """All frames of a dataset, ordered by (episode_index, frame_index).

    ``numeric[key]`` is (N, *shape) (scalar features (N,)); ``images[key]`` is a list of N encoded
    images; ``episode_start[e]`` and ``episode_length[e]`` locate episode ``e`` in that order.
    """

    meta: DatasetMeta
    numeric: dict[str, np.ndarray]
    images: dict[str, list[bytes]]
    episode_index: np.ndarray  # (N,) int64
    task_index: np.ndarray  # (N,) int64
    episode_start: np.ndarray  # (E,) int64
    episode_length: np.ndarray  # (E,) int64

    def __len__(self) -> int:
        return len(self.episode_index)


def load_frames(meta: DatasetMeta, features: list[str] | None = None, images: bool = True) -> Frames:
    """Read the data files referenced by the episode table (each once) and order their frames."""
    wanted = [
        k
        for k, f in meta.features.items()
        if f.dtype != "video" and f.dtype != "string" and (features is None or k in features)
    ]
    if not images:
        wanted = [k for k in wanted if meta.features[k].dtype != "image"]
    for k in (keys.EPISODE_INDEX, keys.FRAME_INDEX, keys.TASK_INDEX):
        if k not in wanted:
            wanted.append(k)
    numeric_parts: dict[str, list[np.ndarray]] = {
        k: [] for k in wanted if meta.features.get(k, None) is None or meta.features[k].dtype != "image"
    }
    image_parts: dict[str, list[bytes]] = {
        k: [] for k in wanted if k in meta.features and meta.features[k].dtype == "image"
    }
    for path in meta.data_files():
        table = read_data_file(path, wanted)
        for k in numeric_parts:
            feat = meta.features.get(k, Feature("int64", (1,)))
            numeric_parts[k].append(numeric_array(table.column(k), feat, f"{path}: column {k}"))
        for k in image_parts:
            try:
                image_parts[k].extend(image_bytes(table.column(k), meta.root))
            except DatasetError as e:
                raise DatasetError(f"{path}: column {k}: {e}") from None
    numeric = {k: np.concatenate(v) if v else np.zeros((0,)) for k, v in numeric_parts.items()}
    ep = numeric[keys.EPISODE_INDEX].astype(np.int64)
    fi = numeric[keys.FRAME_INDEX].astype(np.int64)
    order = np.lexsort((fi, ep))  # by episode, then frame
    ep_sorted = ep[order]
    n_ep = len(meta.episodes)
    known = np.isin(ep_sorted, np.arange(n_ep))
    order = order[known]  # frames of episodes not in the episode table are not part of the dataset
    ep_sorted = ep_sorted[known]
    numeric = {k: v[order] for k, v in numeric.items()}
    imgs = {k: [v[i] for i in order] for k, v in image_parts.items()}
    lengths = np.bincount(ep_sorted, minlength=n_ep).astype(np.int64)
    for e, row in enumerate(meta.episodes):
        if lengths[e] != int(row["length"]):
            raise DatasetError(
                f"{meta.root}: episode {e}: {lengths[e]} frames in the data files, "
                f"meta/episodes says length {row['length']}"
            )
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    fi_sorted = numeric[keys.FRAME_INDEX].astype(np.int64)
    expected = np.arange(len(ep_sorted)) - np.repeat(starts, lengths)
    if not np.array_equal(fi_sorted, expected):
        bad = int(np.flatnonzero(fi_sorted != expected)[0])
        raise DatasetError(
            f"{meta.root}: episode {int(ep_sorted[bad])}: frame_index {int(fi_sorted[bad])} where "
            f"{int(expected[bad])} was expected (gap or duplicate)"
        )
    return Frames(
        meta=meta,
        numeric=numeric,
        images=imgs,
        episode_index=ep_sorted,
        task_index=numeric[keys.TASK_INDEX].astype(np.int64),
        episode_start=starts,
        episode_length=lengths,
    )


def read_episode_images(meta: DatasetMeta, episode: int, key: str) -> np.ndarray:
    """(T, H, W, C) uint8 frames of one episode's image feature ``key``."""
    row = meta.episodes[episode]
    path = meta.data_file(row["data/chunk_index"], row["data/file_index"])
    table = read_data_file(path, [key, keys.EPISODE_INDEX, keys.FRAME_INDEX])
    ep = table.column(keys.EPISODE_INDEX).to_numpy()
    fi = table.column(keys.FRAME_INDEX).to_numpy()
    rows = np.flatnonzero(ep == episode)
    rows = rows[np.argsort(fi[rows], kind="stable")]
    data = image_bytes(table.column(key).take(pa.array(rows)), meta.root)
    return np.stack([decode_image(b) for b in data])
