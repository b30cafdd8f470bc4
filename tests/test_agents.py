"""Agents: feature extractor, perception-noise augmentation, config merging, PPO training/resume/reload, CLI."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

import uno_gym  # noqa: F401
from uno_gym.agents.augment import PerceptionNoise, augment_semantic
from uno_gym.agents.config import ENV_DEFAULTS, PolicyConfig, config_for, merged
from uno_gym.agents.features import SemanticStateExtractor
from uno_gym.agents.train import FogChoice, latest_checkpoint, load_policy, train_policy
from uno_gym.cli import build_parser, main
from uno_gym.wrappers import PerceptionObservation

ENV_ID = "uno_gym/Drive-v0"
TINY = {"n_envs": 1, "vec_env": "dummy", "n_steps": 32, "batch_size": 32, "n_epochs": 1, "checkpoint_freq": 32,
        "semantic_size": 16, "env_kwargs": {"width": 32, "height": 32}, "net_arch": (32,), "cnn_dim": 32, "state_dim": 8,
        "bc_steps": 48, "bc_epochs": 2}


def oracle_env(strength: float | None = None) -> gym.Env:
    env = PerceptionObservation(gym.make(ENV_ID, width=32, height=32), "oracle", size=(16, 16))
    return env if strength is None else PerceptionNoise(env, strength)


# ---------------------------------------------------------------------- features
@pytest.mark.parametrize("features_dim, expected", [(None, 160), (64, 64)])
def test_features_extractor_shape(features_dim, expected):
    space = spaces.Dict({"semantic": spaces.Box(0, 1, (10, 32, 32), np.float32),
                         "state": spaces.Box(-np.inf, np.inf, (6,), np.float32)})
    ext = SemanticStateExtractor(space, features_dim=features_dim)
    out = ext({"semantic": torch.rand(4, 10, 32, 32), "state": torch.randn(4, 6)})
    assert out.shape == (4, expected) and ext.features_dim == expected


# ---------------------------------------------------------------------- augmentation
@pytest.mark.parametrize("strength", [0.1, 0.5, 1.0, 2.0])
def test_augment_semantic_keeps_distributions(strength):
    rng = np.random.default_rng(0)
    onehot = np.eye(5, dtype=np.float32)[rng.integers(5, size=(12, 9))].transpose(2, 0, 1)
    for _ in range(5):
        q = augment_semantic(onehot, strength, rng)
        assert q.dtype == np.float32 and q.shape == onehot.shape
        assert q.min() >= 0 and q.max() <= 1
        np.testing.assert_allclose(q.sum(0), 1.0, atol=1e-5)
    assert augment_semantic(onehot, 0.0, rng) is onehot
    with pytest.raises(ValueError):
        augment_semantic(onehot, -1.0, rng)


def test_perception_noise_valid_and_deterministic():
    def rollout(seed: int) -> list[np.ndarray]:
        env = oracle_env(0.8)
        obs, _ = env.reset(seed=seed)
        out = [obs["semantic"]]
        for _ in range(3):
            obs, *_ = env.step(np.zeros(2, np.float32))
            out.append(obs["semantic"])
        obs, _ = env.reset()  # unseeded reset continues the seeded stream
        out.append(obs["semantic"])
        assert env.observation_space.contains(obs)
        return out

    a, b, c = rollout(7), rollout(7), rollout(8)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert any(not np.array_equal(x, y) for x, y in zip(a, c))
    for x in a:
        np.testing.assert_allclose(x.sum(0), 1.0, atol=1e-5)
    clean, _ = oracle_env().reset(seed=7)
    zero, _ = oracle_env(0.0).reset(seed=7)
    np.testing.assert_array_equal(zero["semantic"], clean["semantic"])


def test_fog_choice_draws_training_fogs():
    env = FogChoice(gym.make(ENV_ID, width=32, height=32), (0.0, 50.0))
    fogs = {env.reset(seed=s)[1]["fog"] for s in range(6)}
    assert fogs <= {0.0, 50.0} and len(fogs) == 2
    assert env.reset(seed=0, options={"fog": 80.0})[1]["fog"] == 80.0


# ---------------------------------------------------------------------- config
def test_config_merges_field_by_field():
    cfg = config_for("uno_gym/Navigate-v0", env_kwargs={"width": 32}, seed=3)
    assert cfg.ent_coef == ENV_DEFAULTS["uno_gym/Navigate-v0"]["ent_coef"] and cfg.seed == 3
    assert cfg.env_kwargs == {"width": 32}
    cfg2 = config_for(ENV_ID, **{**TINY, "env_kwargs": {"height": 16}})
    assert cfg2.env_kwargs == {"height": 16}
    assert merged(cfg, {"env_kwargs": {"height": 16}}).env_kwargs == {"width": 32, "height": 16}
    assert cfg.env_kwargs == {"width": 32}  # the base is not mutated
    assert PolicyConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="unknown PolicyConfig fields"):
        config_for(ENV_ID, n_env=2)


# ---------------------------------------------------------------------- training
@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> tuple[PolicyConfig, Path]:
    out = tmp_path_factory.mktemp("ppo")
    cfg = config_for(ENV_ID, timesteps=32, seed=5, **TINY)  # one rollout + one PPO update
    path = train_policy(cfg, out, progress=False)
    return cfg, path


def test_training_writes_artifacts(trained):
    cfg, path = trained
    out = path.parent
    assert path == out / "policy.zip" and path.is_file()
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["timesteps_done"] == 32 and manifest["seed"] == 5 and manifest["front_end"] == "oracle"
    assert manifest["config"] == json.loads(json.dumps(cfg.to_dict()))
    assert {"stable_baselines3", "torch"} <= set(manifest["versions"])
    assert "mean_episode_return" in manifest["final_stats_last_100_episodes"]
    assert sorted(p.name for p in (out / "checkpoints").glob("*.zip")) == ["bc_policy.zip", "ppo_32_steps.zip"]
    bc = manifest["behaviour_cloning"]
    assert bc["bc_samples"] == 48 and bc["bc_loss_last"] < bc["bc_loss_first"]
    assert list((out / "tb").rglob("events.out.tfevents*"))


def test_training_is_deterministic_under_seed(trained, tmp_path):
    _, path = trained
    other = train_policy(config_for(ENV_ID, timesteps=32, seed=5, **TINY), tmp_path, progress=False)
    a, b = load_policy(path).policy.state_dict(), load_policy(other).policy.state_dict()
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k])


def test_reloaded_policy_acts_identically(trained, tmp_path):
    _, path = trained
    model = load_policy(path)
    env = oracle_env()
    obs_list = [env.reset(seed=0)[0]]
    for _ in range(3):
        obs_list.append(env.step(np.zeros(2, np.float32))[0])
    batch = {k: np.stack([o[k] for o in obs_list]) for k in obs_list[0]}
    model.save(tmp_path / "copy.zip")
    again = load_policy(tmp_path / "copy.zip")
    a, _ = model.predict(batch, deterministic=True)
    b, _ = again.predict(batch, deterministic=True)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(load_policy(path.parent).predict(batch, deterministic=True)[0], a)


def test_resume_continues_timesteps(trained, tmp_path):
    _, path = trained

    out = tmp_path / "run"
    shutil.copytree(path.parent, out)
    train_policy(config_for(ENV_ID, timesteps=64, seed=5, **TINY), out, progress=False)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["timesteps_done"] == 64 and manifest["timesteps_this_run"] == 32
    assert manifest["resumed_from"].endswith("ppo_32_steps.zip")
    assert latest_checkpoint(out).name == "ppo_64_steps.zip"
    assert len(list((out / "tb").iterdir())) == 1  # the same TensorBoard run continues


# ---------------------------------------------------------------------- CLI
def test_cli_help(capsys):
    with pytest.raises(SystemExit) as err:
        build_parser().parse_args(["train-policy", "--help"])
    assert err.value.code == 0
    text = capsys.readouterr().out
    for flag in ("--front-end", "--timesteps", "--seed", "--out", "--n-envs", "--resume", "--width"):
        assert flag in text


def test_cli_rejects_unknown_front_end(capsys, tmp_path):
    assert main(["train-policy", ENV_ID, "--front-end", "nope", "--out", str(tmp_path)]) == 2
    assert "valid: oracle" in capsys.readouterr().err


def test_cli_smoke(tmp_path):
    cmd = [sys.executable, "-m", "uno_gym.cli", "train-policy", ENV_ID, "--timesteps", "32", "--seed", "1",
           "--out", str(tmp_path), "--n-envs", "1", "--vec-env", "dummy", "--n-steps", "32", "--batch-size", "32",
           "--n-epochs", "1", "--width", "32", "--height", "32", "--semantic-size", "16", "--no-progress",
           "--bc-steps", "32", "--bc-epochs", "1"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["timesteps_done"] == 32 and "train-policy" in manifest["command"]
    assert manifest["config"]["env_kwargs"] == {"width": 32, "height": 32}
    assert (tmp_path / "policy.zip").is_file()


def test_behavior_cloning_imitates_the_autopilot():
    """After cloning, the policy's deterministic actions are closer to the autopilot's than before."""
    from stable_baselines3 import PPO

    from uno_gym.agents.features import SemanticStateExtractor
    from uno_gym.agents.pretrain import behavior_clone, collect_demonstrations
    from uno_gym.agents.train import make_env_fn

    cfg = config_for(ENV_ID, seed=1, **TINY)
    env = make_env_fn(cfg, "oracle", 0)()
    obs, actions = collect_demonstrations(env, 96, noise=0.2, seed=1, progress=False)
    model = PPO("MultiInputPolicy", env, n_steps=32, batch_size=32, seed=1, device="cpu",
                policy_kwargs={"features_extractor_class": SemanticStateExtractor,
                               "features_extractor_kwargs": {"cnn_dim": 32, "state_dim": 8}, "net_arch": [32]})

    def error() -> float:
        pred, _ = model.predict(obs, deterministic=True)
        return float(np.mean((pred - actions) ** 2))

    before = error()
    stats = behavior_clone(model, obs, actions, epochs=30, batch_size=32, seed=1, progress=False)
    assert error() < 0.5 * before
    assert stats["bc_loss_last"] < stats["bc_loss_first"]
    env.close()
