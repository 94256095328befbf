"""The same seed gives the same PPO run whatever the torch thread count (issue 10, section 7).

The sizes are chosen so that the update's tensors (minibatch 256 x width 256 = 65,536 elements) exceed
ATen's intra-op grain (32,768), so with 2 threads the element-wise ops, reductions and matmuls really
split their work."""

from __future__ import annotations

import pytest
import torch
from safetensors.torch import load_file

from hyperpolicy.rl.config import PPOConfig, TrainConfig
from hyperpolicy.rl.ppo import train
from hyperpolicy.runs.checkpoint import load_checkpoint


def run_weights(robots, path, threads: int) -> dict[str, torch.Tensor]:
    cfg = TrainConfig(policy="mlp", task="flat", robots=tuple(robots), seed=0, policy_overrides={"hidden": (256, 256)},
                      task_overrides={"episode_length": 30},
                      ppo=PPOConfig(total_steps=2 * 512, num_envs=8, rollout_steps=64, epochs=2, minibatch_size=256,
                                    num_workers=0, warmup_iters=1))
    old = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        train(cfg, path, log=lambda s: None)
    finally:
        torch.set_num_threads(old)
    return load_file(str(load_checkpoint(path)["path"] / "model.safetensors"))


@pytest.fixture(scope="module")
def runs(robot_files, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("threads")
    return {name: run_weights(robot_files[:2], tmp / name, threads)
            for name, threads in (("2a", 2), ("2b", 2), ("1", 1))}


def assert_identical(a, b):
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), f"{k}: max difference {(a[k] - b[k]).abs().max().item():.3g}"


def test_two_fresh_runs_with_two_threads_are_bit_identical(runs):
    assert_identical(runs["2a"], runs["2b"])


def test_one_and_two_threads_agree_to_float_rounding(runs):
    """1 and 2 threads split matmuls and reductions differently, so their float32 rounding differs, and Adam
    carries it into the weights: measured 4.3e-6 at most after 2 iterations of the tanh/orthogonal cpu MLP.
    The runs must still be the same run."""
    for k in runs["1"]:
        torch.testing.assert_close(runs["1"][k], runs["2a"][k], rtol=1e-4, atol=5e-5)
