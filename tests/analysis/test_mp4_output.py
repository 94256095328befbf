"""``render-rollout --out x.mp4`` writes an H.264 video of the rollout (imageio-ffmpeg is a dependency)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from conftest import gym_asset
from hyperpolicy.analysis.rollout import rollout, write_animation
from hyperpolicy.cli import main

HOPPER = str(gym_asset("hopper"))
TINY = '{"d_model": 16, "n_layers": 1, "n_heads": 2, "d_ff": 32}'


def _read_video(path: Path) -> np.ndarray:
    import imageio.v3 as iio

    return iio.imread(path)  # (T, H, W, 3) uint8, decoded by the ffmpeg that imageio-ffmpeg ships


def test_imageio_ffmpeg_is_installed():
    import imageio_ffmpeg

    assert Path(imageio_ffmpeg.get_ffmpeg_exe()).is_file()


def test_write_animation_mp4_round_trips(tmp_path):
    rng = np.random.default_rng(0)
    # smooth frames (H.264 is lossy on noise): a moving gradient
    T, H, W = 6, 32, 48
    xx = np.linspace(0, 255, W)[None, None, :, None]
    frames = np.clip(xx + 20 * np.arange(T)[:, None, None, None], 0, 255) * np.ones((T, H, W, 3))
    frames = (frames + rng.uniform(-1, 1, frames.shape)).clip(0, 255).astype(np.uint8)
    out = write_animation(frames, tmp_path / "clip.mp4", fps=10)
    back = _read_video(out)
    assert back.shape == frames.shape
    assert np.abs(back.astype(int) - frames).mean() < 6
    assert [p.name for p in tmp_path.iterdir()] == ["clip.mp4"]  # no temporary file left


@pytest.mark.render
def test_render_rollout_mp4(tmp_path):
    from hyperpolicy.utils.gl import RenderUnavailable, ensure_gl_backend

    try:
        ensure_gl_backend()
    except RenderUnavailable as e:
        pytest.skip(f"no offscreen OpenGL: {e}")
    run = tmp_path / "run"
    assert main(["train", "--policy", "modumorph", "--robots", HOPPER, "--total-steps", "32", "--num-envs", "2",
                 "--rollout-steps", "16", "--policy-config", TINY, "--task-config", '{"episode_length": 20}',
                 "--ppo-config", '{"minibatch_size": 16, "epochs": 1, "num_workers": 0}', "--out", str(run)]) == 0
    out = tmp_path / "walk.mp4"
    assert main(["render-rollout", "--run", str(run), "--robot", HOPPER, "--out", str(out), "--steps", "8",
                 "--width", "96", "--height", "64"]) == 0
    video = _read_video(out)
    assert video.shape == (8, 64, 96, 3)
    ref = rollout(run, HOPPER, 8, render=True, width=96, height=64)["frames"]  # same seed, mean actions
    assert np.abs(video.astype(int) - ref).mean() < 8, "the video should show the rollout's frames"
