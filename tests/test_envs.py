"""Every registered environment: API checks, determinism, pickling, long random rollouts, conditions."""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env

import uno_gym
from uno_gym import conditions
from uno_gym.envs import ENV_IDS, autopilot

SMALL = {"width": 32, "height": 32}


@pytest.fixture(params=ENV_IDS)
def env_id(request):
    return request.param


def test_registered():
    for env_id in ENV_IDS:
        assert env_id in gym.registry
    assert uno_gym.__version__


def test_gymnasium_check_env(env_id):
    env = gym.make(env_id, **SMALL)
    gym_check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_sb3_check_env(env_id):
    from stable_baselines3.common.env_checker import check_env

    env = gym.make(env_id, **SMALL)
    check_env(env, warn=False)
    env.close()


def test_observation_contract(env_id):
    env = gym.make(env_id, width=48, height=32, observe_segmentation=True)
    obs, info = env.reset(seed=3)
    u = env.unwrapped
    assert obs["rgb"].shape == (32, 48, 3) and obs["rgb"].dtype == np.uint8
    assert obs["depth"].shape == (32, 48, 1) and obs["depth"].dtype == np.float32
    assert 0 <= obs["depth"].min() and obs["depth"].max() <= u.max_depth
    assert obs["state"].shape == (len(u.state_names),)
    seg = info["segmentation"]
    assert seg.shape == (32, 48) and np.issubdtype(seg.dtype, np.integer)
    assert seg.min() >= 0 and seg.max() < len(u.class_names)
    assert len(np.unique(seg)) >= 3, "the camera should see several classes"
    np.testing.assert_array_equal(obs["segmentation"], seg)
    assert u.class_colors.shape == (len(u.class_names), 3)
    assert info["condition"] == "fog_0"
    env.close()


def test_same_seed_determinism(env_id):
    a, b = gym.make(env_id, **SMALL), gym.make(env_id, **SMALL)
    oa, _ = a.reset(seed=11)
    ob, _ = b.reset(seed=11)
    a.action_space.seed(5)
    for _ in range(50):
        act = a.action_space.sample()
        oa, ra, ta, tra, ia = a.step(act)
        ob, rb, tb, trb, ib = b.step(act)
        for k in oa:
            np.testing.assert_array_equal(oa[k], ob[k])
        assert ra == rb and ta == tb and tra == trb
        if ta or tra:
            oa, _ = a.reset(seed=12)
            ob, _ = b.reset(seed=12)
    a.close()
    b.close()


def test_different_seeds_give_different_scenes(env_id):
    env = gym.make(env_id, **SMALL)
    o1, _ = env.reset(seed=1)
    o2, _ = env.reset(seed=2)
    assert not np.array_equal(o1["rgb"], o2["rgb"])
    env.close()


def test_pickle_roundtrip_continues_identically(env_id):
    env = gym.make(env_id, **SMALL)
    env.reset(seed=4)
    for _ in range(5):
        env.step(np.array([0.1, 0.5], np.float32))
    clone = pickle.loads(pickle.dumps(env))
    for _ in range(5):
        oa, ra, *_ = env.step(np.array([0.2, 0.5], np.float32))
        ob, rb, *_ = clone.step(np.array([0.2, 0.5], np.float32))
        np.testing.assert_array_equal(oa["rgb"], ob["rgb"])
        np.testing.assert_array_equal(oa["state"], ob["state"])
        assert ra == rb
    env.close()
    clone.close()


def test_500_random_steps(env_id):
    env = gym.make(env_id, **SMALL)
    env.reset(seed=0)
    env.action_space.seed(0)
    for _ in range(500):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert np.isfinite(reward)
        terms = sum(v for k, v in info.items() if k.startswith("reward_"))
        assert reward == pytest.approx(terms), "reward terms in info must sum to the reward"
        if terminated or truncated:
            env.reset()
    env.close()


@pytest.mark.parametrize("cond", conditions.names())
def test_every_grid_condition_renders(env_id, cond):
    env = gym.make(env_id, condition=cond, **SMALL)
    obs, info = env.reset(seed=0)
    clean = gym.make(env_id, **SMALL)
    cobs, _ = clean.reset(seed=0)
    assert info["condition"] == cond
    c = conditions.resolve(cond)
    if c.name == "fog_0":
        np.testing.assert_array_equal(obs["rgb"], cobs["rgb"])
    elif c.modality == "depth":
        np.testing.assert_array_equal(obs["rgb"], cobs["rgb"])
        assert not np.array_equal(obs["depth"], cobs["depth"])
    else:
        assert not np.array_equal(obs["rgb"], cobs["rgb"])
        np.testing.assert_array_equal(obs["depth"], cobs["depth"])
    env.close()
    clean.close()


def test_fog_hides_distance(env_id):
    """Denser in-sim fog pulls far pixels towards the fog colour: less contrast in the image."""
    stds = []
    for fog in (0, 50, 100):
        env = gym.make(env_id, fog=fog, **SMALL)
        obs, _ = env.reset(seed=0)
        stds.append(obs["rgb"].astype(float).std())
        env.close()
    assert stds[0] > stds[1] > stds[2]


def test_schedule_changes_condition_mid_episode(env_id):
    env = gym.make(env_id, schedule=[(0, "fog_0"), (3, "blackout")], **SMALL)
    obs, info = env.reset(seed=0)
    seen = [info["condition"]]
    for _ in range(4):
        obs, *_, info = env.step(np.array([0.0, 0.3], np.float32))
        seen.append(info["condition"])
    assert seen[:3] == ["fog_0"] * 3 and seen[3:] == ["blackout"] * 2
    assert obs["rgb"].max() == 0
    env.close()


def test_named_schedule_and_reset_options(env_id):
    env = gym.make(env_id, condition="rgb_camera_failing", **SMALL)
    _, info = env.reset(seed=0)
    assert info["condition"] == "fog_0"
    _, info = env.reset(seed=0, options={"condition": "snow", "severity": 5})
    assert info["condition"] == "snow"
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"colour": 1})
    env.close()


def test_autopilot_reaches_goal(env_id):
    env = gym.make(env_id, **SMALL)
    successes = 0
    for seed in range(3):
        env.reset(seed=seed)
        while True:
            _, _, terminated, truncated, info = env.step(autopilot(env))
            if terminated or truncated:
                successes += info["is_success"]
                break
    assert successes >= 2
    env.close()


def test_render_chase_camera(env_id):
    env = gym.make(env_id, render_mode="rgb_array", render_size=96, **SMALL)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (96, 96, 3) and frame.dtype == np.uint8 and frame.std() > 5
    assert env.metadata["render_fps"] == round(1 / env.unwrapped.control_dt)
    env.close()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"condition": "sandstorm"}, "unknown condition"),
        ({"condition": "snow", "severity": 7}, "severity"),
        ({"fog": 150}, "fog"),
        ({"width": 8}, "width"),
        ({"render_mode": "ansi"}, "render_mode"),
        ({"condition": "snow", "schedule": "fog_rolling_in"}, "either condition or schedule"),
        ({"schedule": "meteor"}, "unknown schedule"),
    ],
)
def test_bad_arguments_raise_clear_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make("uno_gym/Drive-v0", **kwargs)


def test_step_rejects_bad_action():
    env = gym.make("uno_gym/Drive-v0", **SMALL)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(np.array([np.nan, 0.0]))
    env.close()
