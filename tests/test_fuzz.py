"""The CI-sized run of ``benchmarks/fuzz.py``: 2000 random steps per environment, every failure kind zero."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

from uno_gym.envs import ENV_IDS

pytestmark = pytest.mark.slow  # thousands of random steps per environment

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "fuzz.py"
_spec = importlib.util.spec_from_file_location("uno_gym_fuzz", _PATH)
fuzz = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(fuzz)

CI_STEPS = 2000


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_short_fuzz_run_is_clean(env_id):
    s = fuzz.fuzz_env(env_id, CI_STEPS, seed=0)
    assert fuzz.failures(s) == 0, "\n".join(s["failures"])
    assert s["steps"] == CI_STEPS
    assert s["episodes"] >= 10 and s["instances"] >= 3 and s["conditions_seen"] >= 5, s
    assert s["rejected_bad_inputs"] > 0 and s["missed_rejections"] == 0


def test_fuzz_counts_a_broken_env(monkeypatch):
    """The harness must notice failures: NaN in the state (outside its space too), and crashes."""
    from uno_gym.envs.navigate import NavigateEnv

    monkeypatch.setattr(NavigateEnv, "_state", lambda self: fuzz.np.full(len(self.state_names), fuzz.np.nan, "f4"))
    s = fuzz.fuzz_env("uno_gym/Navigate-v0", 20, seed=1)
    assert s["nans"] > 0 and s["out_of_space"] > 0 and fuzz.failures(s) > 0

    def boom(self):
        raise RuntimeError("boom")

    monkeypatch.setattr(NavigateEnv, "_observe", boom)
    s = fuzz.fuzz_env("uno_gym/Navigate-v0", 10, seed=1, max_crashes=3)
    assert s["crashes"] == 3 and s["steps"] == 0 and "boom" in s["failures"][0]


def test_fuzz_cli_writes_json(tmp_path, capsys):
    out = tmp_path / "fuzz_{}.json"
    assert fuzz.main(["--steps", "15", "--seed", "3", "--env", "uno_gym/Navigate-v0", "--out", str(out)]) == 0
    data = json.loads((tmp_path / "fuzz_Navigate-v0.json").read_text())
    assert data["steps"] == 15 and data["crashes"] == 0 and data["env_id"] == "uno_gym/Navigate-v0"
    assert "uno_gym/Navigate-v0: 15 steps" in capsys.readouterr().out
