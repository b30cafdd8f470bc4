"""The robustness study (``uno-gym evaluate``) end to end at tiny scale, and its fail-fast validation."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import pytest
from conftest import ENV

from uno_gym.agents.engine.run import EvalConfig, run_study, validate
from uno_gym.agents.report.stats import wilson_interval


def test_wilson_interval_known_values():
    lo, hi = wilson_interval(8, 10)
    assert lo == pytest.approx(0.4902, abs=1e-3) and hi == pytest.approx(0.9433, abs=1e-3)
    assert wilson_interval(0, 0) == (0.0, 1.0)
    lo, hi = wilson_interval(0, 30)
    assert lo == 0.0 and 0.10 < hi < 0.12
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


@pytest.mark.slow
def test_tiny_study_writes_every_output(tiny_study, tiny_policy, tmp_path):
    root, _, _ = tiny_study
    cfg = EvalConfig(env_id=ENV, episodes=2, conditions=("fog_0", "rgb_camera_failing"), front_ends=("oracle", "uno++"),
                     workers=2, semantic_size=16, env_kwargs={"width": 32, "height": 32, "max_episode_steps": 40},
                     weights=str(root / "weights"),
                     video=True, video_steps=5)
    results = run_study(cfg, tmp_path, tiny_policy, progress=False)
    assert set(results["pairs"]) == {f"{c}|{f}" for c in cfg.conditions for f in cfg.front_ends}
    keys = {"seed", "success", "collision", "return", "steps", "scene_hash", "reused_from", "deviation"}
    for pair in results["pairs"].values():
        assert pair["n_episodes"] == 2
        assert pair["success_rate"] == sum(e["success"] for e in pair["episodes"]) / 2
        lo, hi = pair["success_ci95"]
        assert lo <= pair["success_rate"] <= hi
        assert [e["seed"] for e in pair["episodes"]] == [cfg.seed, cfg.seed + 1]
        assert all(keys <= set(e) for e in pair["episodes"])
    # every front-end saw the same scenes
    hashes = {fe: [e["scene_hash"] for e in results["pairs"][f"fog_0|{fe}"]["episodes"]] for fe in cfg.front_ends}
    assert hashes["oracle"] == hashes["uno++"] and len(set(hashes["oracle"])) == 2
    # the oracle's input does not depend on the condition: measured once, reported as reused
    reused = results["pairs"]["rgb_camera_failing|oracle"]
    assert reused["reused_from"] == "fog_0" and all(e["reused_from"] == "fog_0" for e in reused["episodes"])
    assert results["pairs"]["rgb_camera_failing|uno++"]["reused_from"] is None
    assert results["run"]["episodes_run"] == 6 and results["run"]["episodes_reused"] == 2
    assert set(results["pairs"]["fog_0|uno++"]["mean_deviation"]) >= {"rgb", "depth", "leak"}
    assert results["pairs"]["fog_0|oracle"]["mean_deviation"] == {}
    assert results["config"]["episodes"] == 2
    assert json.loads((tmp_path / "results.json").read_text())["pairs"].keys() == results["pairs"].keys()
    assert (tmp_path / "episode.gif").stat().st_size > 1000
    with open(tmp_path / "results.csv") as f:  # agents/report/report.py's per-pair table
        rows = list(csv.DictReader(f))
    assert len(rows) == 4 and {"condition", "front_end", "success_rate"} <= set(rows[0])
    assert {(r["condition"], r["front_end"]) for r in rows} == {(c, f) for c in cfg.conditions for f in cfg.front_ends}
    md = (tmp_path / "results.md").read_text()
    assert "rgb_camera_failing" in md and "uno++" in md
    assert (tmp_path / "success_heatmap.png").stat().st_size > 1000


@pytest.mark.parametrize("kwargs, match", [
    ({"front_ends": ("oracle", "unoo")}, "unknown front-end"),
    ({"conditions": ("fog_0", "sandstorm")}, "unknown condition"),
    ({"env_id": "uno_gym/Fly-v0"}, "unknown environment"),
])
def test_validation_fails_fast(kwargs, match):
    with pytest.raises(ValueError, match=match):
        validate(EvalConfig(**kwargs))


def test_cli_rejects_unknown_front_end_before_running():
    res = subprocess.run([sys.executable, "-m", "uno_gym.cli", "evaluate", "uno_gym/Drive-v0", "--front-ends", "uno,bogus"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2
    assert "unknown front-end" in res.stderr and "bogus" in res.stderr and "evaluate:" in res.stderr


def test_shipped_policy_loads_and_acts():
    import gymnasium as gym
    import numpy as np

    from uno_gym.agents.engine.run import policy_path
    from uno_gym.agents.policy.load import load_policy
    from uno_gym.wrappers import PerceptionObservation

    path = policy_path("uno_gym/Drive-v0")
    assert path.is_file() and (path.parent / "manifest.json").is_file()
    policy = load_policy(path)
    env = PerceptionObservation(gym.make("uno_gym/Drive-v0"), "oracle", (32, 32))
    obs, _ = env.reset(seed=0)
    a1, _ = policy.predict(obs, deterministic=True)
    a2, _ = load_policy(path).predict(obs, deterministic=True)
    assert a1.shape == (2,) and np.all(np.abs(a1) <= 1.0 + 1e-6)
    np.testing.assert_array_equal(a1, a2)
    env.close()


def test_front_ends_all_is_every_shipped_front_end_and_the_oracle():
    import argparse

    from uno_gym import catalog
    from uno_gym.agents.engine.run import add_arguments, config_from_args

    p = argparse.ArgumentParser()
    add_arguments(p)
    cfg = config_from_args(p.parse_args([ENV, "--front-ends", "all", "--seeds", "1000"]))
    assert set(cfg.front_ends) == set(catalog.front_ends())
    assert {"softmult_t", "noisyor_t"} <= set(cfg.front_ends)
