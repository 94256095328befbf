"""Classes of bad dataset input (issue 27): ``demos check`` and the loaders apply the same rules, and every
refusal is one ``DatasetError`` / CLI error naming the file and the field, without a traceback or a half-written
output.

    stats      meta/stats.json with NaN, a missing statistic, a wrong shape or a missing feature
    images     a garbage or truncated frame past row 0 (the loaders used to check row 0 only)
    numbers    a string where an integer belongs in meta/info.json; nulls in the episode and task tables
    hdf5       an HDF5 group where an array belongs (import-hdf5)
    collect    appending to a dataset that check rejects
"""

from __future__ import annotations

import io
import json
import re

import h5py
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from PIL import Image

from hyperpolicy import keys
from hyperpolicy.cli import main
from hyperpolicy.data.check import check_dataset
from hyperpolicy.data.dataset import DemoDataset, load_stats
from hyperpolicy.data.errors import DatasetError
from hyperpolicy.data.hdf5_import import ImportConfig, import_hdf5
from hyperpolicy.data.lerobot import DatasetMeta
from hyperpolicy.data.reader import read_episode_images

from .conftest import write_synthetic
from .test_hdf5_import import make_libero_file

IMG = keys.image_key("front")
DATA = "data/chunk-000/file-000.parquet"
EPISODES = "meta/episodes/chunk-000/file-000.parquet"


@pytest.fixture
def one_file(tmp_path):
    """The synthetic dataset (episodes of 5, 3 and 7 frames) in one data file of 15 rows."""
    return write_synthetic(tmp_path / "syn", flush_each=False)


def _cli_error(argv, capsys) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.count("\n") == 1, err  # one line
    return err


def _edit_json(path, fn):
    data = json.loads(path.read_text())
    fn(data)
    path.write_text(json.dumps(data))


def _set_column(path, name, values, type_):
    table = pq.read_table(path)
    pq.write_table(table.set_column(table.column_names.index(name), name, pa.array(values, type_)), path)


# --- stats ------------------------------------------------------------------------------------------------------

STATS_DEFECTS = {
    # name: (edit of stats.json, field named, text)
    "NaN": (lambda s: s[keys.ACTION].update(mean=[0.0, float("nan"), 0.0, 0.0]), "action.mean", "1 NaN/inf"),
    "missing statistic": (lambda s: s[keys.ACTION].pop("std"), "action.std", "missing"),
    "wrong shape": (lambda s: s[keys.OBS_STATE].update(min=[0.0, 0.0, 0.0]), "observation.state.min",
                    "shape [3], expected [4]"),
    "missing feature": (lambda s: s.pop(keys.OBS_STATE), "observation.state", "missing"),
    "not numbers": (lambda s: s[keys.ACTION].update(max=["a", "b", "c", "d"]), "action.max", "expected numbers"),
    "negative std": (lambda s: s[keys.ACTION].update(std=[1.0, -1.0, 1.0, 1.0]), "action.std", "negative"),
}


@pytest.mark.parametrize("name", sorted(STATS_DEFECTS))
def test_stats_check_and_loaders_share_one_validation(synthetic_dataset, name, capsys):
    edit, field, text = STATS_DEFECTS[name]
    _edit_json(synthetic_dataset / "meta/stats.json", edit)
    hits = [p for p in check_dataset(synthetic_dataset, full=False)
            if p.file == "meta/stats.json" and p.field == field and text in p.message]
    assert hits, check_dataset(synthetic_dataset)
    named = f"meta/stats.json: {re.escape(field)}: .*{re.escape(text)}"
    with pytest.raises(DatasetError, match=named):
        DemoDataset(synthetic_dataset)
    with pytest.raises(DatasetError, match=named):
        load_stats(synthetic_dataset)  # the same rule, for a caller that does not check first
    with pytest.raises(DatasetError, match=named):  # nor does it slip through check=False
        _ = DemoDataset(synthetic_dataset, check=False).stats
    assert main(["demos", "check", "--quick", str(synthetic_dataset)]) == 1
    assert f"meta/stats.json: {field}: " in capsys.readouterr().out


def test_stats_of_selected_episodes_are_checked_too(synthetic_dataset):
    ds = DemoDataset(synthetic_dataset, episodes=(0, 2))
    assert ds.stats[keys.ACTION]["mean"].shape == (4,) and ds.stats[IMG]["mean"].shape == (3, 1, 1)
    path = synthetic_dataset / EPISODES
    table = pq.read_table(path)
    pq.write_table(table.drop_columns([c for c in table.column_names if c.startswith(f"stats/{keys.OBS_STATE}/")]),
                   path)
    with pytest.raises(DatasetError, match=r"meta/episodes: stats/<key>/<stat> columns.*: observation.state: missing"):
        _ = DemoDataset(synthetic_dataset, episodes=(0, 2), check=False).stats


# --- images -----------------------------------------------------------------------------------------------------


def _png(size=16) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(np.random.default_rng(0).integers(0, 255, (size, size, 3), dtype=np.uint8)).save(buf, "PNG")
    return buf.getvalue()


def _replace_frame(root, row, data):
    path = root / DATA
    frames = pq.read_table(path).column(IMG).to_pylist()
    frames[row] = data
    _set_column(path, IMG, frames, pa.binary())


@pytest.mark.parametrize("bad", ["garbage", "wrong size"])
def test_a_bad_frame_past_row_0_is_refused_by_the_quick_check_that_training_runs(one_file, bad):
    _replace_frame(one_file, 10, b"garbage" if bad == "garbage" else _png(size=8))
    text = "undecodable image" if bad == "garbage" else r"image shape \(8, 8, 3\), expected \(16, 16, 3\)"
    for full in (True, False):
        (p,) = check_dataset(one_file, full=full)
        assert (p.file, p.field) == (DATA, IMG) and p.message.startswith("row 10: ")
    with pytest.raises(DatasetError, match=f"{DATA}: {IMG}: row 10: {text}"):
        DemoDataset(one_file)  # refused at open, not trained on or found 10,000 steps later


def test_a_truncated_frame_names_the_file_row_episode_and_column(one_file, capsys):
    png = _png()
    _replace_frame(one_file, 10, png[: len(png) // 2])  # the header reads, the pixels do not
    (p,) = check_dataset(one_file, full=True)
    assert (p.file, p.field) == (DATA, IMG) and p.message.startswith("row 10: undecodable image")
    ds = DemoDataset(one_file)  # the quick check reads headers only: this one passes it ...
    where = f"{DATA}: {IMG}: row 10 \\(episode 2, frame 2\\): undecodable image"
    for get in (lambda: ds[10], lambda: ds.get_batch([3, 10]), lambda: DemoDataset(one_file, cache="preload"),
                lambda: DemoDataset(one_file, cache="none")[10]):
        with pytest.raises(DatasetError, match=where):  # ... but decoding it names the frame
            get()
    with pytest.raises(DatasetError, match=where):
        read_episode_images(DatasetMeta.load(one_file), 2, IMG)
    err = _cli_error(["demos", "view", str(one_file), "--episode", "2", "--out", str(one_file.parent / "e.gif")],
                     capsys)
    assert f"{DATA}: {IMG}: row 10 (episode 2, frame 2): undecodable image" in err
    assert not (one_file.parent / "e.gif").exists()


# --- numbers and nulls ------------------------------------------------------------------------------------------

TABLE_DEFECTS = {
    # name: (edit(root), file, field, text)
    "info string total": (lambda r: _edit_json(r / "meta/info.json", lambda i: i.update(total_frames="15")),
                          "meta/info.json", "total_frames", "expected an integer >= 0, got '15'"),
    "info string chunks_size": (lambda r: _edit_json(r / "meta/info.json", lambda i: i.update(chunks_size="many")),
                                "meta/info.json", "chunks_size", "expected an integer >= 1, got 'many'"),
    "info data_path not a template": (lambda r: _edit_json(r / "meta/info.json", lambda i: i.update(data_path=7)),
                                      "meta/info.json", "data_path", "expected a path template string"),
    "null episode index": (lambda r: _set_column(r / EPISODES, "episode_index", [0, None, 2], pa.int64()),
                           EPISODES, "episode_index", "row 1: expected an integer >= 0, got None"),
    "string episode length": (lambda r: _set_column(r / EPISODES, "length", ["5", "3", "7"], pa.string()),
                              EPISODES, "length", "row 0: expected an integer >= 0, got '5'"),
    "null task list": (lambda r: _set_column(r / EPISODES, "tasks", [["push the red block"], None, ["x"]],
                                             pa.list_(pa.string())),
                       EPISODES, "tasks", "row 1: expected a non-empty list of task strings"),
    "null task index": (lambda r: _set_column(r / "meta/tasks.parquet", "task_index", [0, None], pa.int64()),
                        "meta/tasks.parquet", "task_index", "row 1 is None, expected an integer"),
}


@pytest.mark.parametrize("name", sorted(TABLE_DEFECTS))
def test_strings_and_nulls_where_integers_belong_are_named(synthetic_dataset, name, capsys):
    edit, file, field, text = TABLE_DEFECTS[name]
    edit(synthetic_dataset)
    problems = [str(p) for p in check_dataset(synthetic_dataset)]
    assert any(p.startswith(f"{file}: ") and field in p and text in p for p in problems), problems
    with pytest.raises(DatasetError) as err:
        DatasetMeta.load(synthetic_dataset)
    assert f"{file}: {field}" in str(err.value) and text in str(err.value)
    for argv in (["demos", "info", str(synthetic_dataset)], ["demos", "check", str(synthetic_dataset)]):
        code = main(argv)
        out = capsys.readouterr()
        assert "Traceback" not in out.err and code in (1, 2)
        assert text in out.out + out.err


# --- import-hdf5 ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("where", ["data/demo_1/obs/ee_states", "data/demo_0/obs/agentview_rgb",
                                   "data/demo_2/actions", "data/demo_0/rewards", "data/demo_1/obs", "data/demo_0"])
def test_hdf5_group_where_an_array_belongs_is_named(tmp_path, where, capsys):
    bad = make_libero_file(tmp_path / "bad.hdf5", "t")
    with h5py.File(bad, "a") as f:
        del f[where]
        if where.endswith("/obs") or where.endswith("demo_0"):
            f[where] = np.zeros((3, 2))  # an array where a group belongs
        else:
            f.create_group(where).create_dataset("x", data=np.zeros(3))
    out = tmp_path / "out"
    with pytest.raises(DatasetError, match=f"bad.hdf5: {where}: is an HDF5 (group|dataset), expected"):
        import_hdf5(ImportConfig(files=(bad,), out=out, progress=False))
    err = _cli_error(["demos", "import-hdf5", str(bad), "--out", str(out), "--no-progress"], capsys)
    assert f"{where}: is an HDF5" in err
    assert not out.exists()


# --- collect ----------------------------------------------------------------------------------------------------


def test_collect_refuses_to_append_to_a_dataset_that_check_rejects(tmp_path):
    pytest.importorskip("metaworld")
    from hyperpolicy.data.collect import CollectConfig, collect_metaworld

    root = write_synthetic(tmp_path / "syn")
    _edit_json(root / "meta/stats.json", lambda s: s[keys.ACTION].update(mean=[float("nan")] * 4))
    before = {p: p.read_bytes() for p in root.rglob("*") if p.is_file()}
    with pytest.raises(DatasetError, match="meta/stats.json: action.mean: 4 NaN/inf value.*refusing to append"):
        collect_metaworld(CollectConfig(tasks=("reach-v3",), episodes_per_task=1, out=root, progress=False))
    assert {p: p.read_bytes() for p in root.rglob("*") if p.is_file()} == before  # nothing written


# --- paths ------------------------------------------------------------------------------------------------------

PATH_DEFECTS = {
    # name: (edit(root), the file named, relative to the dataset)
    "garbage frame": (lambda r: _replace_frame(r, 10, b"garbage"), DATA),
    "NaN statistic": (lambda r: _edit_json(r / "meta/stats.json", lambda s: s[keys.ACTION].update(
        mean=[float("nan")] * 4)), "meta/stats.json"),
    "null episode index": (lambda r: _set_column(r / EPISODES, "episode_index", [0, None, 2], pa.int64()), EPISODES),
}


@pytest.mark.parametrize("name", sorted(PATH_DEFECTS))
def test_a_dataset_given_as_a_relative_path_is_named_by_its_real_path(one_file, monkeypatch, name, capsys):
    """A relative dataset folder is named once: ``syn/data/...``, not ``syn/syn/data/...`` (a path that does not
    exist), by the loaders, ``demos check`` and ``demos collect`` appending to it."""
    edit, file = PATH_DEFECTS[name]
    edit(one_file)
    monkeypatch.chdir(one_file.parent)
    rel = one_file.name
    p = check_dataset(rel, full=True)[0]
    assert p.file == file and p.at(rel).startswith(f"{rel}/{file}: ")
    with pytest.raises(DatasetError) as err:
        DemoDataset(rel)
    assert f"{rel}/{file}: " in str(err.value) and f"{rel}/{rel}" not in str(err.value)
    assert main(["demos", "check", rel]) == 1
    out = capsys.readouterr().out
    assert out.startswith(f"{rel}/{file}: ") and f"{rel}/{rel}" not in out
    assert main(["demos", "check", "nowhere"]) == 1
    assert capsys.readouterr().out.startswith("nowhere: dataset directory does not exist")
    if name == "garbage frame":
        pytest.importorskip("metaworld")
        before = {p: p.read_bytes() for p in one_file.rglob("*") if p.is_file()}
        err = _cli_error(["demos", "collect", "--suite", "metaworld", "--tasks", "reach-v3", "--episodes-per-task",
                          "1", "--out", rel, "--no-progress"], capsys)
        assert f": {rel}/{file}: {IMG}: row 10: undecodable image" in err and f"{rel}/{rel}" not in err
        assert {p: p.read_bytes() for p in one_file.rglob("*") if p.is_file()} == before
