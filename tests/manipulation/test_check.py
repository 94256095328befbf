"""`check_dataset` catches each corruption type, naming the file and the field."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from hyperpolicy import keys
from hyperpolicy.data.check import check_dataset
from hyperpolicy.data.dataset import DemoDataset
from hyperpolicy.data.errors import DatasetError

DATA1 = "data/chunk-000/file-001.parquet"
EPISODES = "meta/episodes/chunk-000/file-000.parquet"
IMG = keys.image_key("front")


def _rewrite_column(path, key, fn):
    table = pq.read_table(path)
    i = table.column_names.index(key)
    table = table.set_column(i, key, fn(table.column(key)))
    pq.write_table(table, path)


def _edit_info(root, fn):
    info = json.loads((root / "meta/info.json").read_text())
    fn(info)
    (root / "meta/info.json").write_text(json.dumps(info))


def _corrupt_missing_file(root):
    (root / DATA1).unlink()


def _corrupt_truncated_file(root):
    data = (root / DATA1).read_bytes()
    (root / DATA1).write_bytes(data[: len(data) // 2])


def _corrupt_truncated_episodes(root):
    data = (root / EPISODES).read_bytes()
    (root / EPISODES).write_bytes(data[:100])


def _corrupt_shape(root):
    _edit_info(root, lambda info: info["features"][keys.OBS_STATE].update(shape=[5]))


def _corrupt_image_shape(root):
    _edit_info(root, lambda info: info["features"][IMG].update(shape=[32, 16, 3]))


def _corrupt_dtype(root):
    _rewrite_column(root / DATA1, keys.ACTION, lambda c: pa.array(c.to_pylist(), pa.list_(pa.float64(), 4)))


def _corrupt_nan(root):
    def inject(col):
        rows = col.to_pylist()
        rows[1][2] = float("nan")
        return pa.array(rows, pa.list_(pa.float32(), 4))

    _rewrite_column(root / DATA1, keys.OBS_STATE, inject)


def _corrupt_episode_gap(root):
    table = pq.read_table(root / EPISODES)
    pq.write_table(table.filter(pa.compute.not_equal(table.column("episode_index"), 1)), root / EPISODES)


def _corrupt_frame_gap(root):
    _rewrite_column(root / DATA1, keys.FRAME_INDEX, lambda c: pa.array([0, 1, 5], pa.int64()))


def _corrupt_missing_column(root):
    table = pq.read_table(root / DATA1)
    pq.write_table(table.drop_columns([keys.ACTION]), root / DATA1)


def _corrupt_bad_image(root):
    _rewrite_column(root / DATA1, IMG, lambda c: pa.array([b"not a png"] * len(c), pa.binary()))


def _corrupt_totals(root):
    _edit_info(root, lambda info: info.update(total_frames=99))


def _corrupt_fps(root):
    _edit_info(root, lambda info: info.update(fps="fast"))


def _corrupt_info_json(root):
    (root / "meta/info.json").write_text('{"codebase_version": "v3.0", ')


CORRUPTIONS = {
    # name: (corrupt, file named in the problem, field named (None: any), text in the message)
    "missing data file": (_corrupt_missing_file, DATA1, None, "missing"),
    "truncated data file": (_corrupt_truncated_file, DATA1, None, "truncated"),
    "truncated episode table": (_corrupt_truncated_episodes, EPISODES, None, "truncated"),
    "shape mismatch": (_corrupt_shape, DATA1, keys.OBS_STATE, "shape [5]"),
    "image shape mismatch": (_corrupt_image_shape, DATA1, IMG, "image shape"),
    "dtype mismatch": (_corrupt_dtype, DATA1, keys.ACTION, "dtype double, expected float32"),
    "NaN": (_corrupt_nan, DATA1, keys.OBS_STATE, "NaN"),
    "episode index gap": (_corrupt_episode_gap, EPISODES, "episode_index", "missing episode(s) [1]"),
    "frame index gap": (_corrupt_frame_gap, DATA1, keys.FRAME_INDEX, "frame_index not 0..2"),
    "missing column": (_corrupt_missing_column, DATA1, keys.ACTION, "column missing"),
    "undecodable image": (_corrupt_bad_image, DATA1, IMG, "undecodable"),
    "totals": (_corrupt_totals, "meta/info.json", "total_frames", "99"),
    "invalid info.json": (_corrupt_info_json, "meta/info.json", None, "invalid JSON"),
    "fps not a number": (_corrupt_fps, "meta/info.json", "fps", "positive number of frames per second, got 'fast'"),
}


def test_clean_dataset_has_no_problems(synthetic_dataset):
    assert check_dataset(synthetic_dataset) == []
    assert check_dataset(synthetic_dataset, full=False) == []


@pytest.mark.parametrize("name", sorted(CORRUPTIONS))
def test_checker_catches(synthetic_dataset, name):
    corrupt, file, field, text = CORRUPTIONS[name]
    corrupt(synthetic_dataset)
    problems = check_dataset(synthetic_dataset)
    hits = [p for p in problems if p.file == file and (field is None or p.field == field) and text in p.message]
    assert hits, f"{name}: no problem naming {file}/{field} with {text!r} in {[str(p) for p in problems]}"
    with pytest.raises(DatasetError) as err:  # the loader refuses the dataset, naming the file
        DemoDataset(synthetic_dataset)
    assert file.split("/")[-1] in str(err.value) or "info.json" in str(err.value)


def test_nan_only_in_some_rows_is_located(synthetic_dataset):
    _corrupt_nan(synthetic_dataset)
    (p,) = [p for p in check_dataset(synthetic_dataset) if "NaN" in p.message]
    assert "1 frame(s)" in p.message and "row 1" in p.message
    assert np.isnan(pq.read_table(synthetic_dataset / DATA1).column(keys.OBS_STATE).to_pylist()[1][2])
