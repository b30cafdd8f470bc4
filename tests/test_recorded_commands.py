"""Manifests anyone can rerun: every command recorded in a tracked JSON record parses with today's CLI, except the
listed legacy records, each of which must still hold a command that does not (so the list cannot go stale)."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from uno_gym.cli import check_recorded_command
from uno_gym.provenance import command_line
from uno_gym.recorded_commands import as_typed_today, recorded_commands

ROOT = Path(__file__).resolve().parent.parent
GOOD = "uno-gym perception collect uno_gym/Drive-v0 --out data/drive --frames 480 --split val --seed 0"

_BEFORE_GROUPS = ("recorded before the grouped CLI (old flat names and flags); replaced when issue 33 retrains the "
                  "networks and policies")
LEGACY_RECORDS: dict[str, str] = {
    "agents/weights/drive/manifest.json": _BEFORE_GROUPS,
    "agents/weights/navigate/manifest.json": _BEFORE_GROUPS,
    "uno_gym/weights/drive/calibration_loop.json": _BEFORE_GROUPS,
    "uno_gym/weights/drive/manifest.json": _BEFORE_GROUPS,
    "uno_gym/weights/navigate/calibration_loop.json": _BEFORE_GROUPS,
    "uno_gym/weights/navigate/manifest.json": _BEFORE_GROUPS,
}
"""Tracked records whose commands were run with an older CLI: relative path -> why it is not rewritten."""


def _tracked_records() -> list[str]:
    """Every tracked JSON file outside docs/results (git's list; without git, the shipped weights' folders)."""
    try:
        res = subprocess.run(["git", "-C", str(ROOT), "ls-files", "*.json"], capture_output=True, text=True,
                             timeout=60)
        paths = res.stdout.split() if res.returncode == 0 else []
    except (OSError, subprocess.SubprocessError):
        paths = []
    if not paths:
        paths = [str(p.relative_to(ROOT)) for d in ("uno_gym/weights", "agents/weights")
                 for p in (ROOT / d).rglob("*.json")]
    return sorted(p for p in paths if not p.startswith("docs/results/"))


RECORDS = _tracked_records()


def _commands(path: str) -> list[tuple[str, str]]:
    return recorded_commands(json.loads((ROOT / path).read_text()))


def _failures(path: str) -> list[str]:
    out = []
    for where, command in _commands(path):
        try:
            check_recorded_command(command)
        except ValueError as err:
            out.append(f"{path}:{where}: {err}")
    return out


def test_walker_finds_every_command_with_its_path():
    record = {
        "command": "uno-gym a",
        "data": {"commands": ["uno-gym b", "uno-gym c", 3], "frames": 10},
        "runs": [{"training_command": "uno-gym d"}, {"note": "uno-gym not a command"}],
        "init": {"manifest": {"Command": "uno-gym e", "commands_run": None}},
    }
    assert recorded_commands(record) == [
        ("command", "uno-gym a"),
        ("data/commands[0]", "uno-gym b"),
        ("data/commands[1]", "uno-gym c"),
        ("runs[0]/training_command", "uno-gym d"),
        ("init/manifest/Command", "uno-gym e"),
    ]
    assert recorded_commands(["x", 1, None]) == []


def test_as_typed_today_drops_the_interpreter_and_paths():
    assert as_typed_today("uno-gym perception collect E --out d") == ["perception", "collect", "E", "--out", "d"]
    assert as_typed_today("/venv/bin/python /venv/bin/uno-gym policy dagger E") == ["policy", "dagger", "E"]
    assert as_typed_today("uno-gym") == []
    with pytest.raises(ValueError, match="python -m something"):
        as_typed_today("python -m something --flag")


def test_a_command_typed_today_passes():
    check_recorded_command(GOOD)


def test_a_former_name_says_what_it_is_called_now():
    with pytest.raises(ValueError, match="former name 'uno-gym collect', now 'uno-gym perception collect'"):
        check_recorded_command(GOOD.replace("perception collect", "collect"))


def test_an_unknown_flag_names_the_command_and_argparse_message():
    with pytest.raises(ValueError, match=r"--bogus 3' does not parse today: .*unrecognized arguments: --bogus 3"):
        check_recorded_command(GOOD + " --bogus 3")
    with pytest.raises(ValueError, match="required: --out"):
        check_recorded_command("uno-gym perception collect uno_gym/Drive-v0")


def test_an_interpreter_path_is_refused_with_the_command_as_typed():
    with pytest.raises(ValueError, match=f"interpreter path '/work/main/.venv/bin/python': record it as typed, "
                                         f"'{GOOD}'"):
        check_recorded_command(f"/work/main/.venv/bin/python /work/main/.venv/bin/{GOOD}")
    with pytest.raises(ValueError, match="interpreter path '/opt/bin/uno-gym'"):
        check_recorded_command(f"/opt/bin/{GOOD}")
    with pytest.raises(ValueError, match="does not run uno-gym"):
        check_recorded_command("python train.py --epochs 3")


def test_what_todays_writers_record_parses_today():
    check_recorded_command(command_line(["perception", "collect", "uno_gym/Drive-v0", "--out", "d"]))


@pytest.mark.parametrize("path", [p for p in RECORDS if p not in LEGACY_RECORDS])
def test_every_recorded_command_parses_today(path):
    assert _failures(path) == []


@pytest.mark.parametrize("path", sorted(LEGACY_RECORDS))
def test_each_legacy_record_still_holds_a_command_of_the_old_cli(path):
    assert path in RECORDS, f"{path} is no tracked record: remove it from LEGACY_RECORDS"
    assert _failures(path), (f"every command in {path} parses today (regenerated by today's code?): remove it "
                             f"from LEGACY_RECORDS")
