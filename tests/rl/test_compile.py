"""``PPOConfig.compile``: the compiled update takes the steps the eager one takes."""

from __future__ import annotations

import pytest
import torch

from hyperpolicy.rl.config import PPOConfig, TrainConfig
from hyperpolicy.rl.evaluate import load_run
from hyperpolicy.rl.ppo import train


@pytest.mark.slow  # ~1 min: inductor compiles the update (a C++ toolchain is needed)
def test_a_compiled_update_trains_the_weights_of_an_eager_one(robot_files, tmp_path, one_torch_thread):
    def run(compile_: bool):
        ppo = PPOConfig(total_steps=2 * 32, num_envs=2, rollout_steps=16, epochs=2, minibatch_size=16, num_workers=0,
                        warmup_iters=1, balance_warmup_iters=1, compile=compile_)
        cfg = TrainConfig(policy="mlp", task="flat", robots=(robot_files[0],), seed=0,
                          policy_overrides={"hidden": (16,)}, task_overrides={"episode_length": 20}, ppo=ppo)
        out = train(cfg, tmp_path / f"c{int(compile_)}", log=lambda s: None)
        return dict(load_run(out).policy.state_dict())

    eager, compiled = run(False), run(True)
    assert eager.keys() == compiled.keys()  # the module is saved uncompiled: no "_orig_mod." keys
    for k in eager:
        torch.testing.assert_close(compiled[k], eager[k], rtol=1e-4, atol=1e-5)
