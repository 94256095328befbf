"""FlatSpaces: a LocomotionEnv with flat Box spaces for single-robot RL libraries."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import GYM_ASSETS, generated_robot_files
from hyperpolicy.envs.locomotion import LocomotionEnv
from hyperpolicy.envs.locomotion.flat import FlatSpaces, fitting_padding, make_flat_env
from hyperpolicy.keys import OBS_ACTION_MASK, OBS_PROPRIO, OBS_STATE_MASK

ROBOTS = {"generated": (generated_robot_files()[0], "flat"), "ant": (str(GYM_ASSETS / "ant.xml"), "flat"),
          "generated_vt": (generated_robot_files()[1], "variable_terrain")}


@pytest.mark.parametrize("name", list(ROBOTS))
def test_spaces_hold_only_the_real_entries(name):
    robot, task = ROBOTS[name]
    pad = fitting_padding(robot)
    inner = LocomotionEnv(robot, task=task, episode_length=40, **pad)
    env = FlatSpaces(inner)
    obs_dict, _ = inner.reset(seed=3)
    n_state = int(obs_dict[OBS_STATE_MASK].sum())
    n_hm = 1410 if task == "variable_terrain" else 0
    assert env.observation_space.shape == (n_state + n_hm,)
    assert env.action_space.shape == (int(obs_dict[OBS_ACTION_MASK].sum()),)
    assert env.action_space.shape[0] == inner.morph.num_actuators
    obs, _ = env.reset(seed=3)
    assert obs.dtype == np.float32 and env.observation_space.contains(obs)
    # the same values as the padded state at its unmasked positions, in row-major order
    np.testing.assert_array_equal(obs[:n_state], obs_dict[OBS_PROPRIO][obs_dict[OBS_STATE_MASK]])
    for _ in range(40):
        obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        assert np.isfinite(obs).all()
        if terminated or truncated:
            break


def test_rewards_and_info_equal_the_wrapped_env():
    robot = generated_robot_files()[0]
    flat, ref = make_flat_env(robot, episode_length=60), LocomotionEnv(robot, episode_length=60)
    flat.reset(seed=11)
    obs_ref, _ = ref.reset(seed=11)
    rng = np.random.default_rng(0)
    mask = obs_ref[OBS_ACTION_MASK]
    steps = 0
    while True:
        a = rng.uniform(-1, 1, flat.action_space.shape)
        padded = np.zeros(mask.shape)
        padded[mask] = a
        obs, r, term, trunc, info = flat.step(a)
        obs_ref, r_ref, term_ref, trunc_ref, info_ref = ref.step(padded)
        steps += 1
        assert r == r_ref and (term, trunc) == (term_ref, trunc_ref)
        assert info == info_ref
        np.testing.assert_array_equal(obs, obs_ref[OBS_PROPRIO][obs_ref[OBS_STATE_MASK]])
        if term or trunc:
            break
    assert steps > 1


def test_a_wrong_action_shape_names_the_expected_one():
    env = make_flat_env(generated_robot_files()[0])
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"expected shape \(\d+,\) \(one entry per motor\)"):
        env.step(np.zeros(env.action_space.shape[0] + 1))


def test_fitting_padding_grows_only_what_does_not_fit():
    assert fitting_padding(generated_robot_files()[0]) == {}
    assert fitting_padding(str(GYM_ASSETS / "ant.xml")) == {"max_limbs": 13}
