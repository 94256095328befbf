"""Exact snapshots of the batched env (what PPO --resume relies on) and fixed robot assignment."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hyperpolicy.envs.locomotion.batched import BatchedLocomotionEnv


def _rollout(robots, task, workers, restore_at=None, steps=70):
    env = BatchedLocomotionEnv(robots, 4, task, {"episode_length": 25}, num_workers=workers)
    env.reset(seed=1)
    rng = np.random.default_rng(0)
    actions = [rng.uniform(-1, 1, (4, env.action_dim)) for _ in range(steps)]
    out = []
    try:
        for t, a in enumerate(actions):
            if t == restore_at:
                state = json.loads(json.dumps(env.get_state()))  # through JSON, as in a checkpoint
                env.close()
                env = BatchedLocomotionEnv(robots, 4, task, {"episode_length": 25}, num_workers=workers)
                env.set_state(state)
            obs, reward, term, trunc, info = env.step(a)
            out.append((obs, reward, term, trunc, info["episode_return"]))
    finally:
        env.close()
    return out


@pytest.mark.parametrize("task,workers", [("flat", 0), ("variable_terrain", 0), ("exploration", 0),
                                          ("obstacles", 0), ("variable_terrain", 2)])
def test_get_set_state_continues_bit_identically(robot_files, task, workers):
    robots = robot_files[:3]
    straight = _rollout(robots, task, workers)
    resumed = _rollout(robots, task, workers, restore_at=40)  # mid-episode (episodes of 25 steps)
    for t, (a, b) in enumerate(zip(straight, resumed)):
        for key in a[0]:
            np.testing.assert_array_equal(a[0][key], b[0][key], err_msg=f"step {t}, {key}")
        for x, y in zip(a[1:], b[1:]):
            np.testing.assert_array_equal(x, y, err_msg=f"step {t}")


def test_set_state_refuses_another_env(robot_files):
    robots = robot_files[:3]
    with BatchedLocomotionEnv(robots, 2, "flat", num_workers=0) as env:
        env.reset(seed=0)
        state = env.get_state()
    with BatchedLocomotionEnv(robots[:2], 2, "flat", num_workers=0) as other, pytest.raises(ValueError, match="pool"):
        other.set_state(state)


def test_fixed_robots_assign_each_slot(robot_files):
    robots = robot_files[:3]
    fixed = [2, 0, 1, 2]
    with BatchedLocomotionEnv(robots, 4, "flat", {"episode_length": 5}, num_workers=0, fixed_robots=fixed) as env:
        _, info = env.reset(seed=0)
        assert info["robot_index"].tolist() == [2, 0, 1, 2]
        for _ in range(12):  # across auto-resets the assignment holds
            _, _, _, _, info = env.step(np.zeros((4, env.action_dim)))
            assert info["robot_index"].tolist() == [2, 0, 1, 2]
    with pytest.raises(ValueError, match="fixed_robots"):
        BatchedLocomotionEnv(robots, 2, "flat", num_workers=0, fixed_robots=[0, 3])
