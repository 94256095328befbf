"""Contract tests: every registered locomotion task x several robots (UNIMAL, Gymnasium ant, hopper,
humanoid)."""

from __future__ import annotations

import glob
import math
import os

import gymnasium
import mujoco
import numpy as np
import pytest

from hyperpolicy.envs.locomotion import (
    HEIGHTMAP_SIZE,
    OBS_ACTION_MASK,
    OBS_CONTEXT,
    OBS_HEIGHTMAP,
    OBS_LIMB_MASK,
    OBS_PROPRIO,
    OBS_STATE_MASK,
    LocomotionEnv,
    get_task,
    list_tasks,
    reward_key,
)
from hyperpolicy.morphology.mjcf import from_mjcf

UNIMAL = sorted(glob.glob("/work/shared/unimal/train/xml/*.xml"))
GYM = os.path.join(os.path.dirname(gymnasium.__file__), "envs/mujoco/assets")

# (robot file, config overrides)
ROBOTS = {
    "unimal0": (UNIMAL[0], {}),
    "unimal1": (UNIMAL[37], {}),
    "ant": (os.path.join(GYM, "ant.xml"), {"max_limbs": 13}),
    "hopper": (os.path.join(GYM, "hopper.xml"), {}),
    "humanoid": (os.path.join(GYM, "humanoid.xml"), {"max_limbs": 13, "max_joints": 3}),
}


def test_registry_has_the_five_tasks():
    assert set(list_tasks()) >= {"flat", "incline", "exploration", "variable_terrain", "obstacles"}


@pytest.mark.parametrize("robot", list(ROBOTS))
@pytest.mark.parametrize("task", list_tasks())
def test_contract(task, robot):
    path, overrides = ROBOTS[robot]
    env = LocomotionEnv(path, task=task, **overrides)
    cfg = env.config
    L, J = cfg.max_limbs, cfg.max_joints
    morph = from_mjcf(path)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert obs[OBS_PROPRIO].shape == (L, 13 + 2 * J) and obs[OBS_PROPRIO].dtype == np.float32
    assert obs[OBS_CONTEXT].shape == (L, 17 + 9 * J)
    assert obs[OBS_LIMB_MASK].sum() == morph.num_limbs
    assert obs[OBS_ACTION_MASK].shape == (L * J,) and obs[OBS_ACTION_MASK].sum() == morph.num_actuators
    assert (obs[OBS_PROPRIO][~obs[OBS_STATE_MASK]] == 0).all()
    assert (OBS_HEIGHTMAP in obs) == cfg.heightmap
    terms = get_task(task).reward_terms
    rng = np.random.default_rng(0)
    for _ in range(200):
        obs, reward, terminated, truncated, info = env.step(rng.uniform(-1, 1, L * J).astype(np.float32))
        for k, v in obs.items():
            assert np.isfinite(v).all(), k
        # the env's sensor-based state equals the reference feature extractor's
        np.testing.assert_allclose(obs[OBS_PROPRIO], env.sim.extractor.state(env.data), rtol=1e-5, atol=1e-5)
        assert np.isfinite(reward)
        assert reward == pytest.approx(sum(info[reward_key(t)] for t in terms))
        assert not info["unstable"]
        if terminated or truncated:
            obs, _ = env.reset()
    if cfg.heightmap:
        assert obs[OBS_HEIGHTMAP].shape == (HEIGHTMAP_SIZE,)


@pytest.mark.parametrize("task", list_tasks())
def test_same_seed_same_trajectory(task):
    def rollout(seed):
        env = LocomotionEnv(UNIMAL[5], task=task)
        obs, _ = env.reset(seed=seed)
        out = [obs]
        rng = np.random.default_rng(1)
        for _ in range(40):
            obs, r, te, tr, _ = env.step(rng.uniform(-1, 1, env.action_space.shape))
            out.append({**obs, "r": np.array(r)})
            if te or tr:
                out.append(env.reset()[0])
        return out

    a, b, c = rollout(7), rollout(7), rollout(8)
    for x, y in zip(a, b):
        assert x.keys() == y.keys()
        for k in x:
            np.testing.assert_array_equal(x[k], y[k])
    assert not np.array_equal(a[0][OBS_PROPRIO], c[0][OBS_PROPRIO])  # reset noise depends on the seed


def test_masked_action_slots_are_ignored():
    env1, env2 = LocomotionEnv(UNIMAL[0]), LocomotionEnv(UNIMAL[0])
    o1, _ = env1.reset(seed=0)
    env2.reset(seed=0)
    mask = o1[OBS_ACTION_MASK]
    rng = np.random.default_rng(0)
    for _ in range(10):
        a = rng.uniform(-1, 1, mask.shape)
        junk = np.where(mask, a, rng.uniform(-5, 5, mask.shape))
        r1 = env1.step(a)
        r2 = env2.step(junk)
        np.testing.assert_array_equal(r1[0][OBS_PROPRIO], r2[0][OBS_PROPRIO])


def test_bad_actions_raise():
    env = LocomotionEnv(UNIMAL[0])
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(5))
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.full(env.action_space.shape, np.nan))


@pytest.mark.parametrize("task", ["flat", "incline"])
def test_spawn_sits_just_above_the_terrain(task):
    for path, overrides in ROBOTS.values():
        env = LocomotionEnv(path, task=task, reset_noise=0.0, **overrides)
        env.reset(seed=0)
        m, d = env.model, env.data
        floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "terrain/floor")
        robot_geoms = np.flatnonzero(m.body_rootid[m.geom_bodyid] == m.body_rootid[env.sim.torso])
        gap = min(mujoco.mj_geomDistance(m, d, int(g), floor, 1.0, None) for g in robot_geoms)
        if task == "flat":
            assert gap == pytest.approx(env.config.spawn_clearance, abs=1e-4), path
        else:  # the clearance is vertical; the normal distance to the tilted plane is a bit smaller
            assert 0.5 * env.config.spawn_clearance < gap <= env.config.spawn_clearance + 1e-4, path


def test_incline_reward_is_velocity_along_the_slope():
    env = LocomotionEnv(UNIMAL[0], task="incline")
    env.reset(seed=0)
    x0 = env.sim.xy[0]
    _, _, _, _, info = env.step(np.zeros(env.action_space.shape))
    dx = env.sim.xy[0] - x0
    assert info["reward/forward"] == pytest.approx(dx / 0.02 / math.cos(math.radians(10.0)))


def test_exploration_rewards_new_cells_once():
    env = LocomotionEnv(UNIMAL[0], task="exploration", reset_noise=0.0)
    env.reset(seed=0)
    task = env.sim.task
    assert task.num_visited == 1
    qx = env.model.jnt_qposadr[env.model.body_jntadr[env.sim.torso]]
    env.data.qpos[qx] += 1.5  # teleport the robot one cell ahead
    mujoco.mj_forward(env.model, env.data)
    _, r1, _, _, i1 = env.step(np.zeros(env.action_space.shape))
    _, r2, _, _, i2 = env.step(np.zeros(env.action_space.shape))
    assert i1["reward/exploration"] == 1.0 and i2["reward/exploration"] == 0.0
    assert task.num_visited == 2
    env.reset(seed=1)
    assert task.num_visited == 1


def test_time_limit_is_truncation_not_termination():
    env = LocomotionEnv(UNIMAL[0], episode_length=20, fall_ratio=0.0)
    env.reset(seed=0)
    for t in range(20):
        _, _, te, tr, _ = env.step(np.zeros(env.action_space.shape))
        assert not te
        assert tr == (t == 19)


def test_termination_when_the_robot_falls():
    # the hopper cannot stand with zero torques: it topples and its torso drops below half its height
    env = LocomotionEnv(ROBOTS["hopper"][0], task="flat")
    env.reset(seed=0)
    init = env.sim.init_height
    for _ in range(1000):
        _, _, te, tr, info = env.step(np.zeros(env.action_space.shape))
        if te or tr:
            break
    assert te and not tr
    assert info["torso_height"] <= 0.5 * init
    assert not info["unstable"]


def test_no_termination_while_standing():
    # the same hopper with termination disabled runs to the time limit
    env = LocomotionEnv(ROBOTS["hopper"][0], task="flat", fall_ratio=0.0, episode_length=300)
    env.reset(seed=0)
    for _ in range(300):
        _, _, te, tr, _ = env.step(np.zeros(env.action_space.shape))
        assert not te
    assert tr


def test_render_mode_is_validated():
    with pytest.raises(ValueError, match="render_mode"):
        LocomotionEnv(UNIMAL[0], render_mode="human")


def test_context_is_scaled_with_bounds():
    from hyperpolicy.morphology.features import ContextBounds

    bounds = ContextBounds.fit([from_mjcf(p) for p in UNIMAL[:10]])
    env = LocomotionEnv(UNIMAL[0], context_bounds=bounds)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    ctx = obs[OBS_CONTEXT]
    assert np.abs(ctx).max() <= 1.0 and np.abs(ctx).max() > 0.5
    raw = LocomotionEnv(UNIMAL[0]).reset(seed=0)[0][OBS_CONTEXT]
    assert not np.allclose(ctx, raw)
