"""The determinism page's prose carries the figures of its JSON files, not typed ones."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

from uno_gym.perception.agreement import AGREEMENT_TARGET, MAX_DP_TARGET

ROOT = Path(__file__).resolve().parents[1]
PATHS = ["eager b1 t1", "auto b1 t1", "eager b64 t1 no-oneDNN"]
XEON = {"versions": {"torch": "2.13.0+cpu"}, "cpu": {"model": "Xeon", "machine": "x86_64", "torch_capability": "AVX512",
                                                     "onednn": True}, "perception_backend": None, "threads": 2}
EPYC = {**XEON, "cpu": {**XEON["cpu"], "model": "EPYC", "torch_capability": "AVX2"}}


def _report():
    spec = importlib.util.spec_from_file_location("determinism_report", ROOT / "benchmarks" / "determinism_report.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _result(agree: float, dp: float, pair: tuple[str, str] = (PATHS[0], PATHS[2])) -> dict:
    return {"paths": len(PATHS), "frames": 6, "argmax_agree_worst": agree, "worst_agree_pair": list(pair),
            "max_dp_worst": dp, "worst_dp_pair": [PATHS[1], PATHS[2]],
            "meets_target": agree >= AGREEMENT_TARGET and dp <= MAX_DP_TARGET}


def _agreement(results: dict, env: dict = XEON, **extra) -> dict:
    return {"env_id": "uno_gym/Drive-v0", "frames": 6, "fogs": [0.0, 100.0], "seed": 7, "paths": PATHS,
            "tie_tolerance": [1e-6, 0.02], "tie_band": 0.25, "results": results, "environment": env, **extra}


def _layers() -> dict:
    row = {"layers": ["enc.0", "dec.0", "dec.1"], "relative_max_diff": [3e-7, 0.2, 0.1],
           "index_flip_share": [0.01], "first_divergent_layer": "dec.0"}
    steady = {"layers": ["enc.0", "dec.0"], "relative_max_diff": [4e-7, 5e-7], "index_flip_share": [],
              "first_divergent_layer": None}
    return {"env_id": "uno_gym/Drive-v0", "frames": 6, "tie_tolerance": [1e-6, 0.02], "clipped_depth_share": 0.123,
            "networks": {"rgb": {"plain argmax": row, "switches": {**row, "first_divergent_layer": None}},
                         "ssma": {"plain argmax": steady, "switches": steady}},
            "environment": {**XEON, "perception_backend": "eager"}}


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    (tmp_path / "Drive-v0.json").write_text(json.dumps(_agreement({"rgb": _result(0.9999875, 0.0042),
                                                                   "ssma": _result(1.0, 2e-5)})))
    jobs = [{"front_ends": ["delta-switch"], "seconds": 1.0, "environment": EPYC},
            {"front_ends": ["max-confidence"], "seconds": 2.0, "environment": XEON}]
    references = _agreement({"delta-switch": _result(0.99999, 0.0061), "max-confidence": _result(1.0, 0.25)},
                            env=None, jobs=jobs)
    (tmp_path / "Drive-v0-references.json").write_text(json.dumps(references))
    (tmp_path / "Drive-v0-rest.json").write_text(json.dumps({**_agreement({"other": _result(0.5, 0.9)}), "seed": 8}))
    (tmp_path / "Drive-v0-layers.json").write_text(json.dumps(_layers()))
    return tmp_path


def _prose(text: str) -> str:
    """The page without its tables."""
    return "\n".join(line for line in text.splitlines() if not line.startswith("|"))


def test_prose_figures_come_from_the_json(folder: Path):
    prose = _prose(_report().render(folder))
    assert "at most 12.50 pixels in a million" in prose
    assert "(rgb on Drive-v0, eager b1 t1 / eager b64 t1 no-oneDNN)" in prose
    assert ("move by up to 0.0061 in every front-end but max-confidence, whose probabilities move by up to 0.25 (Drive-v0, "
            "auto b1 t1 / eager b64 t1 no-oneDNN)") in prose
    target = f">= {100 * AGREEMENT_TARGET:g} % of pixels and max |Δp| <= 1e-3"
    assert f"({target}): 1 of 4 front-ends on Drive-v0" in prose and f"target {target}; 1 of 4 front-ends" in prose
    assert "6 rendered frames (fog 0, 100, first episode seed 7), worst pair of 3 paths (eager b1 t1, auto b1 t1" in prose
    assert "within 2 % of the window's maximum plus 1e-6 takes" in prose and "last 25 % of that tolerance" in prose
    assert "agrees to 5e-7 (relative)" in prose and "(dec.0)" in prose and "indices (rgb), never in ssma" in prose
    assert "clipped at the far limit 12.3 %" in prose
    assert "delta-switch, max-confidence (`Drive-v0-references.json`)" in prose
    assert "`Drive-v0-rest.json`" in prose and "| other |" not in prose  # other frames (seed): not merged
    assert "(delta-switch): another environment: torch 2.13.0+cpu on EPYC (x86_64, torch kernels AVX2" in prose
    assert "(max-confidence): the same versions and CPU." in prose
    for typed in ("at most 3 pixels", "a few 1e-3", "~1e-6"):
        assert typed not in prose


def test_prose_follows_a_changed_worst_agreement(folder: Path):
    data = json.loads((folder / "Drive-v0.json").read_text())
    for agree, expected in ((0.9999, "at most 100.00 pixels in a million change class between any two paths (rgb on"),
                            (1.0, "at most 10.00 pixels in a million change class between any two paths (delta-switch")):
        data["results"]["rgb"] = _result(agree, 0.0042)
        (folder / "Drive-v0.json").write_text(json.dumps(data))
        prose = _prose(_report().main([str(folder)]))
        assert expected in prose and "12.50" not in prose
    assert (folder / "README.md").read_text() == _report().render(folder)


def test_the_tolerance_section_shows_every_candidate_and_the_pick():
    from uno_gym.perception.tie_rule import SWEEP_EXPERTS, SWEEP_NETWORKS, TIE_CANDIDATES, choose_tie_tolerance

    def cell(agree: float, miou: float) -> dict:
        return {"agreement": dict.fromkeys(SWEEP_NETWORKS, agree), "miou": dict.fromkeys(SWEEP_EXPERTS, miou)}

    cells = {f"{r:g}": {"Drive": cell(0.999 if r == 0 else 1.0, 70 + 10 * r)} for r in TIE_CANDIDATES}
    sweep = {"rule": "declared", "paths": "eager/1,auto/1", "frames_per_fog": 70, "frame_seed": 1, "cells": cells}
    report = _report()
    partial = report.tolerance_section({**sweep, "cells": {k: v for k, v in cells.items() if k == "0"}})
    assert "| 0.1 % | not measured yet |" in "\n".join(partial) and "no pick yet" in "\n".join(partial)
    sweep["choice"] = choose_tie_tolerance({float(k): v for k, v in cells.items()})
    text = "\n".join(report.tolerance_section(sweep))
    assert "| 0 % | 99.9000 % | Drive rgb | 70.00 | no |" in text  # the first network at the worst share
    assert f"Pick: {100 * sweep['choice']['pick']:g} %" in text
