"""The ``uno-gym`` command tree: groups from one table, only the chosen command imported, old flat names refused with
the new name, one spelling per concept across commands (the vocabulary of ``uno_gym.options``), help in plain text,
and no default output inside docs/ or the installed package."""

from __future__ import annotations

import argparse
import ast
import subprocess
import sys
from pathlib import Path

import pytest

from uno_gym import cli, options

ROOT = Path(__file__).resolve().parent.parent
LEAVES = [cli.full_name(c) for c in cli.COMMANDS]


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    actions = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(actions[0].choices) if actions else {}


def _leaves() -> dict[str, argparse.ArgumentParser]:
    out = {}
    for name, p in _subparsers(cli.build_parser(load=True)).items():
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
    assert "evaluate" in leaves and "benchmark" in leaves and not {"evaluate", "benchmark"} & set(cli.GROUPS)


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
    out = options.new_weights_folder(src, tmp_path / "new", "uno_gym/Drive-v0")
    (out / "calibration_loop.json").write_text("{}")
    assert sorted(p.name for p in out.iterdir()) == ["calibration_loop.json", "manifest.json"]
    assert sorted(p.name for p in src.iterdir()) == ["manifest.json"]
    assert options.new_weights_folder(src, src, "uno_gym/Drive-v0") == src  # named explicitly: in place
    with pytest.raises(ValueError, match="no such weights directory"):
        options.new_weights_folder(tmp_path / "none", tmp_path / "x", "uno_gym/Drive-v0")


def test_seed_ranges():
    assert options.seed_range("1000-1009") == range(1000, 1010) and options.seed_range("7") == range(7, 8)
    assert options.seeds_text(range(1000, 1010)) == "1000-1009"
    assert options.seed_range_or_none("none") == range(0)
    for bad in ("a-b", "9-3", ""):
        with pytest.raises(argparse.ArgumentTypeError):
            options.seed_range(bad)


def test_help_imports_no_command_module():
    """uno-gym --help and uno-gym GROUP --help build the tree from the table alone: no command module, torch or
    Stable-Baselines3 is imported; choosing a command imports its module only."""
    code = """
import sys
from uno_gym import cli
for argv in (['--help'], ['perception', '--help'], ['calibrate', '--help']):
    try:
        cli.main(argv)
    except SystemExit as err:
        assert err.code == 0, err.code
heavy = sorted({'torch', 'stable_baselines3'} & set(sys.modules))
modules = sorted(c.module for c in cli.COMMANDS if c.module in sys.modules)
assert not heavy and not modules, (heavy, modules)
try:
    cli.main(['study', 'merge', '--help'])
except SystemExit:
    pass
assert [c.module for c in cli.COMMANDS if c.module in sys.modules] == ['uno_gym.agents.engine.merge']
"""
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "usage: uno-gym" in res.stdout and "study merge" not in res.stderr


def test_options_module_imports_nothing_heavy_at_module_level():
    tree = ast.parse((ROOT / "uno_gym" / "options.py").read_text())
    names = {a.name.split(".")[0] for n in tree.body if isinstance(n, ast.Import) for a in n.names}
    names |= {(n.module or "").split(".")[0] for n in tree.body if isinstance(n, ast.ImportFrom)}
    assert not names & {"torch", "stable_baselines3", "mujoco", "gymnasium", "uno_gym"}, names


def test_every_flag_is_in_the_vocabulary(leaves):
    """One spelling per concept: every flag of every command is in options.FLAGS (flag -> concept, each concept
    once), none is a refused synonym (--frame-size, --weights-dir, --output, --seed-range, --continue, ...)."""
    concepts = list(options.FLAGS.values())
    assert len(concepts) == len(set(concepts)), "a concept with two flags"
    assert not set(options.FLAGS) & set(options.REFUSED)
    for name, p in leaves.items():
        for action in p._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            for flag in action.option_strings:
                if isinstance(action, argparse.BooleanOptionalAction) and flag.startswith("--no-"):
                    flag = "--" + flag[len("--no-"):]
                assert flag not in options.REFUSED, (name, flag, options.REFUSED.get(flag))
                assert flag in options.FLAGS, f"{name}: {flag} is not in uno_gym.options.FLAGS"


def test_shared_concepts_come_from_the_shared_builders(leaves):
    for name, p in leaves.items():
        opts = _options(p)
        if "--seeds" in opts:
            assert opts["--seeds"].type is options.seed_range and opts["--seeds"].metavar == "A-B", name
        if "--resume" in opts:
            assert isinstance(opts["--resume"], argparse.BooleanOptionalAction) and opts["--resume"].default is True
        if "--weights" in opts:
            assert opts["--weights"].default is None and opts["--weights"].metavar == "DIR", name
        if "--out" in opts:
            assert opts["--out"].metavar == "DIR", name
        for side in ("width", "height"):
            if f"--frame-{side}" in opts:
                assert opts[f"--frame-{side}"].dest == side, name
        env = [a for a in p._actions if a.dest == "env_id"]
        assert not env or env[0].type is options.env_id, name


def _help_texts(leaves) -> dict[str, str]:
    parser = cli.build_parser(load=True)
    texts = {"uno-gym": parser.format_help()}
    texts.update({f"uno-gym {g}": q.format_help() for g, q in _subparsers(parser).items() if _subparsers(q)})
    texts.update({name: p.format_help() for name, p in leaves.items()})
    return texts


def test_help_is_plain_text(leaves):
    for name, text in _help_texts(leaves).items():
        for bad in ("`", "**", "(default: None)"):
            assert bad not in text, (name, bad)
    for name, p in leaves.items():
        for action in p._actions:
            assert "`" not in (action.help or "") and "**" not in (action.help or ""), (name, action.dest)


def test_defaults_are_shown_once(leaves):
    """A default is named at most once per option, never as None, and a --seeds default reads A-B."""
    for name, p in leaves.items():
        fmt = options.HelpFormatter(name)
        for action in p._actions:
            text = fmt._get_help_string(action) or ""
            assert text.count("(default:") <= 1, (name, action.dest, text)
    opts = _options(leaves["evaluate"])
    assert options.HelpFormatter("x")._get_help_string(opts["--seeds"]).endswith("(default: %(default)s)")
    assert opts["--seeds"].default.replace("-", "", 1).isdigit()


def test_family_names_parse_to_the_full_id(leaves):
    args = cli.build_parser().parse_args(["evaluate", "Drive"])
    assert args.env_id == "uno_gym/Drive-v0"
    args = cli.build_parser().parse_args(["inspect", "show", "navigate", "--frame-width", "96"])
    assert args.env_id == "uno_gym/Navigate-v0" and (args.width, args.height) == (96, 128)
    with_env = [p for p in leaves.values() if any(a.dest == "env_id" for a in p._actions)]
    assert len(with_env) == 15
    for p in with_env:
        env = next(a for a in p._actions if a.dest == "env_id")
        assert env.type("Drive") == "uno_gym/Drive-v0" and env.type("uno_gym/Navigate-v0") == "uno_gym/Navigate-v0"


def test_a_bad_env_or_frame_size_is_a_parse_error(capsys):
    with pytest.raises(SystemExit) as err:
        cli.build_parser().parse_args(["evaluate", "Fly"])
    assert err.value.code == 2 and "unknown environment 'Fly'" in capsys.readouterr().err
    with pytest.raises(SystemExit) as err:
        cli.build_parser().parse_args(["inspect", "show", "Drive", "--frame-size", "64"])
    assert err.value.code == 2 and "--frame-size" in capsys.readouterr().err


def test_top_help_lists_each_summary(capsys):
    with pytest.raises(SystemExit):
        cli.build_parser().parse_args(["--help"])
    text = "".join(capsys.readouterr().out.split())  # argparse wraps (and breaks at hyphens)
    assert all("".join(c.summary.split()) in text for c in cli.COMMANDS if c.group is None)
    assert all(c.summary and c.summary == options.plain(c.summary) for c in cli.COMMANDS)


def test_seed_blocks_parse_through_the_one_parser():
    from uno_gym import catalog

    block = catalog.seed_block("development_study")
    assert block.parse("1000-1002") == block.parse(range(1000, 1003)) == [1000, 1001, 1002]
    with pytest.raises(ValueError, match="seeds must be 'A-B' or 'A'"):
        block.parse("a-b")
