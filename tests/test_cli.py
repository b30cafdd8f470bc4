"""The ``uno-gym`` command tree: groups from one table, old flat names refused with the new name, one spelling
per concept across commands, and no default output inside docs/ or the installed package."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from uno_gym import cli

ROOT = Path(__file__).resolve().parent.parent
LEAVES = [cli.full_name(c) for c in cli.COMMANDS]


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    actions = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(actions[0].choices) if actions else {}


def _leaves() -> dict[str, argparse.ArgumentParser]:
    out = {}
    for name, p in _subparsers(cli.build_parser()).items():
        sub = _subparsers(p)
        if sub:
            out.update({f"{name} {leaf}": q for leaf, q in sub.items()})
        else:
            out[name] = p
    return out


@pytest.fixture(scope="module")
def leaves() -> dict[str, argparse.ArgumentParser]:
    return _leaves()


def _options(parser: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    return {s: a for a in parser._actions for s in a.option_strings}


def test_the_tree_is_the_table(leaves):
    assert sorted(leaves) == sorted(LEAVES)
    assert set(cli.GROUPS) == {c.group for c in cli.COMMANDS if c.group}
    assert "evaluate" in leaves and not set(cli.RESERVED) & set(cli.GROUPS)


@pytest.mark.parametrize("name", LEAVES)
def test_every_leaf_parses_help(name, capsys):
    with pytest.raises(SystemExit) as err:
        cli.build_parser().parse_args([*name.split(), "--help"])
    assert err.value.code == 0
    assert f"usage: uno-gym {name}" in capsys.readouterr().out


def test_help_lists_the_groups_and_each_group_its_commands(capsys):
    with pytest.raises(SystemExit):
        cli.build_parser().parse_args(["--help"])
    text = capsys.readouterr().out
    assert all(g in text for g in (*cli.GROUPS, "evaluate"))
    for group in cli.GROUPS:
        with pytest.raises(SystemExit) as err:
            cli.build_parser().parse_args([group, "--help"])
        assert err.value.code == 0
        text = capsys.readouterr().out
        assert all(c.name in text for c in cli.COMMANDS if c.group == group)


@pytest.mark.parametrize("old, new", sorted(cli.FORMER_NAMES.items()))
def test_an_old_flat_name_exits_2_naming_the_new_command(old, new, capsys):
    assert cli.main([old, "uno_gym/Drive-v0"]) == 2
    assert f"uno-gym {new}" in capsys.readouterr().err


def test_every_former_name_is_known():
    assert set(cli.FORMER_NAMES) == {
        "collect", "train-perception", "perception-eval", "perception-report", "train-policy", "train-policy-dagger",
        "report", "merge-studies", "calibrate-loop", "calibrate-consistency", "choose-link", "show", "diagnose",
        "delta-profile"}


def test_every_leaf_takes_plugins(leaves):
    assert all("--plugins" in _options(p) for p in leaves.values())


def test_a_value_error_is_a_clear_exit_2(tmp_path, capsys):
    assert cli.main(["study", "report", str(tmp_path)]) == 2
    assert "uno-gym study report: error: no results.json" in capsys.readouterr().err


def test_one_spelling_per_concept(leaves):
    """A frame's size and a network's width never share a flag; ranges of episode seeds are ``--seeds A-B``."""
    helps: dict[str, set[str]] = {}
    for name, p in leaves.items():
        opts = _options(p)
        assert "--width" not in opts and "--height" not in opts and "--size" not in opts, name
        assert "--episodes" not in opts and "--lr" not in opts, name  # --seeds A-B; --learning-rate
        for flag, action in opts.items():
            helps.setdefault(flag, set()).add((action.help or "").lower())
    assert all("frame" in h for h in helps["--frame-width"] | helps["--frame-height"])
    assert all("network" in h for h in helps["--net-width"])
    assert helps["--n-envs"] and len(helps["--n-envs"]) == 1  # parallel environments of PPO only
    for name in ("evaluate", "calibrate link", "calibrate loop", "inspect diagnose", "inspect delta-profile"):
        assert "--seeds" in _options(leaves[name]), name


def test_resume_has_one_default(leaves):
    resumes = {n: _options(p)["--resume"] for n, p in leaves.items() if "--resume" in _options(p)}
    assert {"evaluate", "calibrate link", "policy train", "policy dagger"} <= set(resumes)
    assert all(a.default is True and "--no-resume" in a.option_strings for a in resumes.values()), resumes


def test_no_default_output_in_docs_or_the_package(leaves):
    package_dirs = [ROOT / "uno_gym", ROOT / "agents", ROOT / "envs", ROOT / "docs"]
    for name, p in leaves.items():
        out = _options(p).get("--out")
        if out is None or out.default is None:  # the reports write next to their results; the rest need --out
            continue
        path = (ROOT / str(out.default)).resolve()
        assert not any(path == d or d in path.parents for d in package_dirs), (name, out.default)
        assert not str(out.default).startswith("docs"), (name, out.default)


def test_weight_updating_commands_read_weights_and_write_a_new_folder(leaves):
    for name in ("calibrate loop", "calibrate consistency", "calibrate link"):
        opts = _options(leaves[name])
        assert opts["--out"].required and opts["--weights"].default is None, name


def test_new_weights_folder_copies_and_leaves_the_input_alone(tmp_path):
    src = tmp_path / "w"
    src.mkdir()
    (src / "manifest.json").write_text("{}")
    out = cli.new_weights_folder(src, tmp_path / "new", "uno_gym/Drive-v0")
    (out / "calibration_loop.json").write_text("{}")
    assert sorted(p.name for p in out.iterdir()) == ["calibration_loop.json", "manifest.json"]
    assert sorted(p.name for p in src.iterdir()) == ["manifest.json"]
    assert cli.new_weights_folder(src, src, "uno_gym/Drive-v0") == src  # named explicitly: in place
    with pytest.raises(ValueError, match="no such weights directory"):
        cli.new_weights_folder(tmp_path / "none", tmp_path / "x", "uno_gym/Drive-v0")


def test_seed_ranges():
    assert cli.seed_range("1000-1009") == range(1000, 1010) and cli.seed_range("7") == range(7, 8)
    assert cli.seeds_text(range(1000, 1010)) == "1000-1009"
    assert cli.seed_range_or_none("none") == range(0)
    for bad in ("a-b", "9-3", ""):
        with pytest.raises(argparse.ArgumentTypeError):
            cli.seed_range(bad)
