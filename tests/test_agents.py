"""Agents: feature extractor, perception-noise augmentation, config merging, PPO training/resume/reload, CLI."""

from __future__ import annotations

import json
import re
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
from uno_gym import catalog
from uno_gym.agents.policy.augment import PerceptionNoise, augment_semantic
from uno_gym.agents.policy.config import ENV_DEFAULTS, PolicyConfig, config_for, merged
from uno_gym.agents.policy.features import SemanticStateExtractor
from uno_gym.agents.policy.ppo import FogChoice, latest_checkpoint, load_policy, train_policy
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


@pytest.mark.slow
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


@pytest.mark.slow
def test_training_is_deterministic_under_seed(trained, tmp_path):
    _, path = trained
    other = train_policy(config_for(ENV_ID, timesteps=32, seed=5, **TINY), tmp_path, progress=False)
    a, b = load_policy(path).policy.state_dict(), load_policy(other).policy.state_dict()
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k])


@pytest.mark.slow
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


@pytest.mark.slow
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
        build_parser().parse_args(["policy", "train", "--help"])
    assert err.value.code == 0
    text = capsys.readouterr().out
    for flag in ("--front-end", "--timesteps", "--seed", "--out", "--n-envs", "--resume", "--frame-width"):
        assert flag in text


def test_cli_rejects_unknown_front_end(capsys, tmp_path):
    assert main(["policy", "train", ENV_ID, "--front-end", "nope", "--out", str(tmp_path)]) == 2
    assert "valid: oracle" in capsys.readouterr().err


@pytest.mark.slow
def test_cli_smoke(tmp_path):
    cmd = [sys.executable, "-m", "uno_gym.cli", "policy", "train", ENV_ID, "--timesteps", "32", "--seed", "1",
           "--out", str(tmp_path), "--n-envs", "1", "--vec-env", "dummy", "--n-steps", "32", "--batch-size", "32",
           "--n-epochs", "1", "--frame-width", "32", "--frame-height", "32", "--semantic-size", "16", "--no-progress",
           "--bc-steps", "32", "--bc-epochs", "1"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["timesteps_done"] == 32 and "policy train" in manifest["command"]
    assert manifest["config"]["env_kwargs"] == {"width": 32, "height": 32}
    assert (tmp_path / "policy.zip").is_file()


@pytest.mark.slow
def test_behavior_cloning_imitates_the_autopilot():
    """After cloning, the policy's deterministic actions are closer to the autopilot's than before."""
    from stable_baselines3 import PPO

    from uno_gym.agents.policy.bc import behavior_clone, collect_demonstrations
    from uno_gym.agents.policy.features import SemanticStateExtractor
    from uno_gym.agents.policy.ppo import make_env_fn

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


# ---------------------------------------------------------------------- hardening
def test_subprocess_workers_use_one_torch_thread(monkeypatch):
    """SubprocVecEnv workers get factories that set torch to one thread before building the env."""
    import stable_baselines3.common.vec_env as vec_env_mod

    from uno_gym.agents.policy.ppo import _make_vec_env

    captured = []

    class FakeSubproc:
        def __init__(self, fns):
            captured.extend(fns)

    monkeypatch.setattr(vec_env_mod, "SubprocVecEnv", FakeSubproc)
    cfg = config_for(ENV_ID, **{**TINY, "n_envs": 2, "vec_env": "subproc"})
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        _make_vec_env(cfg, "oracle")  # builds one env here to check the settings; that one keeps the threads
        assert len(captured) == 2 and torch.get_num_threads() == 2
        env = captured[1]()  # what worker 1 runs first
        assert torch.get_num_threads() == 1
        env.close()
        torch.set_num_threads(2)
        in_process = config_for(ENV_ID, **TINY)  # DummyVecEnv: the training process keeps its threads
        _make_vec_env(in_process, "oracle").close()
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(threads)


@pytest.mark.slow
def test_crash_after_behaviour_cloning_resumes_from_it(tmp_path, monkeypatch):
    """A crash before the first PPO checkpoint keeps the warm start: the rerun loads bc_policy.zip, no cloning."""
    import stable_baselines3

    import uno_gym.agents.policy.bc as pretrain_mod

    cfg = config_for(ENV_ID, timesteps=32, seed=2, **TINY)
    real_learn = stable_baselines3.PPO.learn

    def crash(self, *args, **kwargs):
        raise RuntimeError("killed during the first rollout")

    monkeypatch.setattr(stable_baselines3.PPO, "learn", crash)
    with pytest.raises(RuntimeError, match="killed"):
        train_policy(cfg, tmp_path, progress=False)
    ckpts = tmp_path / "checkpoints"
    assert sorted(p.name for p in ckpts.iterdir()) == ["bc_policy.json", "bc_policy.zip"]
    bc_weights = load_policy(ckpts / "bc_policy.zip").policy.state_dict()

    monkeypatch.setattr(stable_baselines3.PPO, "learn", real_learn)

    def no_cloning(*args, **kwargs):
        raise AssertionError("behaviour cloning ran again")

    monkeypatch.setattr(pretrain_mod, "collect_demonstrations", no_cloning)
    monkeypatch.setattr(pretrain_mod, "behavior_clone", no_cloning)
    seen = {}
    real_learn_spy = stable_baselines3.PPO.learn

    def spy(self, *args, **kwargs):  # PPO starts from exactly the cloned weights
        seen["start"] = {k: v.clone() for k, v in self.policy.state_dict().items()}
        return real_learn_spy(self, *args, **kwargs)

    monkeypatch.setattr(stable_baselines3.PPO, "learn", spy)
    train_policy(cfg, tmp_path, progress=False)
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["resumed_from"].endswith("bc_policy.zip") and manifest["timesteps_done"] == 32
    assert manifest["behaviour_cloning"]["bc_samples"] == 48  # the first run's statistics are kept
    for k, v in bc_weights.items():
        torch.testing.assert_close(seen["start"][k], v)
    assert latest_checkpoint(tmp_path).name == "ppo_32_steps.zip"


def _list_demonstrations(env, steps, noise, seed):
    """The former list-based collector, kept here as the reference for the preallocated one."""
    rng = np.random.default_rng(seed)
    obs_buf, actions = {}, []
    obs, _ = env.reset(seed=seed)
    for _ in range(steps):
        clean = np.asarray(env.unwrapped.autopilot(), np.float32)
        for k, v in obs.items():
            obs_buf.setdefault(k, []).append(v)
        actions.append(clean)
        executed = np.clip(clean + rng.normal(0.0, noise, clean.shape), -1, 1).astype(np.float32)
        obs, _, term, trunc, _ = env.step(executed)
        if term or trunc:
            obs, _ = env.reset(seed=int(rng.integers(2**31)))
    return {k: np.stack(v) for k, v in obs_buf.items()}, np.stack(actions)


def test_demonstrations_are_preallocated_and_unchanged():
    from uno_gym.agents.policy.bc import collect_demonstrations
    from uno_gym.agents.policy.ppo import make_env_fn

    cfg = config_for(ENV_ID, seed=3, **{**TINY, "env_kwargs": {"width": 32, "height": 32, "max_episode_steps": 20}})
    env = make_env_fn(cfg, "oracle", 0)()
    obs, actions = collect_demonstrations(env, 45, noise=0.3, seed=4, progress=False)  # spans episode resets
    ref_obs, ref_actions = _list_demonstrations(make_env_fn(cfg, "oracle", 0)(), 45, 0.3, 4)
    space = env.observation_space
    assert set(obs) == set(space.spaces) == set(ref_obs)
    for k in obs:
        assert obs[k].shape == (45, *space[k].shape) and obs[k].dtype == space[k].dtype == ref_obs[k].dtype
        assert obs[k].flags.c_contiguous
        np.testing.assert_array_equal(obs[k], ref_obs[k])
    assert actions.shape == (45, 2) and actions.dtype == np.float32
    np.testing.assert_array_equal(actions, ref_actions)
    with pytest.raises(ValueError, match="steps must be a positive integer"):
        collect_demonstrations(env, 0, noise=0.3, seed=0, progress=False)
    with pytest.raises(ValueError, match="noise must be"):
        collect_demonstrations(env, 5, noise=-1.0, seed=0, progress=False)
    env.close()


@pytest.mark.parametrize("override, message", [
    ({"timesteps": -5}, "timesteps must be a positive integer"),
    ({"n_envs": 0}, "n_envs must be a positive integer"),
    ({"batch_size": 1.5}, "batch_size must be a positive integer"),
    ({"bc_steps": -1}, "bc_steps must be a non-negative integer"),
    ({"learning_rate": -1e-3}, "learning_rate must be > 0"),
    ({"learning_rate": float("nan")}, "learning_rate must be a finite number"),
    ({"gamma": 1.5}, r"gamma must lie in \[0, 1\]"),
    ({"augment_strength": -0.1}, "augment_strength must be >= 0"),
    ({"vec_env": "ray"}, "vec_env must be one of auto, dummy, subproc"),
    ({"train_fogs": (0.0, 150.0)}, r"train_fogs must lie in 0\.\.100"),
    ({"train_fogs": ()}, "train_fogs must not be empty"),
    ({"net_arch": (32, 0)}, "net_arch must be"),
    ({"device": "gpu"}, "unknown device 'gpu'; valid: 'cpu', 'cuda'"),
    ({"env_id": "uno_gym/Fly-v0"}, "unknown environment id 'uno_gym/Fly-v0'; registered uno-gym ids: .*Drive-v0"),
])
def test_train_policy_rejects_bad_settings(override, message, tmp_path):
    cfg = config_for(ENV_ID, **TINY)
    cfg = merged(cfg, override)
    with pytest.raises(ValueError, match=message):
        train_policy(cfg, tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()  # refused before any work


def test_train_policy_rejects_bad_front_end_and_out(tmp_path):
    cfg = config_for(ENV_ID, **TINY)
    with pytest.raises(ValueError, match="unknown front-end 'unoo'; valid: oracle, rgb"):
        train_policy(cfg, tmp_path, front_end="unoo", progress=False)
    (tmp_path / "file").write_text("x")
    with pytest.raises(ValueError, match="is a file; pass a directory"):
        train_policy(cfg, tmp_path / "file", progress=False)
    with pytest.raises(ValueError, match="trained on 64x64 frames but the environment renders 32x32"):
        train_policy(cfg, tmp_path / "sized", front_end="uno", progress=False)  # shipped perception is 64x64


@pytest.mark.parametrize("argv, message", [
    (["--timesteps", "-5"], "timesteps must be a positive integer"),
    (["--front-end", "bogus"], "unknown front-end 'bogus'; valid: oracle"),
    (["--n-envs", "0"], "n_envs must be a positive integer"),
    (["--learning-rate", "-1"], "learning_rate must be > 0"),
    (["--semantic-size", "64"], r"size must lie within 1\.\.32 x 1\.\.32"),
    (["--out", "{file}"], "is a file"),
    (["--frame-width", "-3"], "width"),
])
def test_cli_bad_arguments_exit_2(argv, message, capsys, tmp_path):
    (tmp_path / "file").write_text("x")
    argv = [a.replace("{file}", str(tmp_path / "file")) for a in argv]
    base = ["policy", "train", ENV_ID, "--out", str(tmp_path / "run"), "--frame-width", "32", "--frame-height", "32",
            "--vec-env", "dummy", "--no-progress"]
    assert main(base + argv) == 2
    err = capsys.readouterr().err
    assert "uno-gym policy train: error:" in err and re.search(message, err), err


@pytest.mark.slow
def test_policy_sha256_is_recorded_and_checked(trained, tmp_path):
    from uno_gym.perception.weights import sha256_file

    _, path = trained
    manifest = json.loads((path.parent / "manifest.json").read_text())
    assert manifest["sha256"] == {"policy.zip": sha256_file(path)}
    run = tmp_path / "run"
    shutil.copytree(path.parent, run)
    load_policy(run)  # matches
    data = bytearray((run / "policy.zip").read_bytes())
    data[-10] ^= 0xFF  # flip one byte
    (run / "policy.zip").write_bytes(bytes(data))
    with pytest.raises(ValueError, match=r"sha256 mismatch for .*run/policy\.zip"):
        load_policy(run)
    (tmp_path / "loose.zip").write_bytes(b"not a zip")  # no manifest beside it: opened, and refused as damaged
    with pytest.raises(ValueError, match=r"cannot load policy file .*loose\.zip"):
        load_policy(tmp_path / "loose.zip")
    with pytest.raises(ValueError, match="no policy at .*missing"):
        load_policy(tmp_path / "missing")


@pytest.mark.parametrize("env", ["drive", "navigate"])
def test_shipped_policies_are_verified(env, tmp_path, monkeypatch):
    import uno_gym.agents.policy.load as policy_mod
    from uno_gym.perception.weights import sha256_file

    shipped = policy_mod.SHIPPED_POLICIES / env
    manifest = json.loads((shipped / "manifest.json").read_text())
    assert manifest["sha256"] == {"policy.zip": sha256_file(shipped / "policy.zip")}
    fake = tmp_path / "weights"
    shutil.copytree(shipped.parent, fake)
    monkeypatch.setattr(policy_mod, "SHIPPED_POLICIES", fake.resolve())
    (fake / env / "policy.zip").write_bytes(b"swapped")
    with pytest.raises(ValueError, match=rf"sha256 mismatch for .*{env}/policy\.zip"):
        load_policy(fake / env)
    manifest.pop("sha256")
    (fake / env / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match="has no 'sha256' records"):
        load_policy(fake / env / "policy.zip")


@pytest.mark.parametrize("env_id", ["uno_gym/Drive-v0", "uno_gym/Navigate-v0"])
def test_shipped_policy_fits_the_wrapped_environment(env_id):
    """A shipped policy must take the observation ``PerceptionObservation`` gives today (a stale policy
    trained before the state changed would fail the study deep inside SB3)."""

    model = load_policy(catalog.env_entry(env_id).policy_file.parent)
    env = PerceptionObservation(gym.make(env_id, render_rgbd=False), "oracle")
    for key in ("semantic", "state"):
        assert model.observation_space[key].shape == env.observation_space[key].shape, key
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(np.asarray(action, np.float32))
    env.close()


@pytest.mark.slow
def test_damaged_checkpoint_is_a_clear_error(trained, tmp_path):
    _, path = trained
    run = tmp_path / "run"
    shutil.copytree(path.parent, run)
    (run / "checkpoints" / "ppo_32_steps.zip").write_bytes(b"truncated")
    with pytest.raises(ValueError, match=r"cannot resume from checkpoint .*ppo_32_steps\.zip.*--no-resume"):
        train_policy(config_for(ENV_ID, timesteps=64, seed=5, **TINY), run, progress=False)
