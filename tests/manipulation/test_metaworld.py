"""Meta-World wrapper: observations, upright images, experts, instructions for all 50 tasks."""

from __future__ import annotations

import numpy as np
import pytest

from hyperpolicy import keys
from hyperpolicy.envs.manipulation import (
    INSTRUCTIONS,
    MT10,
    MT50,
    MetaWorldConfig,
    MetaWorldEnv,
    paraphrases,
    resolve_tasks,
)


def test_instructions_for_all_50_tasks():
    from metaworld.policies import ENV_POLICY_MAP

    assert set(INSTRUCTIONS) == set(ENV_POLICY_MAP) and len(INSTRUCTIONS) == 50
    sentences = set()
    for task, (canonical, *paras) in INSTRUCTIONS.items():
        assert len(paras) >= 5, task
        assert len(set(paras)) == len(paras) and canonical not in paras, task
        assert all(s.strip() and s[0].isupper() and s.endswith(".") for s in (canonical, *paras)), task
        sentences.add(canonical)
        assert tuple(paras) == paraphrases(task)
    assert len(sentences) == 50  # every task has its own canonical sentence


def test_resolve_tasks():
    assert resolve_tasks("mt10") == MT10 and len(MT10) == 10
    assert resolve_tasks("MT50") == MT50 and len(MT50) == 50
    assert resolve_tasks("reach-v3, push-v3") == ("reach-v3", "push-v3")
    with pytest.raises(ValueError, match="unknown Meta-World task"):
        resolve_tasks("reach-v2")
    with pytest.raises(ValueError, match="duplicates"):
        resolve_tasks("reach-v3,reach-v3")


def test_config_validation():
    with pytest.raises(ValueError, match="camera"):
        MetaWorldConfig(camera="nope")
    with pytest.raises(ValueError, match="unknown config key"):
        MetaWorldConfig.from_dict({"task": "reach-v3", "imagesize": 3})


def test_state_only_env_and_expert_succeeds():
    with MetaWorldEnv(MetaWorldConfig(task="reach-v3", render=False)) as env:
        obs, info = env.reset(seed=0)
        assert set(obs) == {keys.OBS_STATE, keys.OBS_ENV_STATE}
        raw = env.raw_observation
        np.testing.assert_array_equal(obs[keys.OBS_STATE], raw[:4].astype(np.float32))
        assert np.any(raw[36:39] != 0)  # goal-observable: the goal is in the observation
        expert = env.make_expert()
        success = False
        for _ in range(200):
            obs, _, _, trunc, info = env.step(expert(env.raw_observation))
            assert np.all(np.isfinite(obs[keys.OBS_ENV_STATE]))
            success |= info["success"]
            if success:
                break
        assert success
        assert info["instruction"] == INSTRUCTIONS["reach-v3"][0]


def test_variants_follow_seed():
    with MetaWorldEnv(MetaWorldConfig(task="push-v3", render=False, seed=3)) as env:
        a = env.reset(options={"variant": 4})[0][keys.OBS_ENV_STATE]
        b = env.reset(options={"variant": 4})[0][keys.OBS_ENV_STATE]
        c = env.reset(options={"variant": 5})[0][keys.OBS_ENV_STATE]
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a[4:7], c[4:7])  # object position differs between variants


def test_flipped_cameras_are_the_upside_down_ones():
    """A camera is flipped exactly when its image-up axis points down in the world (corner cameras)."""
    from hyperpolicy.envs.manipulation.metaworld_env import CAMERAS, UPSIDE_DOWN_CAMERAS

    with MetaWorldEnv(MetaWorldConfig(task="reach-v3", render=False)) as env:
        env.reset(seed=0)
        model, data = env._mw.model, env._mw.data
        for cam in CAMERAS:
            up = data.cam_xmat[model.camera(cam).id].reshape(3, 3)[:, 1]  # camera y axis in world
            assert (up[2] < 0) == (cam in UPSIDE_DOWN_CAMERAS), cam


@pytest.mark.render
@pytest.mark.usefixtures("require_gl")
def test_images_upright_fast_settings_and_renderer_closed():
    cfg = MetaWorldConfig(task="reach-v3", camera="corner", image_size=32)
    with MetaWorldEnv(cfg) as env, MetaWorldEnv(cfg, flip_upright=False) as raw_env:
        obs, _ = env.reset(seed=1)
        raw_obs, _ = raw_env.reset(seed=1)
        img = obs[env.image_key]
        assert img.shape == (32, 32, 3) and img.dtype == np.uint8 and img.std() > 5
        np.testing.assert_array_equal(img, raw_obs[raw_env.image_key][::-1, ::-1])  # rotated by 180
        obs2, *_ = env.step(np.zeros(4, np.float32))
        assert obs2[env.image_key].shape == (32, 32, 3)
        q = env._mw.model.vis.quality
        assert q.shadowsize == 0 and q.offsamples == 0
        assert not env._mw.model.light_castshadow.any() and not env._mw.model.mat_reflectance.any()
    assert env._renderer is None and raw_env._renderer is None and env._env is None
    env.close()  # closing twice is fine
