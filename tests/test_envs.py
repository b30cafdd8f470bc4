"""Every registered environment: API checks, determinism, pickling, long random rollouts, conditions."""

from __future__ import annotations

import os
import pickle
import signal
import subprocess
import sys
import textwrap
import warnings

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env

import uno_gym
from uno_gym import conditions
from uno_gym.envs import ENV_IDS, autopilot

SMALL = {"width": 32, "height": 32}
REGISTERED = tuple(sorted(k for k in gym.registry if k.startswith("uno_gym/")))
"""Every uno-gym id in Gymnasium's registry: the env tests run on all of them."""


@pytest.fixture(params=REGISTERED)
def env_id(request):
    return request.param


def test_registered():
    assert set(REGISTERED) == set(ENV_IDS) and len(REGISTERED) >= 2
    assert uno_gym.__version__


def test_gymnasium_check_env(env_id):
    """Gymnasium's checker (render check included) passes with every warning an error."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(env_id, render_mode="rgb_array", render_size=32, **SMALL)  # the passive checker runs here
        gym_check_env(env.unwrapped, skip_render_check=False)
        env.close()


def test_sb3_check_env(env_id):
    """SB3's checker passes with every warning an error; the only advice allowed is SB3's CnnPolicy note that
    the metric depth image is float32 and not in 0..255 (by design: MultiInputPolicy reads it as a vector)."""
    from stable_baselines3.common.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(gym.make(env_id, **SMALL), warn=False)
        warnings.filterwarnings("ignore", message=r"It seems that your observation depth is an image but its `dtype`")
        warnings.filterwarnings("ignore", message=r"It seems that your observation space depth is an image but the")
        check_env(gym.make(env_id), warn=True)  # default 64x64: above SB3's 36x36 CNN minimum


def test_state_space_is_bounded(env_id):
    env = gym.make(env_id, **SMALL)
    space = env.observation_space["state"]
    assert np.isfinite(space.low).all() and np.isfinite(space.high).all() and (space.low < space.high).all()
    env.reset(seed=5)
    for t in range(200):
        obs, _, terminated, truncated, _ = env.step(autopilot(env) if t % 2 else env.action_space.sample())
        # the unclipped state lies inside the declared bounds (the env clips; a too-narrow bound would hide values)
        raw = env.unwrapped._state().astype(np.float32)
        assert ((raw >= space.low - 1e-6) & (raw <= space.high + 1e-6)).all(), (raw, space.low, space.high)
        np.testing.assert_array_equal(obs["state"], np.clip(raw, space.low, space.high))
        if terminated or truncated:
            env.reset()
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
    assert [c.name for _, c in env.unwrapped._schedule] == ["fog_0", "blackout"]
    strong, info = env.reset(seed=0, options={"condition": "snow", "severity": 5})
    assert info["condition"] == "snow"
    assert env.unwrapped.active_condition().severity == 5
    mild, _ = env.reset(seed=0, options={"severity": np.int64(1)})  # severity alone: same condition, new severity
    assert env.unwrapped.active_condition().name == "snow" and env.unwrapped.active_condition().severity == 1
    assert mean_abs(strong["rgb"], mild["rgb"]) > 1.0, "severity 5 snow must differ from severity 1"
    with pytest.raises(ValueError, match="unknown reset options.*valid: condition, schedule, severity, fog"):
        env.reset(options={"colour": 1})
    env.close()


def mean_abs(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a.astype(np.float64) - b.astype(np.float64)).mean())


def test_reset_refuses_condition_with_schedule_and_changes_nothing():
    env = gym.make("uno_gym/Navigate-v0", condition="snow", **SMALL)
    env.reset(seed=0)
    before = env.unwrapped._schedule
    with pytest.raises(ValueError, match="either condition or schedule"):
        env.reset(seed=0, options={"condition": "frost", "schedule": "fog_rolling_in"})
    with pytest.raises(ValueError, match="1 to 5"):
        env.reset(seed=0, options={"condition": "frost", "severity": 9})
    assert env.unwrapped._schedule == before  # a refused reset changes no setting
    _, info = env.reset(seed=0, options={"schedule": "fog_rolling_in"})
    assert info["condition"] == "fog_0"
    env.close()


def test_fog_rule_at_make_and_reset():
    """A pure fog condition sets its own fog: an explicit fog no step would use is refused, never ignored."""
    with pytest.raises(ValueError, match="fog would be ignored"):
        gym.make("uno_gym/Navigate-v0", condition="fog_50", fog=20, **SMALL)
    with pytest.raises(ValueError, match="fog would be ignored"):
        gym.make("uno_gym/Navigate-v0", condition="fog_rolling_in", fog=20, **SMALL)
    env = gym.make("uno_gym/Navigate-v0", condition="fog_50", **SMALL)
    _, info = env.reset(seed=0)
    assert info["condition"] == "fog_50" and info["fog"] == 50.0
    with pytest.raises(ValueError, match="fog would be ignored"):
        env.reset(seed=0, options={"fog": 20})
    with pytest.raises(ValueError, match="fog would be ignored"):
        env.reset(seed=0, options={"condition": "fog_100", "fog": 20})
    _, info = env.reset(seed=0, options={"condition": "snow", "fog": np.float32(20)})
    assert info["condition"] == "snow@fog_20" and info["fog"] == 20.0
    _, info = env.reset(seed=0, options={"schedule": [(0, "fog_10"), (2, "frost")], "fog": 30.0})
    assert info["condition"] == "fog_10"  # a fog_N step keeps its own level; fog is the frost steps' level
    for _ in range(2):
        *_, info = env.step(np.zeros(2))
    assert info["condition"] == "frost@fog_30" and info["fog"] == 30.0
    env.close()
    follow = gym.make("uno_gym/Navigate-v0", fog=10, **SMALL)  # no condition: the fog level is the condition
    _, info = follow.reset(seed=0, options={"fog": 60})
    assert info["condition"] == "fog_60" and info["fog"] == 60.0
    follow.close()


@pytest.mark.parametrize("fog", [0, 1e-5, np.float32(33.3), np.float64(99.99999), 100, np.int64(50), 100.0])
def test_any_fog_level_works(fog):
    env = gym.make("uno_gym/Navigate-v0", fog=fog, **SMALL)
    obs, info = env.reset(seed=0)
    assert info["fog"] == pytest.approx(float(fog)) and env.observation_space.contains(obs)
    obs, *_, info = env.step(np.zeros(2))
    assert info["fog"] == pytest.approx(float(fog))
    _, info = env.reset(seed=0, options={"fog": fog})
    assert info["fog"] == pytest.approx(float(fog))
    env.close()


def test_reset_seed_and_options_types():
    env = gym.make("uno_gym/Navigate-v0", **SMALL)
    a, _ = env.reset(seed=np.int64(3))
    b, _ = env.reset(seed=3)
    np.testing.assert_array_equal(a["rgb"], b["rgb"])
    for seed in (-1, 2.5, "3", True):
        with pytest.raises(ValueError, match="seed must be a non-negative integer or None"):
            env.reset(seed=seed)
    with pytest.raises(ValueError, match="options must be a dict"):
        env.reset(options=[("condition", "snow")])
    _, info = env.reset(seed=3, options={"condition": None, "severity": None})  # None: unchanged
    assert info["condition"] == "fog_0"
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
        ({"condition": "sandstorm"}, "unknown condition.*valid"),
        ({"condition": 3}, "condition must be a name"),
        ({"condition": "snow", "severity": 7}, "severity must be an integer from 1 to 5"),
        ({"severity": 3.5}, "severity must be an integer from 1 to 5"),
        ({"severity": np.float64(3)}, "severity must be an integer from 1 to 5"),
        ({"severity": True}, "severity must be an integer from 1 to 5"),
        ({"fog": 150}, r"fog must be a number within 0\.\.100"),
        ({"fog": float("nan")}, r"fog must be a number within 0\.\.100"),
        ({"fog": -1e-9}, r"fog must be a number within 0\.\.100"),
        ({"fog": "50"}, r"fog must be a number within 0\.\.100"),
        ({"fog": True}, r"fog must be a number within 0\.\.100"),
        ({"width": 8}, r"width must be an integer in 16\.\.1024"),
        ({"width": 32.0}, r"width must be an integer in 16\.\.1024"),
        ({"height": 4096}, r"height must be an integer in 16\.\.1024"),
        ({"height": "64"}, r"height must be an integer in 16\.\.1024"),
        ({"max_depth": float("inf")}, "max_depth must be a finite number"),
        ({"max_depth": float("nan")}, "max_depth must be a finite number"),
        ({"max_depth": 0}, "max_depth must be a finite number"),
        ({"max_depth": -5.0}, "max_depth must be a finite number"),
        ({"max_depth": "50"}, "max_depth must be a finite number"),
        ({"render_size": 0}, r"render_size must be an integer or a \(width, height\) pair of integers in 16\.\.2048"),
        ({"render_size": 10**6}, r"render_size .* 16\.\.2048"),
        ({"render_size": (64,)}, r"render_size .* 16\.\.2048"),
        ({"render_size": (64, 0)}, r"render_size .* 16\.\.2048"),
        ({"render_size": (64.0, 64)}, r"render_size .* 16\.\.2048"),
        ({"render_size": "256"}, r"render_size .* 16\.\.2048"),
        ({"render_size": True}, r"render_size .* 16\.\.2048"),
        ({"observe_segmentation": "yes"}, "observe_segmentation must be True or False"),
        ({"render_rgbd": 1}, "render_rgbd must be True or False"),
        ({"render_mode": "ansi"}, "render_mode must be one of"),
        ({"condition": "snow", "schedule": "fog_rolling_in"}, "either condition or schedule"),
        ({"schedule": "meteor"}, "unknown schedule.*valid"),
        ({"schedule": 42}, "schedule must be a name"),
        ({"schedule": [(-1, "snow")]}, "non-negative integers"),
        ({"schedule": [(0, "snow"), (0, "frost")]}, "distinct"),
        ({"route_length": 5}, r"route_length must be a number within 40\.\.1000"),
        ({"route_length": "long"}, r"route_length must be a number within 40\.\.1000"),
        ({"num_obstacles": -1}, r"num_obstacles must be an integer in 0\.\.50"),
        ({"num_oncoming": 1.5}, r"num_oncoming must be an integer in 0\.\.50"),
        ({"num_pedestrians": True}, r"num_pedestrians must be an integer in 0\.\.50"),
    ],
)
def test_bad_arguments_raise_clear_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make("uno_gym/Drive-v0", **kwargs)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"num_furniture": -1}, r"num_furniture must be an integer in 0\.\.500"),
        ({"num_furniture": 2.0}, r"num_furniture must be an integer in 0\.\.500"),
        ({"num_clutter": 10**6}, r"num_clutter must be an integer in 0\.\.500"),
        ({"num_clutter": "8"}, r"num_clutter must be an integer in 0\.\.500"),
        ({"arena_size": float("nan")}, r"arena_size must be a number within 6\.\.40"),
    ],
)
def test_bad_navigate_arguments_raise_clear_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make("uno_gym/Navigate-v0", **kwargs)


def test_edge_arguments_accepted():
    """NumPy scalars and the limits of every range are valid input."""
    env = gym.make("uno_gym/Drive-v0", width=np.int64(16), height=np.int32(48), fog=np.float32(100), condition="snow",
                   severity=np.uint8(5), max_depth=np.float32(5.0), observe_segmentation=np.bool_(True),
                   render_mode="rgb_array", render_size=(np.int64(48), 16), num_obstacles=np.int64(0),
                   route_length=np.float64(40))
    obs, info = env.reset(seed=0)
    assert obs["rgb"].shape == (48, 16, 3) and env.observation_space.contains(obs)
    assert obs["depth"].max() <= 5.0 and info["condition"] == "snow@fog_100"
    assert env.unwrapped.active_condition().severity == 5
    assert env.render().shape == (16, 48, 3)
    env.close()
    nav = gym.make("uno_gym/Navigate-v0", width=1024, height=16, severity=1, num_furniture=np.int64(0),
                   num_clutter=0, arena_size=6, render_mode="rgb_array", render_size=np.int64(16))
    obs, _ = nav.reset(seed=0)
    assert obs["rgb"].shape == (16, 1024, 3) and nav.render().shape == (16, 16, 3)
    nav.close()


@pytest.mark.parametrize(
    "action",
    [[np.nan, 0.0], np.array([0.0, np.inf]), np.zeros(3), np.zeros((1, 2)), np.zeros((2, 1)), 0.5, "ab", None,
     [1 + 2j, 0.0], ["a", 1.0], {"steer": 0.0}],
)
def test_step_rejects_bad_action(action):
    env = gym.make("uno_gym/Drive-v0", **SMALL)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action .*(shape \(2,\)|finite|\[-1, 1\])"):
        env.step(action)
    env.step(np.zeros(2))  # still usable
    env.close()


def test_out_of_range_actions_are_clipped():
    """Gymnasium convention for Box actions: out-of-range values are clipped to the bounds, not an error."""
    a, b = gym.make("uno_gym/Drive-v0", **SMALL), gym.make("uno_gym/Drive-v0", **SMALL)
    a.reset(seed=1)
    b.reset(seed=1)
    for _ in range(5):
        oa, ra, *_ = a.step([7.0, -1e9])
        ob, rb, *_ = b.step(np.array([1.0, -1.0], np.float32))
        np.testing.assert_array_equal(oa["state"], ob["state"])
        assert ra == rb
    a.close()
    b.close()


def test_drive_autopilot_is_pure():
    """Two autopilot calls in one step give the same action and leave the env as it was, also while
    swerving around obstacles; driving on the autopilot still reaches the end of the road."""
    env = gym.make("uno_gym/Drive-v0", **SMALL)
    env.reset(seed=0)
    u = env.unwrapped
    swerved = False
    for _ in range(300):
        offset = u._avoid_offset
        first, second = autopilot(env), autopilot(env)
        np.testing.assert_array_equal(first, second)
        assert u._avoid_offset == offset
        swerved |= offset > 0
        *_, terminated, truncated, info = env.step(first)
        if terminated or truncated:
            break
    assert swerved, "the episode should pass an obstacle (the avoidance plan must move)"
    assert info["is_success"]
    env.close()


def test_crowded_navigate_layout_falls_back():
    """Absurdly many items: the layout keeps fewer (down to the empty room) instead of raising."""
    env = gym.make("uno_gym/Navigate-v0", num_furniture=500, num_clutter=500, arena_size=6, **SMALL)
    obs, _ = env.reset(seed=0)
    u = env.unwrapped
    kept = u.layout_items
    assert kept[0] < 500 and kept[1] < 500
    assert np.isfinite(u._dist).any() and u._goal_distance() > 1.0
    assert env.observation_space.contains(obs)
    for _ in range(20):
        obs, reward, terminated, truncated, _ = env.step(autopilot(env))
        assert np.isfinite(reward) and env.observation_space.contains(obs)
        if terminated or truncated:
            break
    again = gym.make("uno_gym/Navigate-v0", num_furniture=500, num_clutter=500, arena_size=6, **SMALL)
    again.reset(seed=0)
    assert again.unwrapped.layout_items == kept  # the fallback is deterministic too
    env.close()
    again.close()


def test_segmentation_stray_ids_are_background(monkeypatch):
    """Colours that decode to no geom (blends, ids past the scene) give the background class."""
    env = gym.make("uno_gym/Drive-v0", **SMALL)
    env.reset(seed=0)
    u = env.unwrapped
    r = u._renderer
    clean = r.segmentation(u.data, u._ego_cam, u.geom_class, u.background_class, update=True)
    assert (clean[-2:] != u.background_class).all(), "the bottom rows see the road"
    real = mujoco.mjr_readPixels
    stray = r._scene.ngeom + 3

    def read_with_stray_ids(rgb, depth, rect, ctx):
        real(rgb, depth, rect, ctx)
        if depth is None:  # the segmentation pass: rows 0..1 of the GL buffer are the image's bottom rows
            rgb[0, :, :] = (stray & 255, (stray >> 8) & 255, stray >> 16)
            rgb[1, :, :] = 255

    monkeypatch.setattr(mujoco, "mjr_readPixels", read_with_stray_ids)
    seg = r.segmentation(u.data, u._ego_cam, u.geom_class, u.background_class, update=True)
    assert (seg[-2:] == u.background_class).all()
    np.testing.assert_array_equal(seg[:-2], clean[:-2])
    env.close()


def test_render_size_pair():
    env = gym.make("uno_gym/Navigate-v0", render_mode="rgb_array", render_size=(64, 32), **SMALL)
    env.reset(seed=0)
    assert env.render().shape == (32, 64, 3)
    env.close()


def _run_isolated(code: str, env: dict[str, str], timeout: float) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh interpreter (own process group, so a hang kills its forked workers too)."""
    p = subprocess.Popen([sys.executable, "-c", textwrap.dedent(code)], env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        p.communicate()
        pytest.fail(f"timed out after {timeout} s (hung)")
    return subprocess.CompletedProcess(p.args, p.returncode, out, err)


def _env_without_lp() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k != "LP_NUM_THREADS"}


def test_async_vector_env_after_a_render_does_not_hang():
    """Forked workers must render after the parent rendered (Mesa llvmpipe threads do not survive fork)."""
    code = """
        import gymnasium as gym, numpy as np, uno_gym
        env = gym.make("uno_gym/Drive-v0", width=16, height=16)
        env.reset(seed=0)
        env.step(np.zeros(2))
        vec = gym.make_vec("uno_gym/Drive-v0", num_envs=2, vectorization_mode="async", width=16, height=16)
        obs, _ = vec.reset(seed=0)
        obs, *_ = vec.step(np.zeros((2, 2), np.float32))
        assert obs["rgb"].shape == (2, 16, 16, 3) and obs["rgb"].any()
        vec.close()
        env.close()
        print("OK")
    """
    res = _run_isolated(code, _env_without_lp(), timeout=120)
    assert res.returncode == 0 and "OK" in res.stdout, res.stderr[-2000:]


def test_import_sets_lp_num_threads_without_overriding_the_user():
    code = "import os, uno_gym; print(os.environ['LP_NUM_THREADS'])"
    assert _run_isolated(code, _env_without_lp(), timeout=120).stdout.strip() == "0"
    assert _run_isolated(code, {**_env_without_lp(), "LP_NUM_THREADS": "3"}, timeout=120).stdout.strip() == "3"


def test_renders_when_mujoco_was_imported_first():
    """``import mujoco`` before ``import uno_gym`` (MUJOCO_GL unset) still renders headless through EGL."""
    code = """
        import mujoco, gymnasium as gym, uno_gym
        env = gym.make("uno_gym/Navigate-v0", width=16, height=16)
        obs, _ = env.reset(seed=0)
        assert obs["rgb"].std() > 0
        print("OK")
    """
    env = {k: v for k, v in _env_without_lp().items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    res = _run_isolated(code, env, timeout=120)
    assert res.returncode == 0 and "OK" in res.stdout, res.stderr[-2000:]


def test_render_sensors_and_active_condition_validate_input():
    env = gym.make("uno_gym/Navigate-v0", schedule=[(0, "fog_0"), (np.int64(3), "snow")], **SMALL)
    u = env.unwrapped
    with pytest.raises(RuntimeError, match="reset"):
        u.render_sensors(0.0)
    env.reset(seed=0)
    rgb, depth, seg = u.render_sensors(np.float32(100))
    assert rgb.shape == (32, 32, 3) and depth.shape == (32, 32, 1) and seg.shape == (32, 32)
    for fog in (-1, 101, float("nan"), "50"):
        with pytest.raises(ValueError, match=r"fog must be a number within 0\.\.100"):
            u.render_sensors(fog)
    assert u.active_condition(np.int64(3)).name == "snow" and u.active_condition(2).name == "fog_0"
    for step in (-1, 2.5, "3"):
        with pytest.raises(ValueError, match="step must be a non-negative integer"):
            u.active_condition(step)
    env.close()


def test_render_segmentation_false_skips_only_the_ground_truth():
    a = gym.make("uno_gym/Drive-v0", condition="snow")
    b = gym.make("uno_gym/Drive-v0", condition="snow", render_segmentation=False)
    (oa, ia), (ob, ib) = a.reset(seed=3), b.reset(seed=3)
    for _ in range(3):
        np.testing.assert_array_equal(oa["rgb"], ob["rgb"])
        np.testing.assert_array_equal(oa["depth"], ob["depth"])
        assert (ib["segmentation"] == b.unwrapped.background_class).all()
        assert len(np.unique(ia["segmentation"])) > 1
        (oa, *_, ia), (ob, *_, ib) = a.step(np.zeros(2)), b.step(np.zeros(2))
    for kwargs in ({"observe_segmentation": True}, {"render_rgbd": False}):
        with pytest.raises(ValueError, match="render_segmentation=False needs"):
            gym.make("uno_gym/Drive-v0", render_segmentation=False, **kwargs)
    a.close()
    b.close()
