"""The declared rule that picks the pooling tie tolerance, and the sweep script that feeds it."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

from uno_gym.perception import tie_rule
from uno_gym.perception.tie_rule import SWEEP_EXPERTS, SWEEP_NETWORKS, candidate_tolerance, choose_tie_tolerance

ROOT = Path(__file__).resolve().parents[1]


def _cell(agree: float, miou: float, worst_net: str = "depth") -> dict:
    return {"agreement": {n: (agree if n == worst_net else 1.0) for n in SWEEP_NETWORKS},
            "miou": {e: miou for e in SWEEP_EXPERTS}}


def _both(agree: float, miou: float) -> dict:
    return {"Drive": _cell(agree, miou), "Navigate": _cell(1.0, miou)}


def test_best_eligible_miou_wins_and_a_near_tie_goes_to_the_smaller_tolerance():
    sweep = {0.0: _both(0.9990, 80.0), 0.001: _both(0.99995, 79.0), 0.005: _both(1.0, 79.95),
             0.01: _both(1.0, 80.0), 0.05: _both(1.0, 78.0)}
    choice = choose_tie_tolerance(sweep)
    assert choice["eligible"] == [0.001, 0.005, 0.01, 0.05]  # 0 misses 99.99 % on Drive's depth expert
    assert choice["pick"] == 0.005  # 79.95 lies within 0.1 point of the best eligible 80.0
    assert choice["tolerance"] == [tie_rule.TIE_FLOOR, 0.005]
    assert choice["table"]["0"]["worst_at"] == "Drive depth" and not choice["table"]["0"]["eligible"]


def test_a_clear_miou_lead_beats_the_smaller_tolerance():
    choice = choose_tie_tolerance({0.001: _both(1.0, 79.0), 0.02: _both(1.0, 79.5)})
    assert choice["pick"] == 0.02


def test_without_an_eligible_candidate_the_highest_worst_agreement_wins():
    choice = choose_tie_tolerance({0.0: _both(0.99, 90.0), 0.01: _both(0.995, 70.0), 0.02: _both(0.995, 60.0)})
    assert choice["eligible"] == [] and choice["pick"] == 0.01 and "no candidate eligible" in choice["reason"]


def test_the_worst_network_and_environment_decide_eligibility():
    cells = {"Drive": _cell(1.0, 80.0), "Navigate": _cell(0.99985, 80.0, worst_net="uno++")}
    row = tie_rule.summarise_candidate(cells)
    assert row["worst_at"] == "Navigate uno++" and not row["eligible"]


def test_bad_input_names_what_is_wrong():
    with pytest.raises(ValueError, match="valid: \\[0.0, 0.001"):
        candidate_tolerance(0.003)
    with pytest.raises(ValueError, match="lacks"):
        tie_rule.summarise_candidate({"Drive": {"agreement": {"rgb": 1.0}, "miou": {}}})
    with pytest.raises(ValueError, match="measured on"):
        choose_tie_tolerance({0.0: _both(1.0, 80.0), 0.01: {"Drive": _cell(1.0, 80.0)}})
    with pytest.raises(ValueError, match="no candidates"):
        choose_tie_tolerance({})


@pytest.mark.slow
def test_sweep_script_measures_every_cell_resumes_and_applies_the_rule(tiny_study, tmp_path, monkeypatch):
    root, _, _ = tiny_study
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "navigate").symlink_to(root / "data")
    (tmp_path / "weights").mkdir()
    (tmp_path / "weights" / "navigate").symlink_to(root / "weights")
    monkeypatch.setattr(tie_rule, "TIE_CANDIDATES", (0.0, 0.01))
    spec = importlib.util.spec_from_file_location("tie_tolerance_sweep", ROOT / "benchmarks" / "tie_tolerance_sweep.py")
    sweep = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(sweep)
    out = tmp_path / "sweep.json"
    argv = ["--data", str(tmp_path / "data"), "--envs", "uno_gym/Navigate-v0", "--frames", "1",
            "--weights-root", str(tmp_path / "weights"), "--out", str(out)]
    result = sweep.main(argv)
    assert set(result["cells"]) == {"0", "0.01"}
    for cell in result["cells"].values():
        assert set(cell["Navigate"]["agreement"]) == set(SWEEP_NETWORKS)
        assert all(0.0 <= v <= 1.0 for v in cell["Navigate"]["agreement"].values())
        assert all(0.0 <= v <= 100.0 for v in cell["Navigate"]["miou"].values())
    assert result["choice"]["pick"] in (0.0, 0.01) and json.loads(out.read_text())["choice"] == result["choice"]

    def refuse(*args, **kwargs):
        raise AssertionError("a finished cell was measured again")

    monkeypatch.setattr("uno_gym.perception.agreement.path_outputs", refuse)
    again = sweep.main(argv)
    assert again["cells"] == result["cells"] and again["choice"] == result["choice"]
