"""The retraining plan (benchmarks/retrain.py): every step is a command today's CLI accepts, in a valid order."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

from uno_gym.cli import check_recorded_command

ROOT = Path(__file__).resolve().parents[1]


def _module():
    spec = importlib.util.spec_from_file_location("retrain", ROOT / "benchmarks" / "retrain.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("family", ["Drive", "Navigate"])
def test_every_step_parses_and_comes_after_what_it_needs(family, tmp_path):
    retrain = _module()
    steps = retrain.ordered([family], Path("runs/retrain"))
    names = [s.name for s in steps]
    assert len(set(names)) == len(names)
    for i, step in enumerate(steps):
        assert all(a in names[:i] for a in step.after), f"{step.name} runs before {step.after}"
        if step.argv and not step.script:
            check_recorded_command(step.command)
        elif step.script:
            assert (ROOT / step.argv[0]).is_file()
    trains = [s for s in steps if ":train-seed" in s.name]
    assert [s.argv[s.argv.index("--seed") + 1] for s in trains] == ["0", "1", "2"]
    install = names.index(f"{family.lower()}:install-weights")
    assert steps[install].after == (f"{family.lower()}:train-seed0",)  # seed 0 ships
    assert names.index(f"{family.lower()}:accept") < names.index(f"{family.lower()}:calibrate-loop")
    dagger = next(s for s in steps if s.name.endswith(":dagger"))  # the policy learns the maps of the applied pick
    assert retrain.APPLY_TOLERANCE in dagger.after and names.index(retrain.SWEEP_SEED0) > install
    f = family.lower()  # a free job takes the shipped chain first; the variance seeds never hold it up
    assert names.index(f"{f}:train-seed1") > names.index(f"{f}:eval-shipped") > names.index(f"{f}:dagger")


def test_the_repeated_sweep_changes_the_installed_networks_only_if_its_pick_differs(tmp_path, monkeypatch):
    retrain = _module()
    root = tmp_path / "root"
    for fam in ("drive", "navigate"):
        (root / "uno_gym" / "weights" / fam).mkdir(parents=True)
        (root / "uno_gym" / "weights" / fam / "manifest.json").write_text(
            json.dumps({"model_config": {"width": 8, "tie_tolerance": [1e-6, 0.001]}}))
    monkeypatch.setattr(retrain, "ROOT", root)
    sweep, marker = tmp_path / "sweep.json", tmp_path / "applied.json"
    sweep.write_text(json.dumps({"choice": {"tolerance": [1e-6, 0.001]}}))
    retrain._apply_tolerance(sweep, ["Drive", "Navigate"], marker)()
    assert json.loads(marker.read_text())["changed"] == {}
    sweep.write_text(json.dumps({"choice": {"tolerance": [1e-6, 0.0025]}}))
    retrain._apply_tolerance(sweep, ["Drive"], marker)()
    drive = json.loads((root / "uno_gym" / "weights" / "drive" / "manifest.json").read_text())
    navigate = json.loads((root / "uno_gym" / "weights" / "navigate" / "manifest.json").read_text())
    assert drive["model_config"]["tie_tolerance"] == [1e-6, 0.0025] and "trained with" in drive["tie_tolerance_note"]
    assert navigate["model_config"]["tie_tolerance"] == [1e-6, 0.001]
    assert json.loads(marker.read_text())["changed"]["Drive"]["trained"] == [1e-6, 0.001]


def test_acceptance_needs_95_of_100_clean_validation_episodes(tmp_path):
    retrain = _module()
    eps = [{"front_end": "oracle", "success": i >= 6} for i in range(100)]
    (tmp_path / "results.json").write_text(json.dumps({"pairs": {"fog_0|oracle": {"episodes": eps}}}))
    with pytest.raises(SystemExit, match="94/100"):
        retrain._accept(tmp_path, tmp_path / "accepted.json")()
    assert json.loads((tmp_path / "accepted.json").read_text())["accepted"] is False
    eps[0]["success"] = True
    (tmp_path / "results.json").write_text(json.dumps({"pairs": {"fog_0|oracle": {"episodes": eps}}}))
    retrain._accept(tmp_path, tmp_path / "accepted.json")()
    assert json.loads((tmp_path / "accepted.json").read_text())["oracle_successes"] == 95


def test_training_waits_for_the_tie_tolerance_the_rule_picked(tmp_path, monkeypatch):
    from uno_gym.models import switches

    retrain = _module()
    sweep = tmp_path / "sweep.json"
    assert "has not finished" in retrain.check_tie_tolerance(sweep)
    sweep.write_text(json.dumps({"choice": {"tolerance": [1e-6, 0.0025]}}))
    monkeypatch.setattr(switches, "TIE_TOLERANCE", (1e-6, 0.01))
    assert "set it before training" in retrain.check_tie_tolerance(sweep)
    monkeypatch.setattr(switches, "TIE_TOLERANCE", (1e-6, 0.0025))
    assert retrain.check_tie_tolerance(sweep) is None


def test_dry_run_prints_the_plan():
    out = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "retrain.py"), "--dry-run", "--envs", "Drive"],
                         capture_output=True, text=True, check=True, timeout=120, cwd=ROOT).stdout
    assert "drive:train-seed2: uno-gym perception train uno_gym/Drive-v0" in out and "navigate" not in out
    bad = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "retrain.py"), "--dry-run", "--envs", "Moon"],
                         capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert bad.returncode != 0 and "valid: ['Drive', 'Navigate']" in bad.stderr


def test_steps_import_the_checkout_they_run_in(tmp_path, monkeypatch):
    """A worktree's steps import the worktree's package, even where uno-gym is an editable install of main."""
    retrain = _module()
    assert retrain.check_isolation() is None  # this checkout: its own package
    fake = tmp_path / "other"
    (fake / "uno_gym").mkdir(parents=True)
    (fake / "uno_gym" / "__init__.py").write_text("")
    monkeypatch.setattr(retrain, "ROOT", fake)
    env = retrain.checkout_env()
    assert env["PYTHONPATH"].split(":")[0] == str(fake)
    where = subprocess.run([sys.executable, "-c", "import uno_gym; print(uno_gym.__file__)"], cwd="/", env=env,
                           capture_output=True, text=True, check=True).stdout.strip()
    assert Path(where).resolve() == (fake / "uno_gym" / "__init__.py").resolve()
    assert retrain.check_isolation() is None
    monkeypatch.setattr(retrain, "ROOT", tmp_path / "elsewhere")  # nothing to import there: main's would be used
    problem = retrain.check_isolation()
    assert problem is not None and "not from this checkout" in problem
