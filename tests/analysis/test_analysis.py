"""Analysis commands: learning-curve pooling and plots, rendered rollouts, joint action correlations."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from conftest import gym_asset
from hyperpolicy.analysis import rollout as rollout_mod
from hyperpolicy.analysis.actions import action_correlation, correlation_json
from hyperpolicy.analysis.curves import MetricsError, aggregate, group_runs, plot_curves, read_metrics, smooth
from hyperpolicy.analysis.rollout import rollout
from hyperpolicy.cli import main

TINY = '{"d_model": 16, "n_layers": 1, "n_heads": 2, "d_ff": 32}'


@pytest.fixture(scope="module")
def robot(robot_files) -> str:
    return robot_files[0]


@pytest.fixture(scope="module")
def tiny_run(robot, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("analysis") / "run"
    rc = main(["train", "--policy", "modumorph", "--robots", robot, "--total-steps", "64", "--num-envs", "2",
               "--rollout-steps", "16", "--policy-config", TINY, "--task-config", '{"episode_length": 20}',
               "--ppo-config", '{"minibatch_size": 16, "epochs": 1, "num_workers": 0}', "--out", str(out)])
    assert rc == 0
    return out


def fake_run(path: Path, policy: str, ys, xs=None, **policy_config) -> Path:
    """A run directory with only what ``plot`` reads: config.json and metrics.jsonl."""
    path.mkdir(parents=True)
    (path / "config.json").write_text(json.dumps({"policy": policy, "policy_config": policy_config}))
    xs = xs if xs is not None else [32 * (i + 1) for i in range(len(ys))]
    rows = [{"iteration": i + 1, "global_step": x, "mean_return": y} for i, (x, y) in enumerate(zip(xs, ys))]
    (path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return path


# ---- learning curves ----------------------------------------------------------------------------

def test_aggregate_mean_and_std_over_seeds():
    a = (np.array([0.0, 10, 20]), np.array([0.0, 1, 2]))
    b = (np.array([0.0, 10, 20]), np.array([2.0, 3, 6]))
    c = aggregate([a, b])
    np.testing.assert_array_equal(c.x, [0, 10, 20])
    np.testing.assert_allclose(c.mean, [1, 2, 4])
    np.testing.assert_allclose(c.std, [1, 1, 2])  # population std (ddof=0)
    np.testing.assert_array_equal(c.n, [2, 2, 2])
    # different x schedules: b2 is interpolated at 10 (-> 3); NaN rows are dropped; no extrapolation
    b2 = (np.array([0.0, 5, 20]), np.array([2.0, np.nan, 4]))
    short = (np.array([0.0, 10]), np.array([4.0, 5]))
    c = aggregate([a, b2, short])
    np.testing.assert_array_equal(c.x, [0, 10, 20])  # 5 only carried a NaN
    np.testing.assert_allclose(c.mean, [2, 3, 3])
    np.testing.assert_allclose(c.std, [np.std([0, 2, 4]), np.std([1, 3, 5]), 1])
    np.testing.assert_array_equal(c.n, [3, 3, 2])


def test_smooth_is_a_trailing_moving_average():
    np.testing.assert_allclose(smooth(np.array([1.0, 3, 5, 7]), 2), [1, 2, 4, 6])
    np.testing.assert_allclose(smooth(np.array([1.0, 3, 5, 7]), 1), [1, 3, 5, 7])
    c = aggregate([(np.array([0.0, 1, 2]), np.array([0.0, 2, 4]))], smooth_k=3)
    np.testing.assert_allclose(c.mean, [0, 1, 2])


def test_plot_two_labels_two_seeds(tmp_path, tiny_run):
    runs = [fake_run(tmp_path / "mm0", "modumorph", [0, 1, 2], fa=True, hn=False),
            fake_run(tmp_path / "mm1", "modumorph", [2, 3, 4], fa=True, hn=False),
            fake_run(tmp_path / "mlp0", "mlp", [0, 0, 0]),
            fake_run(tmp_path / "mlp1", "mlp", [1, 1, float("nan")])]
    groups = group_runs(runs)
    assert groups == {"modumorph fa=on hn=off": runs[:2], "mlp": runs[2:]}
    out = tmp_path / "plots" / "curves.png"
    assert main(["plot", *map(str, runs), "--out", str(out)]) == 0
    with Image.open(out) as im:
        assert im.format == "PNG" and im.size[0] > 200
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")], "temporary file left behind"
    curves = plot_curves(groups, tmp_path / "again.png")
    np.testing.assert_allclose(curves["modumorph fa=on hn=off"].mean, [1, 2, 3])
    np.testing.assert_allclose(curves["mlp"].mean, [0.5, 0.5, 0.0])
    np.testing.assert_array_equal(curves["mlp"].n, [2, 2, 1])
    # a real run's metrics.jsonl (NaN mean_return in the first iteration) with explicit labels
    cols = read_metrics(tiny_run)
    assert cols["iteration"].tolist() == [1, 2] and np.isnan(cols["mean_return"][0])
    out2 = tmp_path / "real.png"
    assert main(["plot", str(tiny_run), str(runs[0]), "--labels", "real,fake", "--smooth", "2",
                 "--out", str(out2)]) == 0
    assert out2.is_file()


def test_plot_bad_input_names_the_file(tmp_path, capsys):
    good = fake_run(tmp_path / "good", "mlp", [0, 1, 2])
    bad = fake_run(tmp_path / "bad", "mlp", [0, 1, 2])
    text = (bad / "metrics.jsonl").read_text()
    (bad / "metrics.jsonl").write_text(text[: len(text) - 15])  # truncated last row
    with pytest.raises(MetricsError, match=r"bad/metrics.jsonl:3: corrupt or truncated"):
        read_metrics(bad)
    out = tmp_path / "x.png"
    assert main(["plot", str(good), str(bad), "--out", str(out)]) == 2
    assert "bad/metrics.jsonl:3" in capsys.readouterr().err
    assert not out.exists()
    assert main(["plot", str(tmp_path / "nope"), "--labels", "a", "--out", str(out)]) == 2
    assert "nope/metrics.jsonl: no such file" in capsys.readouterr().err
    assert main(["plot", str(good), "--metric", "kl", "--out", str(out)]) == 2
    assert "good/metrics.jsonl: no numeric column 'kl'" in capsys.readouterr().err
    assert main(["plot", str(good), str(bad), "--labels", "a", "--out", str(out)]) == 2
    assert "--labels: expected 2" in capsys.readouterr().err


# ---- rollouts -----------------------------------------------------------------------------------

def _robot_pixels(frame: np.ndarray) -> np.ndarray:
    """(H, W) bool: the orange-brown robot against the blue floor and sky."""
    f = frame.astype(int)
    return (f[..., 0] > f[..., 2] + 40) & (f[..., 0] > 80)


@pytest.mark.render
def test_render_rollout_writes_a_gif_of_the_robot(tiny_run, robot, tmp_path):
    from hyperpolicy.utils.gl import RenderUnavailable, ensure_gl_backend

    try:
        ensure_gl_backend()
    except RenderUnavailable as e:
        pytest.skip(f"no offscreen OpenGL: {e}")
    out = tmp_path / "walk.gif"
    assert main(["render-rollout", "--run", str(tiny_run), "--robot", robot, "--out", str(out), "--steps", "12",
                 "--width", "96", "--height", "72", "--fps", "20"]) == 0
    with Image.open(out) as im:
        assert im.n_frames == 12
        frames = []
        for i in range(im.n_frames):
            im.seek(i)
            frames.append(np.asarray(im.convert("RGB")))
    frames = np.stack(frames)  # (T, H, W, 3)
    assert frames.shape == (12, 72, 96, 3)
    first, last = _robot_pixels(frames[0]), _robot_pixels(frames[-1])
    assert 0.002 < first.mean() < 0.5, "the robot should be in view and not fill the frame"
    assert (first != last).sum() > 5, "the robot's pixels should change as it moves"
    assert frames.std() > 10  # not a blank image


def test_rollout_actions_are_masked_and_deterministic(tiny_run, robot):
    a = rollout(tiny_run, robot, steps=25)
    b = rollout(tiny_run, robot, steps=25)
    T, A = a["actions"].shape
    assert T == 25 and A == 12 * 2 and a["frames"] is None
    mask = a["action_mask"]
    assert not a["actions"][:, ~mask].any() and len(a["joint_names"]) == mask.sum()
    assert np.abs(a["actions"]).max() <= 1.0
    np.testing.assert_array_equal(a["actions"], b["actions"])
    assert len(a["rewards"]) == 25 and np.isclose(sum(a["returns"]), a["rewards"].sum())
    s = rollout(tiny_run, robot, steps=25, deterministic=False)
    assert not np.array_equal(s["joint_actions"], a["joint_actions"])


def test_mp4_without_a_writer_is_a_clear_error(tiny_run, robot, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(rollout_mod, "mp4_writer_available", lambda: False)
    out = tmp_path / "walk.mp4"
    assert main(["render-rollout", "--run", str(tiny_run), "--robot", robot, "--out", str(out), "--steps", "2"]) == 2
    assert "walk.mp4: writing MP4 needs the imageio-ffmpeg package" in capsys.readouterr().err
    assert not out.exists()


# ---- joint action correlations ------------------------------------------------------------------

def test_action_correlation_matches_corrcoef_and_marks_constant_joints():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(200, 4))
    x[:, 1] = 0.5 * x[:, 0] + 0.1 * x[:, 1]
    x[:, 3] = -2.0 * x[:, 2] + 1.0  # perfectly anti-correlated
    np.testing.assert_allclose(action_correlation(x), np.corrcoef(x.T), atol=1e-12)
    assert action_correlation(x)[2, 3] == pytest.approx(-1.0)
    x[:, 1] = 1.0  # saturated joint: constant action
    c = action_correlation(x)
    assert np.isnan(c[1]).all() and np.isnan(c[:, 1]).all()
    keep = [0, 2, 3]
    np.testing.assert_allclose(c[np.ix_(keep, keep)], np.corrcoef(x[:, keep].T), atol=1e-12)
    js = correlation_json(["a", "b", "c", "d"], c)
    assert js["constant_joints"] == ["b"] and js["matrix"][0][1] is None and js["matrix"][0][0] == 1.0


def test_analyze_actions_cli(tiny_run, robot, tmp_path):
    out, js = tmp_path / "corr.png", tmp_path / "corr.json"
    assert main(["analyze", "actions", "--run", str(tiny_run), "--robot", robot, "--steps", "60",
                 "--out", str(out), "--json", str(js)]) == 0
    with Image.open(out) as im:
        assert im.format == "PNG"
    data = json.loads(js.read_text())
    m = np.array([[np.nan if v is None else v for v in row] for row in data["matrix"]])
    acts = rollout(tiny_run, robot, steps=60)["joint_actions"]  # the same deterministic rollout
    K = acts.shape[1]
    assert data["joint_names"] == rollout(tiny_run, robot, steps=2)["joint_names"] and m.shape == (K, K)
    np.testing.assert_array_equal(np.isnan(m), np.isnan(m.T))
    ok = ~np.isnan(np.diag(m))
    assert ok.sum() >= 2, "need some non-constant joints for the comparison"
    np.testing.assert_allclose(m, m.T, atol=1e-12)
    np.testing.assert_allclose(np.diag(m)[ok], 1.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        ref = np.corrcoef(acts[:, ok].T)
    np.testing.assert_allclose(m[np.ix_(ok, ok)], ref, atol=1e-6)
    assert data["constant_joints"] == [n for n, k in zip(data["joint_names"], ok) if not k]


def test_rollout_bad_input_names_the_file(tiny_run, robot, tmp_path, capsys):
    out = tmp_path / "x.png"
    missing = tmp_path / "no_run"
    assert main(["analyze", "actions", "--run", str(missing), "--robot", robot, "--out", str(out)]) == 2
    assert f"{missing}: not a training run" in capsys.readouterr().err
    ant = gym_asset("ant")  # 13 limbs > max_limbs=12
    assert main(["analyze", "actions", "--run", str(tiny_run), "--robot", str(ant), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "ant.xml" in err and "too many limbs" in err
    assert main(["render-rollout", "--run", str(tiny_run), "--robot", str(tmp_path / "nope.xml"),
                 "--out", str(tmp_path / "x.gif")]) == 2
    assert "nope.xml: robot file not found" in capsys.readouterr().err
    assert not out.exists() and not (tmp_path / "x.gif").exists()


@pytest.mark.render
def test_render_shows_the_terrain_redrawn_at_reset(robot):
    """The heightfield is re-uploaded to the GL context after reset() redraws it."""
    from hyperpolicy.envs.locomotion import LocomotionEnv
    from hyperpolicy.utils.gl import RenderUnavailable, ensure_gl_backend

    try:
        ensure_gl_backend()
    except RenderUnavailable as e:
        pytest.skip(f"no offscreen OpenGL: {e}")
    kw = dict(task="variable_terrain", config={"episode_length": 5}, render_mode="rgb_array", render_size=(96, 128))
    reused, fresh = LocomotionEnv(robot, **kw), LocomotionEnv(robot, **kw)
    try:
        reused.reset(seed=0)
        reused.render()  # uploads episode 0's terrain
        reused.reset(seed=1)
        fresh.reset(seed=1)
        np.testing.assert_array_equal(reused.render(), fresh.render())
    finally:
        reused.close()
        fresh.close()
