"""Plugins: a front-end and a degradation registered by a user work everywhere a built-in does, with no other edit."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from conftest import ENV

import uno_gym
from uno_gym import catalog, conditions, degrade
from uno_gym.agents.engine.plan import reuse_map
from uno_gym.plugins import CheckedFrontEnd, load_plugins

ROOT = Path(__file__).resolve().parent.parent

PLUGIN_SOURCE = '''
"""Test plugin: a depth-only 'fusion' (near pixels are obstacles) and a 'smear' RGB degradation."""
import numpy as np
import uno_gym
from uno_gym import catalog
from gymnasium.envs.registration import load_env_creator


class NearIsObstacle:
    def __init__(self, env_family):
        cls = load_env_creator(catalog.env_entry(env_family).entry_point)
        self.num_classes = len(cls.class_names)
        self.obstacle = self.num_classes - 2

    def predict(self, rgb, depth):
        d = np.asarray(depth, np.float32)
        d = d[None] if d.ndim == 3 else d
        logits = np.zeros((d.shape[0], self.num_classes, d.shape[1], d.shape[2]), np.float32)
        logits[:, 1] = 1.0                                   # floor-ish everywhere ...
        logits[:, self.obstacle] = 3.0 * (d[..., 0] < 2.0)   # ... unless something is near
        p = np.exp(logits - logits.max(1, keepdims=True))
        return (p / p.sum(1, keepdims=True)).astype(np.float32), {}


def smear(image, severity, rng):
    k = 1 + 2 * severity
    out = image.astype(np.float32)
    for _ in range(k):
        out = 0.5 * out + 0.5 * np.roll(out, 1, axis=1)
    return out.astype(np.uint8)


uno_gym.register_front_end("near_obstacle", NearIsObstacle, inputs=("depth",))
uno_gym.register_degradation("smear", smear, modality="rgb")
'''


@pytest.fixture(autouse=True)
def scope():
    """Every registration a test makes is undone afterwards (and the plugin record forgotten)."""
    with uno_gym.registry_scope():
        yield


@pytest.fixture
def plugin_file(tmp_path, monkeypatch):
    """The test plugin as a file, loaded like ``--plugins PATH``, the only plugin of the record (undone by ``scope``)."""
    from uno_gym import plugins

    monkeypatch.setattr(plugins, "_LOADED", [])
    path = tmp_path / "my_plugin.py"
    path.write_text(PLUGIN_SOURCE)
    load_plugins(str(path))
    return path


# ---------------------------------------------------------------------- registration and the catalogue
def test_registered_names_join_the_catalogue_and_the_conditions(plugin_file):
    assert "near_obstacle" in catalog.front_ends() and "near_obstacle" in catalog.all_study_front_ends()
    assert catalog.front_end("near_obstacle").inputs == ("depth",)
    assert "near_obstacle" not in catalog.study_front_ends()  # the default study stays the paper's
    c = conditions.resolve("smear")
    assert (c.name, c.modality, c.corruption, c.in_distribution) == ("smear", "rgb", "smear", False)
    assert "smear" in degrade.names("rgb") and conditions.is_out_of_distribution("smear")


def test_reuse_is_derived_from_inputs_and_modality(plugin_file):
    reuse = reuse_map(("fog_0", "smear", "depth_shot_noise"), ("near_obstacle", "rgb", "uno"))
    # depth-only plugin: an RGB degradation leaves its input unchanged; rgb expert: a depth one does
    assert reuse == {("smear", "near_obstacle"): "fog_0", ("depth_shot_noise", "rgb"): "fog_0"}


def test_degradation_works_in_make_reset_and_schedules(plugin_file):
    env = gym.make(ENV, width=32, height=32, condition="smear")
    obs, info = env.reset(seed=3)
    clean = gym.make(ENV, width=32, height=32)
    obs0, _ = clean.reset(seed=3)
    assert info["condition"] == "smear" and not np.array_equal(obs["rgb"], obs0["rgb"])
    np.testing.assert_array_equal(obs["depth"], obs0["depth"])  # RGB only
    _, info = clean.reset(seed=3, options={"condition": "smear"})
    assert info["condition"] == "smear"
    sched = gym.make(ENV, width=32, height=32, schedule=[(0, "fog_0"), (2, "smear")])
    sched.reset(seed=3)
    labels = [sched.step(np.zeros(2, np.float32))[4]["condition"] for _ in range(3)]
    assert labels == ["fog_0", "smear", "smear"]


def test_front_end_works_in_the_wrapper_and_the_loader(plugin_file):
    from uno_gym.perception import load_front_end
    from uno_gym.wrappers import PerceptionObservation

    fe = load_front_end("near_obstacle", env=ENV)
    assert isinstance(fe, CheckedFrontEnd) and fe.num_classes == 6
    env = PerceptionObservation(gym.make(ENV, width=32, height=32), "near_obstacle", (16, 16))
    obs, _ = env.reset(seed=0)
    assert obs["semantic"].shape == (6, 16, 16) and env.observation_space.contains(obs)
    np.testing.assert_allclose(obs["semantic"].sum(0), 1.0, atol=1e-5)


# ---------------------------------------------------------------------- bad plugins
@pytest.mark.parametrize("name", ["uno++", "oracle", "rgb"])
def test_front_end_name_clashing_with_a_builtin_is_refused(name):
    with pytest.raises(ValueError, match="clashes with a built-in"):
        uno_gym.register_front_end(name, lambda family: None)


@pytest.mark.parametrize("inputs", [(), ("lidar",), ("rgb", "rgb"), "rgb"])
def test_inputs_outside_the_modalities_are_refused(inputs):
    with pytest.raises(ValueError, match="inputs must be"):
        uno_gym.register_front_end("odd", lambda family: None, inputs=inputs)
    assert "odd" not in catalog.front_ends()


@pytest.mark.parametrize("name", ["snow", "fog_30", "depth_shot_noise", "rgb_camera_failing", "gaussian_noise", "uno"])
def test_degradation_name_clashing_with_a_builtin_is_refused(name):
    with pytest.raises(ValueError, match="clashes"):
        uno_gym.register_degradation(name, lambda im, s, rng: im, modality="rgb")


def test_degradation_with_a_bad_modality_is_refused():
    with pytest.raises(ValueError, match="modality must be one of"):
        uno_gym.register_degradation("thermal", lambda im, s, rng: im, modality="thermal")


@pytest.mark.parametrize("bad, match", [
    (lambda im, s, rng: im.astype(np.float32), "dtype and shape"),
    (lambda im, s, rng: im[:-1], "dtype and shape"),
])
def test_degradation_changing_dtype_or_shape_fails_clearly(bad, match):
    uno_gym.register_degradation("broken_deg", bad, modality="rgb")
    with pytest.raises(ValueError, match=match):
        degrade.apply("broken_deg", np.zeros((8, 8, 3), np.uint8), 3, np.random.default_rng(0))


class _Bad:
    num_classes = 3

    def __init__(self, probs):
        self.probs = probs

    def predict(self, rgb, depth):
        return self.probs, {}


@pytest.mark.parametrize("probs, match", [
    (np.full((1, 3, 8, 8), 1 / 3, np.float64), "float32"),
    (np.full((1, 3, 4, 4), 1 / 3, np.float32), "expected"),
    (np.full((1, 3, 8, 8), 0.5, np.float32), "not a distribution"),
    (np.full((1, 3, 8, 8), np.nan, np.float32), "NaN"),
    (np.full((1, 2, 8, 8), 0.5, np.float32), "num_classes"),
])
def test_front_end_outputs_are_checked_on_first_use(probs, match):
    fe = CheckedFrontEnd("bad", _Bad(probs))
    with pytest.raises(ValueError, match=match):
        fe.predict(np.zeros((8, 8, 3), np.uint8), np.ones((8, 8, 1), np.float32))


def test_factory_by_module_path_string(plugin_file):
    uno_gym.register_front_end("by_string", "uno_gym_plugin_my_plugin:NearIsObstacle", inputs=("depth",))
    from uno_gym.perception import load_front_end

    probs, _ = load_front_end("by_string", env="Navigate").predict(np.zeros((8, 8, 3), np.uint8),
                                                                  np.ones((8, 8, 1), np.float32))
    assert probs.shape == (1, 6, 8, 8)


def test_a_missing_plugin_module_is_a_clear_cli_error():
    res = subprocess.run([sys.executable, "-m", "uno_gym.cli", "evaluate", "uno_gym/Drive-v0", "--plugins",
                          "no_such_plugin_module"], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 2 and "cannot import plugin module 'no_such_plugin_module'" in res.stderr


# ---------------------------------------------------------------------- end to end, no other edit
@pytest.mark.slow
def test_plugins_run_through_the_study_report_and_perception_eval(plugin_file, tiny_study, tiny_policy, tmp_path):
    from uno_gym.agents.engine.run import EvalConfig, run_study
    from uno_gym.agents.report.report import build_report
    from uno_gym.perception.evaluate import evaluate_perception, table_rows

    root, _, _ = tiny_study
    cfg = EvalConfig(env_id=ENV, episodes=2, conditions=("fog_0", "smear"), front_ends=("oracle", "near_obstacle", "uno"),
                     workers=2, semantic_size=16, env_kwargs={"width": 32, "height": 32, "max_episode_steps": 30},
                     weights=str(root / "weights"), video=False)
    results = run_study(cfg, tmp_path / "study", tiny_policy, progress=False)  # two workers: they load the plugin
    assert results["plugins"] == [str(plugin_file.resolve())]
    assert results["pairs"]["smear|near_obstacle"]["reused_from"] == "fog_0"  # depth-only under an RGB degradation
    assert results["pairs"]["smear|uno"]["reused_from"] is None
    report = build_report(results, a="near_obstacle", n_boot=200)
    assert {r["front_end"] for r in report["rows"]} == {"oracle", "near_obstacle", "uno"}
    assert any(c["b"] == "uno" for c in report["comparisons"])
    assert "near_obstacle" in (tmp_path / "study" / "results.md").read_text()

    perception = evaluate_perception(root / "weights", root / "data", tmp_path / "eval", ("fog_0", "smear"),
                                     progress=False, figures=False)
    assert set(perception["miou"]["smear"]) >= {"near_obstacle", "uno++"}
    assert perception["plugins"] == ["near_obstacle"]
    assert [r[0] for r in table_rows(perception)["comparison"]][-2:] == ["near_obstacle", "privileged-switch"]


@pytest.mark.slow
def test_shipped_examples_run_end_to_end_through_the_cli(tmp_path):
    """README's plugin commands: the example fusion and the example degradation in one tiny Drive study."""
    out = tmp_path / "study"
    res = subprocess.run(
        [sys.executable, "-m", "uno_gym.cli", "evaluate", "uno_gym/Drive-v0", "--plugins",
         "examples/max_confidence_fusion.py,examples/rain_streaks.py", "--front-ends", "maxconf,uno++",
         "--conditions", "fog_0,rain", "--seeds", "1000", "--workers", "2", "--no-video", "--out", str(out)],
        capture_output=True, text=True, cwd=ROOT, timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    results = json.loads((out / "results.json").read_text())
    assert set(results["pairs"]) == {"fog_0|maxconf", "fog_0|uno++", "rain|maxconf", "rain|uno++"}
    assert all(p["reused_from"] is None for p in results["pairs"].values())
    assert set(results["pairs"]["rain|maxconf"]["mean_deviation"]) == {"rgb_share"}
    assert results["plugins"] == ["examples/max_confidence_fusion.py", "examples/rain_streaks.py"]  # portable
    res = subprocess.run([sys.executable, "-m", "uno_gym.cli", "study", "report", str(out)], capture_output=True, text=True,
                         cwd=ROOT, timeout=300)
    assert res.returncode == 0 and "maxconf" in (out / "results.md").read_text()
    shown = tmp_path / "shown" / "Drive-v0_rain_s3.png"
    res = subprocess.run([sys.executable, "-m", "uno_gym.cli", "inspect", "show", "uno_gym/Drive-v0", "--plugins",
                          "examples/rain_streaks.py", "--condition", "rain", "--out", str(shown.parent)],
                         capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert res.returncode == 0 and shown.stat().st_size > 1000, res.stderr[-2000:]


def test_example_degradation_changes_the_image_and_keeps_its_type():
    load_plugins(str(ROOT / "examples" / "rain_streaks.py"))
    img = np.full((64, 64, 3), 90, np.uint8)
    out = degrade.apply("rain", img, 3, np.random.default_rng(0))
    assert out.dtype == np.uint8 and out.shape == img.shape and (out != img).mean() > 0.05
    stronger = degrade.apply("rain", img, 5, np.random.default_rng(0))
    assert np.abs(stronger.astype(int) - img).mean() > np.abs(out.astype(int) - img).mean()


def test_recorded_plugin_paths_are_relative_to_the_working_directory(tmp_path):
    from uno_gym.plugins import recorded_refs

    inside, outside = tmp_path / "repo" / "examples" / "p.py", tmp_path / "elsewhere" / "q.py"
    refs = recorded_refs([str(inside), str(outside), "mypkg.fusion"], root=tmp_path / "repo")
    assert refs == ["examples/p.py", str(outside), "mypkg.fusion"]


def test_report_reloads_the_plugins_a_study_recorded(tmp_path, monkeypatch):
    from uno_gym.agents.report.report import _load_study_plugins

    (tmp_path / "examples").mkdir()
    (tmp_path / "examples" / "wet.py").write_text(
        "import uno_gym\nuno_gym.register_degradation('wet_lens', lambda img, severity, rng, **kw: img, modality='rgb')\n")
    monkeypatch.chdir(tmp_path)
    results = {"config": {"conditions": ["fog_0", "wet_lens"]}, "plugins": ["examples/wet.py"]}
    with uno_gym.registry_scope():
        _load_study_plugins(results)
        assert conditions.resolve("wet_lens").corruption == "wet_lens"
    with pytest.raises(ValueError, match=r"\['wet_lens'\].*--plugins"):  # the file is gone: say what is missing
        _load_study_plugins({**results, "plugins": ["gone/wet.py"]})
    _load_study_plugins({"config": {"conditions": ["fog_0"]}, "plugins": ["gone/wet.py"]})  # not needed: no error
