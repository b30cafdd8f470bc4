"""The plugin contract: ``uno_gym.FrontEnd``, ``uno_gym.check_front_end``, factory kwargs, entry points on first use."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from conftest import ENV

import uno_gym
from uno_gym import catalog, plugins
from uno_gym.plugins import load_plugins

ROOT = Path(__file__).resolve().parent.parent


class Uniform:
    """A well-behaved plugin: uniform probabilities, one deviation ratio."""

    def __init__(self, env_family, num_classes=6, scale=1.0, name="uniform"):
        self.env_family, self.num_classes, self.scale, self.name = env_family, num_classes, scale, name
        self.max_depth, self.frame_size, self.calls = None, None, 0

    def predict(self, rgb, depth):
        self.calls += 1
        rgb = np.asarray(rgb)
        b, (h, w) = (1 if rgb.ndim == 3 else rgb.shape[0]), rgb.shape[-3:-1]
        probs = np.full((b, self.num_classes, h, w), 1.0 / self.num_classes, np.float32)
        return probs, {"trust": np.full(b, 0.5 * self.scale, np.float32)}


class Broken:
    """Everything a plugin can get wrong at once."""

    num_classes = 5
    max_depth = -3.0
    frame_size = (10, 10)

    def predict(self, rgb, depth):
        probs = np.full((1, 5, 8, 8), 0.5, np.float64)
        probs[0, 0, 0, 0] = np.nan
        return probs, {"rgb": np.array([1.7, np.inf]), 3: 0.5}


@pytest.fixture(autouse=True)
def scope():
    """Every registration a test makes is undone afterwards."""
    with uno_gym.registry_scope():
        yield


@pytest.fixture
def env():
    e = gym.make(ENV, width=32, height=32)
    yield e
    e.close()


def test_check_front_end_lists_every_violation(env):
    with pytest.raises(ValueError) as err:
        uno_gym.check_front_end(Broken(), env)
    msg = str(err.value)
    print(msg)
    for part in ("front-end 'Broken' breaks the uno_gym.FrontEnd contract", "missing attribute name",
                 "max_depth must be None or a positive number", "its num_classes is 5 but the environment has 6 classes",
                 "it was trained on 10x10 frames but the environment renders 32x32",
                 "probs must be a float32 NumPy array (B,C,H,W), got ndarray float64 (1, 5, 8, 8)",
                 "probs have shape (1, 5, 8, 8), expected (1, C, 32, 32)", "probs contain NaN or inf (1 values)",
                 "deltas key 3 is not a str", "deltas['rgb'] has shape (2,), expected (1,)",
                 "deltas['rgb'] contains NaN or inf"):
        assert part in msg, part
    assert "(10 problems)" in msg and msg.count("\n  - ") == 10


class NaNOutputs(Uniform):
    def predict(self, rgb, depth):
        probs, deltas = super().predict(rgb, depth)
        probs[..., 0, 0] = np.nan
        return probs.astype(np.float64), deltas


class OneFrameOnly(Uniform):
    def predict(self, rgb, depth):
        probs, deltas = super().predict(rgb, depth)
        return probs[:1], {k: v[:1] for k, v in deltas.items()}


def test_check_front_end_calls_predict_on_a_batch_too(env):
    with pytest.raises(ValueError, match=r"expected \(3, C, 32, 32\) for 3 frame\(s\) \(batch of three\)"):
        uno_gym.check_front_end(OneFrameOnly("Navigate"), env)


def test_check_front_end_accepts_a_good_plugin_and_the_shipped_front_ends(env):
    uno_gym.check_front_end(Uniform("Navigate"), env)
    wide = gym.make(ENV)  # the shipped front-ends' frame size
    try:
        from uno_gym.perception import load_front_end

        uno_gym.check_front_end(load_front_end("uno++", env=ENV), wide)
        with pytest.raises(ValueError, match=r"trained on 64x64 frames but the environment renders 32x32"):
            uno_gym.check_front_end(load_front_end("rgb", env=ENV), env)
    finally:
        wide.close()
    with pytest.raises(ValueError, match="missing method predict"):
        uno_gym.check_front_end(object(), env)
    assert isinstance(Uniform("Navigate"), uno_gym.FrontEnd) and not isinstance(Broken(), uno_gym.FrontEnd)


def test_kwargs_reach_the_factory():
    with uno_gym.registry_scope():
        uno_gym.register_front_end("uniform_kw", Uniform, inputs=("rgb",), kwargs={"num_classes": 6, "scale": 3.0})
        from uno_gym.perception import load_front_end

        fe = load_front_end("uniform_kw", env="Navigate")
        assert (fe.env_family, fe.scale, fe.num_classes, fe.name) == ("Navigate", 3.0, 6, "uniform_kw")
        assert dict(catalog.front_end("uniform_kw").factory_kwargs) == {"num_classes": 6, "scale": 3.0}
        with pytest.raises(ValueError, match=r"deltas\['trust'\] must lie in \[0, 1\], got 1.5..1.5"):
            fe.predict(np.zeros((8, 8, 3), np.uint8), np.ones((8, 8, 1), np.float32))  # 0.5 * scale 3: checked
    with pytest.raises(ValueError, match="kwargs must be a mapping with str keys"):
        uno_gym.register_front_end("uniform_kw", Uniform, kwargs=[("scale", 2.0)])
    assert "uniform_kw" not in catalog.front_ends()


def test_a_registered_front_end_is_checked_on_first_use_once_per_process(env):
    from uno_gym.wrappers import PerceptionObservation

    uno_gym.register_front_end("broken_plugin", NaNOutputs)
    wrapped = PerceptionObservation(gym.make(ENV, width=32, height=32), "broken_plugin", (16, 16))
    with pytest.raises(ValueError, match=r"(?s)'broken_plugin' breaks the uno_gym.FrontEnd contract \(2 problems\)"
                                         r".*float32.*NaN"):
        wrapped.reset(seed=0)
    made = []

    def factory(family):
        made.append(Uniform(family))
        return made[-1]

    uno_gym.register_front_end("uniform_once", factory)
    first = PerceptionObservation(env, "uniform_once", (16, 16))
    first.reset(seed=0)
    assert "uniform_once" in plugins._CHECKED
    second = PerceptionObservation(gym.make(ENV, width=32, height=32), "uniform_once", (16, 16))
    made[-1].scale = 4.0  # out of [0, 1] now: not checked again in this process
    _, info = second.reset(seed=0)
    assert info["deviation"] == {"trust": 2.0}
    uno_gym.register_front_end("uniform_once", factory)  # re-registered: checked again on first use
    assert "uniform_once" not in plugins._CHECKED


def test_torch_fusion_example_preprocesses_each_frame_once(monkeypatch, env):
    monkeypatch.setattr(plugins, "_LOADED", [])
    load_plugins(str(ROOT / "examples" / "torch_fusion.py"))
    import torch

    from uno_gym.perception import load_front_end

    example = sys.modules["uno_gym_plugin_torch_fusion"]
    fe = load_front_end("torch_fusion", env=ENV)
    wide = gym.make(ENV)
    uno_gym.check_front_end(fe, wide)
    obs, _ = wide.reset(seed=4, options={"condition": "blackout"})
    wide.close()
    calls = []
    real = example.to_tensors
    monkeypatch.setattr(example, "to_tensors", lambda *a: calls.append(1) or real(*a))
    probs, deltas = fe.predict(obs["rgb"], obs["depth"])
    assert len(calls) == 1 and probs.shape == (1, 6, 64, 64)
    assert set(deltas) == {"rgb_confidence", "depth_confidence"}
    experts = [torch.from_numpy(load_front_end(m, env=ENV).predict(obs["rgb"], obs["depth"])[0])
               for m in ("rgb", "depth")]  # the NumPy path: each expert preprocesses the frame itself
    ref, _ = example.ConfidenceWeightedProduct()(experts)
    np.testing.assert_allclose(probs, ref.numpy(), atol=1e-5)


ENTRY_POINT_PLUGIN = '''
import uno_gym

CALLS = []


def register():
    CALLS.append(1)
    uno_gym.register_degradation("ep_smudge", lambda image, severity, rng: image, modality="rgb")
    uno_gym.register_front_end("ep_uniform", "ep_uno_plugin:Uniform", kwargs={"num_classes": 6})


class Uniform:
    def __init__(self, family, num_classes):
        self.num_classes = num_classes

    def predict(self, rgb, depth):
        raise NotImplementedError
'''

ENTRY_POINT_CHECK = '''
import sys
import uno_gym
assert "ep_uno_plugin" not in sys.modules, "loaded at import"
from uno_gym import plugins
assert plugins.loaded_modules() == ()
from uno_gym import catalog
assert "ep_uniform" in catalog.front_ends(), catalog.front_ends()
assert plugins.loaded_modules() == ("ep_uno_plugin:register",), plugins.loaded_modules()
assert plugins.recorded_refs(plugins.loaded_modules()) == ["ep_uno_plugin:register"]
plugins.load_plugins(list(plugins.loaded_modules()))  # as a study worker does: registered once
assert sys.modules["ep_uno_plugin"].CALLS == [1]
print("ok")
'''

DEGRADATION_CHECK = '''
import sys
import uno_gym
from uno_gym import conditions
assert "ep_uno_plugin" not in sys.modules
assert conditions.resolve("ep_smudge").modality == "rgb"
print("ok")
'''


def test_entry_points_load_on_first_use_not_at_import(tmp_path):
    (tmp_path / "ep_uno_plugin.py").write_text(ENTRY_POINT_PLUGIN)
    dist = tmp_path / "ep_uno_plugin-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: ep-uno-plugin\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[uno_gym.plugins]\nep = ep_uno_plugin:register\n")
    env = {"PYTHONPATH": str(tmp_path), "PATH": "/usr/bin:/bin", "MUJOCO_GL": "egl", "LP_NUM_THREADS": "0"}
    for script in (ENTRY_POINT_CHECK, DEGRADATION_CHECK):
        res = subprocess.run([sys.executable, "-c", textwrap.dedent(script)], capture_output=True, text=True,
                             cwd=tmp_path, env=env, timeout=120)
        assert res.returncode == 0 and res.stdout.strip() == "ok", res.stderr[-2000:]
