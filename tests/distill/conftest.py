"""Tiny teacher, dataset and student shared by the HyperDistill tests (built once per session)."""

from __future__ import annotations

from pathlib import Path

import pytest

from hyperpolicy.distill.collect import collect
from hyperpolicy.distill.config import DistillConfig
from hyperpolicy.distill.train import distill
from hyperpolicy.rl.config import PPOConfig, TrainConfig
from hyperpolicy.rl.evaluate import load_run
from hyperpolicy.rl.ppo import train

TINY_TF = {"d_model": 16, "n_layers": 1, "n_heads": 2, "d_ff": 32}
TINY_HD = {"base_hidden": (32, 32), "embed_dim": 16, "encoder_ff": 32}
EPISODE = {"episode_length": 30}


@pytest.fixture(scope="session")
def robots(robot_files) -> list[str]:
    """Three training robots and one held-out robot (never in the data), all generated."""
    return robot_files[:4]


@pytest.fixture(scope="session")
def teacher_dir(robots, tmp_path_factory) -> Path:
    cfg = TrainConfig(policy="metamorph_star", task="flat", robots=tuple(robots[:3]), seed=1,
                      policy_overrides=dict(TINY_TF), task_overrides=dict(EPISODE),
                      ppo=PPOConfig(total_steps=2 * 32, num_envs=2, rollout_steps=32, epochs=1, minibatch_size=32,
                                    checkpoint_every=1, warmup_iters=1, num_workers=0))
    return train(cfg, tmp_path_factory.mktemp("teacher") / "run", log=lambda s: None)


@pytest.fixture(scope="session")
def teacher(teacher_dir):
    return load_run(teacher_dir)


@pytest.fixture(scope="session")
def data_dir(teacher, robots, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("data") / "d"
    return collect(teacher, robots[:3], 48, out, envs_per_robot=2, robots_per_batch=2, seed=0, progress=False,
                   log=lambda s: None)


@pytest.fixture(scope="session")
def student_dir(data_dir, tmp_path_factory) -> Path:
    cfg = DistillConfig(data=str(data_dir), student="hyperdistill", epochs=2, batch_size=32,
                        student_overrides=dict(TINY_HD), checkpoint_every=1)
    return distill(cfg, tmp_path_factory.mktemp("student") / "run", log=lambda s: None)
