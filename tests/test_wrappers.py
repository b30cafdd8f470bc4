"""PerceptionObservation / VectorPerceptionObservation: spaces, oracle exactness, front-end plumbing, batching."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import uno_gym  # noqa: F401
from uno_gym import catalog
from uno_gym.wrappers import PerceptionObservation, VectorPerceptionObservation, area_downsample

ENV_ID = "uno_gym/Drive-v0"


def make(**kwargs) -> gym.Env:
    return gym.make(ENV_ID, width=32, height=32, **kwargs)


class DummyFrontEnd:
    """Input-dependent probabilities (so batching mistakes show) and fixed/derived deviation ratios."""

    name = "dummy"

    def __init__(self, num_classes: int) -> None:
        self.num_classes = num_classes
        self.calls: list[int] = []

    def predict(self, rgb: np.ndarray, depth: np.ndarray):
        self.calls.append(rgb.shape[0])
        x = rgb.astype(np.float32).transpose(0, 3, 1, 2) / 255.0  # B,3,H,W
        logits = np.concatenate([x[:, c % 3:c % 3 + 1] * (c + 1) for c in range(self.num_classes)], axis=1)
        e = np.exp(logits - logits.max(1, keepdims=True))
        b = rgb.shape[0]
        return e / e.sum(1, keepdims=True), {"rgb": np.full(b, 0.5, np.float32),
                                              "depth": depth.reshape(b, -1).mean(1).astype(np.float32)}


def num_classes() -> int:
    return len(make().unwrapped.class_names)


def test_check_env_oracle():
    env = PerceptionObservation(make(), "oracle", size=(16, 16))
    check_env(env, skip_render_check=True)
    sb3_check_env(env)
    assert env.observation_space["semantic"].shape == (num_classes(), 16, 16)
    assert env.observation_space["state"] == env.env.observation_space["state"]


def test_oracle_full_resolution_is_ground_truth():
    env = PerceptionObservation(make(), "oracle", size=None)
    obs, info = env.reset(seed=0)
    for _ in range(3):
        sem = obs["semantic"]
        assert sem.shape == (num_classes(), 32, 32) and sem.dtype == np.float32
        np.testing.assert_array_equal(sem.argmax(0), info["segmentation"])
        np.testing.assert_array_equal(sem.max(0), 1.0)
        assert info["deviation"] == {}
        assert env.observation_space.contains(obs)
        obs, _, _, _, info = env.step(np.zeros(2, np.float32))


@pytest.mark.parametrize("size", [(8, 8), (12, 10)])
def test_oracle_downsampled_is_area_average(size):
    env = PerceptionObservation(make(), "oracle", size=size)
    obs, info = env.reset(seed=1)
    sem = obs["semantic"]
    c = num_classes()
    np.testing.assert_allclose(sem.sum(0), 1.0, atol=1e-5)
    onehot = np.eye(c, dtype=np.float32)[info["segmentation"]].transpose(2, 0, 1)
    expected = torch.nn.functional.adaptive_avg_pool2d(torch.from_numpy(onehot)[None], size)[0].numpy()
    np.testing.assert_allclose(sem, expected, atol=1e-6)
    if size == (8, 8):
        np.testing.assert_allclose(sem, onehot.reshape(c, 8, 4, 8, 4).mean((2, 4)), atol=1e-6)
    assert env.observation_space.contains(obs)


def test_area_downsample_matches_torch_on_random_maps():
    x = np.random.default_rng(0).random((2, 3, 37, 23)).astype(np.float32)
    for size in [(5, 7), (37, 23), (1, 1), (10, 4)]:
        expected = torch.nn.functional.adaptive_avg_pool2d(torch.from_numpy(x), size).numpy()
        np.testing.assert_allclose(area_downsample(x, size), expected, atol=1e-6)


def test_unknown_front_end_raises_before_any_work():
    with pytest.raises(ValueError) as err:
        PerceptionObservation(object(), "no-such-net")  # not even an environment: the name is checked first
    for name in catalog.front_ends():
        assert name in str(err.value)
    assert set(catalog.front_ends()) == {"oracle", "rgb", "depth", "softmult", "softmult_t", "noisyor", "noisyor_t",
                                         "fusenet", "ssma", "uno", "uno++", "uno-cl", "uno++-cl", "uno-gd", "uno++-gd",
                                         "uno++-gdc", "delta-switch", "max-confidence", "privileged-switch"}
    with pytest.raises(ValueError, match="valid"):
        VectorPerceptionObservation(object(), "no-such-net")


def test_dummy_front_end_flows_through():
    fe = DummyFrontEnd(num_classes())
    env = PerceptionObservation(make(), fe, size=(16, 16))
    obs, info = env.reset(seed=0)
    assert set(info["deviation"]) == {"rgb", "depth"} and info["deviation"]["rgb"] == 0.5
    assert isinstance(info["deviation"]["depth"], float)
    obs, _, _, _, info = env.step(np.zeros(2, np.float32))
    assert info["deviation"]["rgb"] == 0.5
    np.testing.assert_allclose(obs["semantic"].sum(0), 1.0, atol=1e-5)
    assert env.observation_space.contains(obs) and fe.calls == [1, 1]


def test_front_end_class_count_mismatch():
    with pytest.raises(ValueError, match="classes"):
        PerceptionObservation(make(), DummyFrontEnd(3))


def test_vector_matches_single_env():
    fe, single_fe = DummyFrontEnd(num_classes()), DummyFrontEnd(num_classes())
    vec = VectorPerceptionObservation(SyncVectorEnv([make, make]), fe, size=(16, 16))
    singles = [PerceptionObservation(make(), single_fe, size=(16, 16)) for _ in range(2)]
    actions = np.array([[0.5, 0.1], [0.3, -0.2]], np.float32)
    obs, infos = vec.reset(seed=3)
    outs = [s.reset(seed=3 + i) for i, s in enumerate(singles)]
    assert vec.observation_space.contains(obs)
    for step in range(3):
        for i, (o, info) in enumerate(outs):
            np.testing.assert_array_equal(obs["semantic"][i], o["semantic"])
            np.testing.assert_array_equal(obs["state"][i], o["state"])
            assert infos["deviation"]["depth"][i] == pytest.approx(info["deviation"]["depth"])
        assert infos["_deviation"].all() and infos["deviation"]["_rgb"].all()
        if step < 2:
            obs, _, _, _, infos = vec.step(actions)
            outs = [(o, info) for o, _, _, _, info in (s.step(actions[i]) for i, s in enumerate(singles))]
    assert fe.calls == [2, 2, 2]  # reset + 2 steps: one batched predict for both sub-environments each time
    assert single_fe.calls == [1] * 6
    vec.close()


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_vector_oracle_autoreset(mode):
    def short():
        return make(max_episode_steps=2)

    vec = VectorPerceptionObservation(SyncVectorEnv([short, short], autoreset_mode=mode), "oracle", size=None)
    obs, infos = vec.reset(seed=0)
    saw_final = False
    for _ in range(3):
        np.testing.assert_array_equal(obs["semantic"].argmax(1), infos["segmentation"])
        assert vec.observation_space.contains(obs)
        obs, _, term, trunc, infos = vec.step(np.zeros((2, 2), np.float32))
        if mode == AutoresetMode.SAME_STEP and "final_obs" in infos:
            saw_final = True
            for i in np.flatnonzero(infos["_final_obs"]):
                final = infos["final_obs"][i]
                assert set(final) == {"semantic", "state"}
                np.testing.assert_array_equal(final["semantic"].argmax(0), infos["final_info"]["segmentation"][i])
                assert vec.single_observation_space.contains(final)
            assert "deviation" in infos["final_info"]
    assert saw_final == (mode == AutoresetMode.SAME_STEP)
    vec.close()


class TrainedFrontEnd(DummyFrontEnd):
    """A front-end that, like a learned one, remembers the max_depth and frame size of its training data."""

    def __init__(self, num_classes: int, max_depth: float = 50.0, frame_size: tuple[int, int] = (32, 32)) -> None:
        super().__init__(num_classes)
        self.max_depth, self.frame_size = max_depth, frame_size


def test_front_end_must_fit_max_depth_and_frame_size():
    c = num_classes()
    assert make().unwrapped.max_depth == 50.0
    PerceptionObservation(make(), TrainedFrontEnd(c))  # the same max_depth and size: fine
    with pytest.raises(ValueError, match=r"max_depth 50 m .* environment has max_depth 20 m; make the environment "
                                         r"with max_depth=50"):
        PerceptionObservation(make(max_depth=20.0), TrainedFrontEnd(c))
    with pytest.raises(ValueError, match=r"trained on 64x48 frames but the environment renders 32x32; .*width=64, "
                                         r"height=48"):
        PerceptionObservation(make(), TrainedFrontEnd(c, frame_size=(48, 64)))
    with pytest.raises(ValueError, match="max_depth"):
        VectorPerceptionObservation(SyncVectorEnv([lambda: make(max_depth=20.0)]), TrainedFrontEnd(c))
    with pytest.raises(ValueError, match="renders 32x32"):
        VectorPerceptionObservation(SyncVectorEnv([make]), TrainedFrontEnd(c, frame_size=(64, 64)))
    PerceptionObservation(make(max_depth=20.0), "oracle")  # the ground truth has no depth input


def test_shipped_front_end_refuses_another_max_depth_or_size():
    full = gym.make(ENV_ID)  # the shipped weights' own 64x64 frames, max_depth 50
    env = PerceptionObservation(full, "rgb", size=(16, 16))
    assert env.front_end.max_depth == 50.0 and env.front_end.frame_size == (64, 64)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    with pytest.raises(ValueError, match="max_depth 50 m .*max_depth 30 m"):
        PerceptionObservation(gym.make(ENV_ID, max_depth=30.0), "rgb")
    with pytest.raises(ValueError, match="trained on 64x64 frames but the environment renders 32x32"):
        PerceptionObservation(make(), "uno")


def test_device_argument():
    env = PerceptionObservation(gym.make(ENV_ID), "depth", device="cpu")
    assert env.front_end.device == torch.device("cpu")
    assert env._saved_kwargs["device"] == "cpu"
    with pytest.raises(ValueError, match=r"unknown device 'gpu'; valid: 'cpu', 'cuda', 'cuda:N'"):
        PerceptionObservation(make(), "oracle", device="gpu")
    with pytest.raises(ValueError, match="unknown device"):
        VectorPerceptionObservation(SyncVectorEnv([make]), "oracle", device="tpu")
    with pytest.raises(ValueError, match="device must be a string or torch.device"):
        PerceptionObservation(make(), "oracle", device=3.5)


@pytest.mark.parametrize("size", ["16", (0, 8), (8, 33), (8.5, 8), (True, 8), (8, 8, 8)])
def test_bad_sizes_name_the_valid_range(size):
    with pytest.raises(ValueError, match=r"size must .*1\.\.32 x 1\.\.32"):
        PerceptionObservation(make(), "oracle", size=size)


def test_bad_env_and_front_end_values():
    with pytest.raises(ValueError, match="wraps a gymnasium.Env"):
        PerceptionObservation(object(), "oracle")
    with pytest.raises(ValueError, match="wraps a gymnasium.vector.VectorEnv"):
        VectorPerceptionObservation(make(), "oracle")
    with pytest.raises(ValueError, match="front_end must be one of oracle, rgb, .*uno\\+\\+-gdc or an object with predict"):
        PerceptionObservation(make(), 3)  # neither a name nor a front-end object
    assert PerceptionObservation(make(), "oracle", size=np.int64(8)).size == (8, 8)
