"""DAgger: a tiny run end to end, resume without redoing iterations, training conditions only."""

from __future__ import annotations

import hashlib
import json

import gymnasium as gym
import numpy as np
import pytest
import torch

import uno_gym  # noqa: F401
from uno_gym import cli
from uno_gym.agents.policy import dagger
from uno_gym.agents.policy.load import load_policy
from uno_gym.envs import NavigateEnv
from uno_gym.wrappers import PerceptionObservation

ENV = "uno_gym/Navigate-v0"


class TinyFrontEnd:
    """A stand-in learned front-end: class probabilities from a fixed per-pixel mix of RGB and depth."""

    name = "tiny"

    def __init__(self, num_classes: int) -> None:
        self.num_classes = num_classes
        self.w = np.random.default_rng(0).normal(size=(4, num_classes)).astype(np.float32)

    def predict(self, rgb: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        x = np.concatenate([rgb.astype(np.float32) / 255.0, depth / 50.0], axis=-1) @ self.w  # B,H,W,C
        e = np.exp(x - x.max(-1, keepdims=True))
        return np.ascontiguousarray((e / e.sum(-1, keepdims=True)).transpose(0, 3, 1, 2)), {}


def tiny_config(**kw) -> dagger.DaggerConfig:
    base = dict(env_id=ENV, iterations=2, steps_per_iteration=150, front_ends=("oracle", "rgb"), epochs=1,
                batch_size=64, val_episodes=1, semantic_size=16, env_kwargs={"width": 32, "height": 32})
    return dagger.DaggerConfig(**{**base, **kw})


OVERRIDES = {"rgb": TinyFrontEnd(len(NavigateEnv.class_names))}


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    out = tmp_path_factory.mktemp("dagger_straight")
    dagger.train_dagger(tiny_config(), out, progress=False, command=["uno-gym", "policy", "dagger", ENV],
                        front_end_overrides=OVERRIDES)
    return out


@pytest.mark.slow
def test_tiny_run_writes_policy_and_manifest(straight):
    m = json.loads((straight / "manifest.json").read_text())
    assert m["seed"] == 0 and m["command"] == f"uno-gym policy dagger {ENV}" and m["config"]["iterations"] == 2
    assert m["dataset_size"] == 300 and [h["iteration"] for h in m["history"]] == [0, 1]
    assert [h["beta"] for h in m["history"]] == [1.0, 0.5]
    assert m["history"][0]["learner_steps"] == 0  # iteration 0 is pure expert (behaviour cloning)
    assert 0 < m["history"][1]["learner_steps"] < 150  # beta 0.5: a mixture
    assert set(m["validation"]["front_ends"]) == {"oracle", "rgb"} and m["validation"]["seeds"] == [500, 500]
    assert m["policy_sha256"] == hashlib.sha256((straight / "policy.zip").read_bytes()).hexdigest()
    load_policy(straight / "policy.zip")  # the shipped format: loads with the study's loader


@pytest.mark.slow
def test_dataset_holds_training_conditions_only(straight):
    names = set()
    for i in range(2):
        with np.load(straight / "checkpoints" / f"iter_{i:03d}" / "data.npz") as z:
            names |= {str(z["condition_names"][c]) for c in z["condition"]}
            assert (z["iteration"] == i).all() and len(z["actions"]) == 150
            # expert labels: finite, varied (not one constant action), the semantic maps distributions
            assert np.isfinite(z["actions"]).all() and (z["actions"].std(axis=0) > 1e-3).all()
            np.testing.assert_allclose(z["semantic"].astype(np.float32).sum(axis=1), 1.0, atol=2e-2)
    assert names and names <= {"fog_0", "fog_50"}


def test_guard_reads_the_environment_not_the_config():
    class ForceSnow(gym.Wrapper):
        def reset(self, *, seed=None, options=None):
            return self.env.reset(seed=seed, options={"condition": "snow"})

    cfg = tiny_config(front_ends=("oracle",))
    env = PerceptionObservation(ForceSnow(gym.make(ENV, width=32, height=32, render_rgbd=False)), "oracle", (16, 16))
    data = dagger.DaggerDataset(10, env.observation_space["semantic"].shape, env.observation_space["state"].shape[0])
    with pytest.raises(RuntimeError, match="'snow', not a training condition"):
        dagger.collect_iteration(cfg, 0, {"oracle": env}, None, data, progress=False)
    assert data.size == 0


@pytest.mark.slow
def test_resume_skips_finished_iterations(straight, tmp_path, monkeypatch):
    dagger.train_dagger(tiny_config(iterations=1), tmp_path, progress=False, front_end_overrides=OVERRIDES)
    chunk0 = tmp_path / "checkpoints" / "iter_000" / "data.npz"
    stamp = chunk0.stat().st_mtime_ns
    calls = []
    real = dagger.collect_iteration

    def counting(cfg, iteration, *args, **kwargs):
        calls.append(iteration)
        return real(cfg, iteration, *args, **kwargs)

    monkeypatch.setattr(dagger, "collect_iteration", counting)
    dagger.train_dagger(tiny_config(), tmp_path, progress=False, front_end_overrides=OVERRIDES)
    assert calls == [1] and chunk0.stat().st_mtime_ns == stamp
    m = json.loads((tmp_path / "manifest.json").read_text())
    assert m["resumed_from_iteration"] == 1 and m["iterations_this_run"] == 1 and m["dataset_size"] == 300
    # stopping after iteration 0 and resuming gives exactly the uninterrupted run
    with np.load(straight / "checkpoints" / "iter_001" / "data.npz") as a, \
            np.load(tmp_path / "checkpoints" / "iter_001" / "data.npz") as b:
        assert np.array_equal(a["actions"], b["actions"]) and np.array_equal(a["semantic"], b["semantic"])
    pa = load_policy(straight / "policy.zip").policy.state_dict()
    pb = load_policy(tmp_path / "policy.zip").policy.state_dict()
    assert all(torch.equal(pa[k], pb[k]) for k in pa)
    with pytest.raises(ValueError, match="other settings \\(epochs\\)"):
        dagger.train_dagger(tiny_config(epochs=2), tmp_path, progress=False, front_end_overrides=OVERRIDES)


@pytest.mark.parametrize("kw,match", [
    ({"conditions": ("snow",)}, "valid: \\['fog_0', 'fog_50'\\]"),
    ({"conditions": ("fog_0", "fog_100")}, "not a training condition"),
    ({"val_condition": "blackout"}, "not a training condition"),
    ({"val_seed": 990, "val_episodes": 30}, "must avoid the seed blocks .*development_study 1000..99999"),
    ({"front_ends": ("oracle", "segformer")}, "valid: oracle, rgb"),
    ({"val_front_ends": ("uno++",)}, "non-empty subset of the mix; valid: oracle, rgb"),
    ({"steps_per_iteration": 0}, "steps_per_iteration must be positive"),
    ({"beta_decay": 1.5}, "must lie in \\[0, 1\\]"),
    ({"store_dtype": "int8"}, "store_dtype must be one of"),
])
def test_bad_config_is_a_clear_error(kw, match):
    with pytest.raises(ValueError, match=match):
        dagger.train_dagger(tiny_config(**kw), "/nonexistent/never-written", progress=False)


def test_cli_rejects_test_condition(capsys):
    assert cli.main(["policy", "dagger", ENV, "--conditions", "fog_100", "--no-progress"]) == 2
    assert "in distribution only" in capsys.readouterr().err
