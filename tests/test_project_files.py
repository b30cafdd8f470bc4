"""Project data (protocols, their reference runs, perception results) found in a checkout and in an installed copy,
so `uno-gym benchmark` runs from any folder."""

from __future__ import annotations

import importlib.util
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from uno_gym import project_files
from uno_gym.agents.benchmark.protocol import CURRENT, load_protocol

ROOT = Path(__file__).resolve().parents[1]


def test_checkout_paths_resolve_to_its_docs_from_any_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert project_files.docs_root() == ROOT / "docs"
    assert CURRENT == ROOT / "docs" / "protocols" / "v1.md" and CURRENT.is_file()
    proto = load_protocol(CURRENT)
    assert proto.reference_run("uno_gym/Drive-v0") == ROOT / "docs" / "results" / "protocol" / "v1" / "Drive-v0"
    assert proto.reference_run("uno_gym/Drive-v0", root=tmp_path) == tmp_path / "docs/results/protocol/v1/Drive-v0"
    assert project_files.docs_path("runs/x") == Path("runs/x")  # only docs/... paths are project data
    assert project_files.recorded_path(CURRENT) == "docs/protocols/v1.md"
    assert project_files.recorded_path(tmp_path / "p.md") == str(tmp_path / "p.md")


def test_an_installed_layout_reads_its_package_data(tmp_path):
    """A copy of the module inside a fake installed package with uno_gym/docs resolves docs/... there."""
    pkg = tmp_path / "site" / "uno_gym"
    (pkg / "docs" / "protocols").mkdir(parents=True)
    shutil.copy(project_files.__file__, pkg / "project_files.py")
    spec = importlib.util.spec_from_file_location("installed_project_files", pkg / "project_files.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.docs_root() == (pkg / "docs").resolve()
    assert mod.docs_path("docs/protocols/v1.md") == (pkg / "docs" / "protocols" / "v1.md").resolve()


@pytest.mark.slow
def test_the_wheel_ships_the_protocols_and_their_reference_runs(tmp_path):
    """What an installed copy needs for `uno-gym benchmark`: every protocol file, each committed reference run's
    episode log and run record, the perception results; no other docs."""
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(tmp_path),
                    str(ROOT)], check=True, capture_output=True)
    wheel = next(tmp_path.glob("uno_gym-*.whl"))
    names = set(zipfile.ZipFile(wheel).namelist())
    for p in (ROOT / "docs" / "protocols").glob("*.md"):
        assert f"uno_gym/docs/protocols/{p.name}" in names
    for run in (ROOT / "docs" / "results" / "protocol").glob("*/*/run.json"):
        rel = run.parent.relative_to(ROOT / "docs").as_posix()
        assert {f"uno_gym/docs/{rel}/run.json", f"uno_gym/docs/{rel}/episodes.jsonl"} <= names
    assert "uno_gym/docs/results/perception/drive/results.json" in names
    assert not [n for n in names if n.startswith("uno_gym/docs/") and n.endswith((".png", ".py"))]
