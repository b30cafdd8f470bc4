"""The uno-gym command line: evaluate (the main job), benchmark, and groups of commands, each defined next to the
code it runs. Only the command you run is imported."""

from __future__ import annotations

import argparse
import contextlib
import importlib
import io
import os
import shlex
import sys
from typing import NamedTuple

from uno_gym.options import PLUGIN_HELP, HelpFormatter, plain


class Command(NamedTuple):
    """One leaf command: ``uno-gym [GROUP] NAME``, run by ``module`` (``add_arguments(parser)``, ``run(args)``),
    imported only when the command is chosen."""

    group: str | None
    """The group (``None``: a top-level command)."""
    name: str
    module: str
    summary: str
    """Its line in ``uno-gym [GROUP] --help`` (plain text, no import needed)."""
    formerly: str | None = None
    """Its flat name before the groups; typing it exits 2 naming the new command."""


# The one statement of the command tree. A new command is one more row.
COMMANDS: tuple[Command, ...] = (
    Command(None, "evaluate", "uno_gym.agents.engine.run",
            "the robustness study: the shipped policy driven by each front-end under each condition"),
    Command(None, "benchmark", "uno_gym.agents.benchmark.benchmark",
            "your front-end on the current protocol, paired with its reference episodes"),
    Command("perception", "collect", "uno_gym.perception.collect",
            "resumable HDF5 dataset of many short scenes", "collect"),
    Command("perception", "train", "uno_gym.perception.train",
            "experts, TempNets, FuseNet, SSMA and their calibration", "train-perception"),
    Command("perception", "eval", "uno_gym.perception.evaluate",
            "the paper's tables on the test split, figures, cost", "perception-eval"),
    Command("perception", "report", "uno_gym.perception.report",
            "perception tables and README block from results.json", "perception-report"),
    Command("policy", "train", "uno_gym.agents.policy.ppo",
            "behaviour-cloning warm start + PPO on semantic maps", "train-policy"),
    Command("policy", "dagger", "uno_gym.agents.policy.dagger",
            "the shared policy, by DAgger on perceived maps", "train-policy-dagger"),
    Command("study", "report", "uno_gym.agents.report.report",
            "tables, paired statistics, plots and README block from results.json", "report"),
    Command("study", "merge", "uno_gym.agents.engine.merge",
            "join a study of new front-ends to one on the same grid and seeds", "merge-studies"),
    Command("calibrate", "loop", "uno_gym.agents.calibrate.loop",
            "in-loop statistics and link power of the -cl front-ends", "calibrate-loop"),
    Command("calibrate", "consistency", "uno_gym.agents.calibrate.consistency",
            "in-loop statistics of the experts' disagreement (uno++-gdc)", "calibrate-consistency"),
    Command("calibrate", "link", "uno_gym.agents.calibrate.choose_link",
            "the -gd / -gdc link power, by closed-loop validation episodes", "choose-link"),
    Command("calibrate", "local", "uno_gym.agents.calibrate.local",
            "per-patch statistics and patch size of the region front-ends", None),
    Command("inspect", "show", "uno_gym.show",
            "clean vs degraded RGB, depth and segmentation (a PNG)", "show"),
    Command("inspect", "regions", "uno_gym.agents.inspect.regions",
            "accuracy by which sensor is degraded at each pixel, on validation frames", None),
    Command("inspect", "diagnose", "uno_gym.agents.inspect.diagnose",
            "per-step fused maps, deviation ratios and misread classes along failing episodes", "diagnose"),
    Command("inspect", "delta-profile", "uno_gym.agents.inspect.delta_profile",
            "deviation ratios, links and consistency of each expert per condition", "delta-profile"),
)
GROUPS: dict[str, str] = {
    "perception": "perception datasets, models and their test-split study",
    "policy": "driving policies (PPO with a behaviour-cloning warm start; DAgger)",
    "study": "reports and merges of robustness studies",
    "calibrate": "fit the in-loop statistics and link powers of the -cl / -gd / -gdc front-ends",
    "inspect": "look at frames, fusion maps and uncertainty profiles",
}
__all__ = ["COMMANDS", "FORMER_NAMES", "GROUPS", "PLUGIN_HELP", "Command", "build_parser", "check_recorded_command",
           "full_name", "load_command", "main"]


def full_name(cmd: Command) -> str:
    """``cmd`` as typed after ``uno-gym`` (``perception train``)."""
    return cmd.name if cmd.group is None else f"{cmd.group} {cmd.name}"


FORMER_NAMES: dict[str, str] = {c.formerly: full_name(c) for c in COMMANDS if c.formerly and c.formerly != full_name(c)}
"""Old flat name -> the command that replaced it."""


def _plugins_in(argv: list[str]) -> str | None:
    """The value of ``--plugins`` in ``argv`` (``--plugins M`` or ``--plugins=M``), read before parsing, so that
    plugin names are valid while the arguments are checked."""
    for i, a in enumerate(argv):
        if a == "--plugins" and i + 1 < len(argv):
            return argv[i + 1]
        if a.startswith("--plugins="):
            return a.split("=", 1)[1]
    return None


def load_command(cmd: Command, p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Import ``cmd``'s module and give its (so far empty) parser ``p`` the arguments, description and runner."""
    if getattr(p, "_uno_loaded", False):
        return p
    module = importlib.import_module(cmd.module)
    p.description = plain(module.__doc__)
    module.add_arguments(p)
    p.add_argument("--plugins", default=None, metavar="MODULE[,MODULE]", help=PLUGIN_HELP)
    p.set_defaults(_run=module.run, _name=full_name(cmd))
    p._uno_loaded = True
    return p


class _LazyCommands(argparse._SubParsersAction):
    """Subcommands whose parsers get their arguments only when chosen (``load_command``), so that ``--help`` of the
    tree and of a group imports no command module."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.commands: dict[str, Command] = {}

    def __call__(self, parser, namespace, values, option_string=None):
        name = values[0]
        if name in self.commands:
            load_command(self.commands[name], self._name_parser_map[name])
        super().__call__(parser, namespace, values, option_string)


def build_parser(load: bool = False) -> argparse.ArgumentParser:
    """The top-level parser with every group and leaf command of ``COMMANDS``; a leaf's module is imported when it
    is chosen while parsing, or now for every leaf with ``load=True`` (to inspect all parsers)."""
    parser = argparse.ArgumentParser(prog="uno-gym", description=plain(__doc__))
    top = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", action=_LazyCommands)
    groups: dict[str, _LazyCommands] = {}
    for cmd in COMMANDS:
        if cmd.group is None:
            sub = top
        elif cmd.group in groups:
            sub = groups[cmd.group]
        else:
            gp = top.add_parser(cmd.group, help=GROUPS[cmd.group], description=GROUPS[cmd.group])
            sub = groups[cmd.group] = gp.add_subparsers(dest="subcommand", required=True, metavar="COMMAND",
                                                        action=_LazyCommands)
        p = sub.add_parser(cmd.name, help=cmd.summary, description=cmd.summary, formatter_class=HelpFormatter)
        sub.commands[cmd.name] = cmd
        if load:
            load_command(cmd, p)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``uno-gym`` console script."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in FORMER_NAMES:
        print(f"uno-gym: error: 'uno-gym {argv[0]}' is now 'uno-gym {FORMER_NAMES[argv[0]]}' "
              f"(see 'uno-gym --help')", file=sys.stderr)
        return 2
    plugins = _plugins_in(argv)
    if plugins:
        from uno_gym.plugins import load_plugins

        try:
            load_plugins(plugins)
        except ValueError as err:
            print(f"uno-gym: error: {err}", file=sys.stderr)
            return 2
    args = build_parser().parse_args(argv)
    try:
        rc = args._run(args)
    except ValueError as err:  # bad input: a clear message, not a traceback
        print(f"uno-gym {args._name}: error: {err}", file=sys.stderr)
        return 2
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())


def _load_plugins(argv: list[str]) -> None:
    """Import the ``--plugins`` the command names, as ``uno-gym`` does before parsing, so plugin names are valid."""
    plugins = _plugins_in(argv)
    if plugins:
        from uno_gym.plugins import load_plugins

        load_plugins(plugins)


def check_recorded_command(command: str) -> None:
    """Raise ValueError unless ``command`` is recorded as a user types it today: ``uno-gym`` with no interpreter or
    absolute path before it, no former flat command name, and arguments that today's parser accepts (parsed only,
    never run)."""
    from uno_gym.recorded_commands import PROG, split_command

    prefix, argv = split_command(command)
    absolute = [t for t in prefix if os.path.isabs(t) or t.startswith("~")]
    if absolute:
        raise ValueError(f"recorded command {command!r} names the interpreter path {absolute[0]!r}: record it as "
                         f"typed, '{PROG} {shlex.join(argv)}'")
    if prefix != [PROG]:
        raise ValueError(f"recorded command {command!r} runs {PROG} as {shlex.join(prefix)!r}: record it as "
                         f"typed, '{PROG} {shlex.join(argv)}'")
    if argv and argv[0] in FORMER_NAMES:
        raise ValueError(f"recorded command {command!r} uses the former name '{PROG} {argv[0]}', now "
                         f"'{PROG} {FORMER_NAMES[argv[0]]}'")
    _load_plugins(argv)
    out, err = io.StringIO(), io.StringIO()
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            build_parser().parse_args(argv)
    except SystemExit as exc:
        message = err.getvalue().strip().splitlines()[-1:] or [f"it exits (status {exc.code}) without running"]
        raise ValueError(f"recorded command {command!r} does not parse today: {message[0]}") from None
