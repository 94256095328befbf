"""Gymnasium ids: ``gymnasium.make`` and ``gymnasium.make_vec`` build the hyperpolicy envs."""

from __future__ import annotations

import json
import subprocess
import sys

import gymnasium
import numpy as np
import pytest

import hyperpolicy.envs  # noqa: F401  (registers the ids)
from conftest import gym_asset
from hyperpolicy.envs.locomotion import LocomotionEnv
from hyperpolicy.envs.registration import LOCOMOTION_IDS, METAWORLD_ID
from hyperpolicy.keys import OBS_ACTION_MASK, OBS_HEIGHTMAP, OBS_PROPRIO

HOPPER = str(gym_asset("hopper"))


def test_one_id_per_locomotion_task():
    from hyperpolicy.envs.locomotion import list_tasks

    assert sorted(LOCOMOTION_IDS.values()) == sorted(list_tasks())
    assert all(env_id in gymnasium.registry for env_id in [*LOCOMOTION_IDS, METAWORLD_ID])


@pytest.mark.parametrize("env_id,task", sorted(LOCOMOTION_IDS.items()))
def test_make_builds_the_task_and_matches_the_env(env_id, task):
    env = gymnasium.make(env_id, robot=HOPPER, episode_length=3)
    assert env.spec.id == env_id
    assert isinstance(env.unwrapped, LocomotionEnv) and env.unwrapped.task_name == task
    direct = LocomotionEnv(HOPPER, task=task, episode_length=3)
    obs, _ = env.reset(seed=4)
    ref, _ = direct.reset(seed=4)
    assert obs.keys() == ref.keys()
    for k in obs:
        np.testing.assert_array_equal(obs[k], ref[k])
    action = np.where(ref[OBS_ACTION_MASK], 0.5, 0.0).astype(np.float32)
    truncated = False
    for _ in range(3):
        obs, reward, terminated, truncated, _ = env.step(action)
        ref, ref_reward, *_ = direct.step(action)
        assert reward == ref_reward
        np.testing.assert_array_equal(obs[OBS_PROPRIO], ref[OBS_PROPRIO])
    assert truncated and not terminated  # episode_length reached the env through make's kwargs
    env.close()


def test_make_vec_steps_a_batch():
    envs = gymnasium.make_vec("hyperpolicy/Obstacles-v0", num_envs=2, robot=HOPPER, num_obstacles=3)
    obs, _ = envs.reset(seed=0)
    assert obs[OBS_PROPRIO].shape[0] == 2 and obs[OBS_HEIGHTMAP].shape == (2, 1410)
    obs, reward, terminated, truncated, _ = envs.step(envs.action_space.sample())
    assert reward.shape == (2,) and np.isfinite(reward).all()
    envs.close()


def test_registering_imports_neither_mujoco_nor_metaworld():
    code = ("import sys, hyperpolicy.envs, gymnasium; print(sorted(m for m in ('mujoco', 'metaworld') "
            "if m in sys.modules)); print('hyperpolicy/Flat-v0' in gymnasium.registry)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["[]", "True"], out


def test_module_prefix_needs_no_prior_import():
    code = (f"import gymnasium; env = gymnasium.make('hyperpolicy.envs:hyperpolicy/Flat-v0', robot={HOPPER!r}); "
            "import json; print(json.dumps(env.unwrapped.task_name))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert json.loads(out.strip().splitlines()[-1]) == "flat"


def test_make_metaworld():
    from hyperpolicy.envs.manipulation import MetaWorldEnv
    from hyperpolicy.keys import OBS_ENV_STATE, OBS_STATE

    env = gymnasium.make(METAWORLD_ID, task="reach-v3", render=False, max_episode_steps=2)
    assert isinstance(env.unwrapped, MetaWorldEnv)
    obs, _ = env.reset(seed=0)
    assert obs[OBS_STATE].shape == (4,) and obs[OBS_ENV_STATE].shape == (39,)
    env.close()
