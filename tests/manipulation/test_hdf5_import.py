"""robomimic / LIBERO HDF5 import on synthetic files with the LIBERO schema."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from hyperpolicy import keys
from hyperpolicy.data.check import check_dataset
from hyperpolicy.data.dataset import DemoDataset
from hyperpolicy.data.errors import DatasetError
from hyperpolicy.data.hdf5_import import ImportConfig, import_hdf5

SIZE = 16  # LIBERO uses 128; small keeps the test fast, the schema is the same


def make_libero_file(path, instruction: str | None, lengths=(6, 4, 5), seed=0, robomimic_names=False):
    rng = np.random.default_rng(seed)
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        if instruction is not None:
            data.attrs["problem_info"] = json.dumps({"problem_name": "libero_x", "language_instruction": instruction})
        data.attrs["env_args"] = json.dumps({"env_name": "Libero_Kitchen"})
        for i, n in enumerate(lengths):
            g = data.create_group(f"demo_{i}")
            obs = g.create_group("obs")
            agent = rng.integers(0, 255, (n, SIZE, SIZE, 3), dtype=np.uint8)
            agent[:, 0, 0] = 0
            agent[:, -1, -1] = 255  # bottom-right marker: top-left after the 180-degree flip
            if robomimic_names:
                obs["agentview_image"] = agent
                obs["robot0_eef_pos"] = rng.normal(size=(n, 3))
                obs["robot0_eef_quat"] = rng.normal(size=(n, 4))
                obs["robot0_gripper_qpos"] = rng.normal(size=(n, 2))
                obs["robot0_joint_pos"] = rng.normal(size=(n, 7))
            else:
                obs["agentview_rgb"] = agent
                obs["eye_in_hand_rgb"] = rng.integers(0, 255, (n, SIZE, SIZE, 3), dtype=np.uint8)
                obs["joint_states"] = rng.normal(size=(n, 7))
                obs["gripper_states"] = rng.normal(size=(n, 2))
                obs["ee_states"] = rng.normal(size=(n, 6))
            g["actions"] = rng.uniform(-1, 1, (n, 7))
            g["rewards"] = np.r_[np.zeros(n - 1), 1.0]
            g["dones"] = np.r_[np.zeros(n - 1, dtype=np.uint8), 1]
            g.attrs["num_samples"] = n
    return path


def test_import_libero(tmp_path):
    a = make_libero_file(tmp_path / "KITCHEN_SCENE1_open_the_drawer_demo.hdf5", "open the top drawer", seed=1)
    b = make_libero_file(tmp_path / "b_demo.hdf5", "put the bowl on the plate", lengths=(3, 2), seed=2)
    out = tmp_path / "libero"
    meta = import_hdf5(ImportConfig(files=(a, b), out=out, progress=False))
    assert len(meta.episodes) == 5 and meta.total_frames == 6 + 4 + 5 + 3 + 2
    assert meta.tasks == ["open the top drawer", "put the bowl on the plate"]
    assert meta.fps == 20.0
    assert set(meta.image_keys) == {keys.image_key("agentview"), keys.image_key("eye_in_hand")}
    assert meta.features[keys.OBS_STATE].shape == (8,) and meta.features[keys.ACTION].shape == (7,)
    assert meta.features[keys.OBS_JOINT_STATE].shape == (7,)
    assert check_dataset(out) == []

    ds = DemoDataset(out, chunk_size=3)
    with h5py.File(a) as f:
        demo = f["data/demo_1"]
        src_img = demo["obs/agentview_rgb"][2]
        src_state = np.concatenate([demo["obs/ee_states"][2], demo["obs/gripper_states"][2]])
        src_actions = demo["actions"][2:4]
    item = ds[6 + 2]  # episode 1 (demo_1), frame 2
    assert item[keys.EPISODE_INDEX] == 1 and item[keys.TASK] == "open the top drawer"
    img = (item[keys.image_key("agentview")] * 255).round().byte().permute(1, 2, 0).numpy()
    np.testing.assert_array_equal(img, src_img[::-1, ::-1])  # rotated to the simulator's view
    assert img[0, 0].tolist() == [255, 255, 255]
    np.testing.assert_allclose(item[keys.OBS_STATE].numpy(), src_state, rtol=1e-6)
    np.testing.assert_allclose(item[keys.ACTION][:2].numpy(), src_actions, rtol=1e-6)
    assert item[keys.ACTION_IS_PAD].tolist() == [False, False, True]  # demo_1 has 4 frames


def test_import_demo_order_is_numeric(tmp_path):
    f = make_libero_file(tmp_path / "x.hdf5", "t", lengths=tuple(range(2, 14)))
    meta = import_hdf5(ImportConfig(files=(f,), out=tmp_path / "o", progress=False))
    assert [e["hyperpolicy/source_demo"] for e in meta.episodes] == [f"demo_{i}" for i in range(12)]
    assert [e["length"] for e in meta.episodes] == list(range(2, 14))


def test_import_robomimic_names_and_fallback_task(tmp_path):
    f = make_libero_file(tmp_path / "lift_ph.hdf5", None, lengths=(3, 3), robomimic_names=True)
    meta = import_hdf5(ImportConfig(files=(f,), out=tmp_path / "o", task="lift the cube", flip=False, progress=False))
    assert meta.tasks == ["lift the cube"]
    assert meta.features[keys.OBS_STATE].shape == (9,)
    assert meta.image_keys == [keys.image_key("agentview")]
    ds = DemoDataset(tmp_path / "o")
    with h5py.File(f) as h:
        src = h["data/demo_0/obs/agentview_image"][0]
    np.testing.assert_array_equal((ds[0][keys.image_key("agentview")] * 255).round().byte().permute(1, 2, 0), src)


@pytest.mark.parametrize("defect", ["length", "nan", "no_data", "mixed_schema", "not_hdf5"])
def test_bad_input_leaves_no_output(tmp_path, defect):
    good = make_libero_file(tmp_path / "good.hdf5", "t")
    bad = make_libero_file(tmp_path / "bad.hdf5", "t")
    with h5py.File(bad, "a") as f:
        if defect == "length":
            del f["data/demo_2/actions"]
            f["data/demo_2/actions"] = np.zeros((2, 7))
        elif defect == "nan":
            f["data/demo_1/actions"][0, 3] = np.nan
        elif defect == "no_data":
            del f["data"]
        elif defect == "mixed_schema":
            del f["data/demo_0/obs/eye_in_hand_rgb"]
    if defect == "not_hdf5":
        bad.write_bytes(b"garbage")
    out = tmp_path / "out"
    with pytest.raises(DatasetError) as err:
        import_hdf5(ImportConfig(files=(good, bad), out=out, progress=False))
    assert "bad.hdf5" in str(err.value)
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".out")] == []  # no temp dir left
