"""The ``uno-gym`` command line: ``evaluate`` (the main job) and groups of commands, each defined next to the
code it runs."""

from __future__ import annotations

import argparse
import importlib
import shutil
import sys
from pathlib import Path
from typing import NamedTuple


class Command(NamedTuple):
    """One leaf command: ``uno-gym [GROUP] NAME``, run by ``module`` (``add_arguments(parser)``, ``run(args)``)."""

    group: str | None
    """The group (``None``: a top-level command)."""
    name: str
    module: str
    formerly: str | None = None
    """Its flat name before the groups; typing it exits 2 naming the new command."""


# The one statement of the command tree. A new command is one more row.
COMMANDS: tuple[Command, ...] = (
    Command(None, "evaluate", "uno_gym.agents.study.run"),
    Command(None, "benchmark", "uno_gym.agents.study.benchmark"),
    Command("perception", "collect", "uno_gym.perception.collect", "collect"),
    Command("perception", "train", "uno_gym.perception.train", "train-perception"),
    Command("perception", "eval", "uno_gym.perception.evaluate", "perception-eval"),
    Command("perception", "report", "uno_gym.perception.report", "perception-report"),
    Command("policy", "train", "uno_gym.agents.policy.ppo", "train-policy"),
    Command("policy", "dagger", "uno_gym.agents.policy.dagger", "train-policy-dagger"),
    Command("study", "report", "uno_gym.agents.study.report", "report"),
    Command("study", "merge", "uno_gym.agents.study.merge", "merge-studies"),
    Command("calibrate", "loop", "uno_gym.agents.study.calibrate_loop", "calibrate-loop"),
    Command("calibrate", "consistency", "uno_gym.agents.study.calibrate_consistency", "calibrate-consistency"),
    Command("calibrate", "link", "uno_gym.agents.study.choose_link", "choose-link"),
    Command("inspect", "show", "uno_gym.show", "show"),
    Command("inspect", "diagnose", "uno_gym.agents.study.diagnose", "diagnose"),
    Command("inspect", "delta-profile", "uno_gym.agents.study.delta_profile", "delta-profile"),
)
RESERVED: tuple[str, ...] = ("benchmark",)
"""Top-level names kept free for commands still to come (no group may take them)."""
GROUPS: dict[str, str] = {
    "perception": "perception datasets, models and their test-split study",
    "policy": "driving policies (PPO with a behaviour-cloning warm start; DAgger)",
    "study": "reports and merges of robustness studies",
    "calibrate": "fit the in-loop statistics and link powers of the -cl / -gd / -gdc front-ends",
    "inspect": "look at frames, fusion maps and uncertainty profiles",
}
PLUGIN_HELP = ("comma-separated modules to import first, in this process and every worker; they register front-ends "
               "and degradations (uno_gym.register_front_end / register_degradation)")


def full_name(cmd: Command) -> str:
    """``cmd`` as typed after ``uno-gym`` (``perception train``)."""
    return cmd.name if cmd.group is None else f"{cmd.group} {cmd.name}"


FORMER_NAMES: dict[str, str] = {c.formerly: full_name(c) for c in COMMANDS if c.formerly and c.formerly != full_name(c)}
"""Old flat name -> the command that replaced it."""


def comma_list(value: str | None, all_values: tuple[str, ...]) -> tuple[str, ...]:
    """A CLI list: ``"all"`` is ``all_values``, else the comma-separated names (blanks dropped, order kept)."""
    if value is None or value.strip() == "all":
        return tuple(all_values)
    return tuple(v.strip() for v in value.split(",") if v.strip())


def seed_range(text: str) -> range:
    """``--seeds A-B`` (inclusive) or ``A``: the episode seeds A..B as a range (ArgumentTypeError if malformed)."""
    lo, _, hi = str(text).strip().partition("-")
    try:
        seeds = range(int(lo), int(hi or lo) + 1)
    except ValueError:
        raise argparse.ArgumentTypeError(f"seeds must be 'A-B' or 'A' (integers), got {text!r}") from None
    if not seeds or seeds.start < 0:
        raise argparse.ArgumentTypeError(f"seeds {text!r} must be A-B with 0 <= A <= B")
    return seeds


def seed_range_or_none(text: str) -> range:
    """``seed_range``, or the empty range for ``none``."""
    return range(0) if str(text).strip().lower() == "none" else seed_range(text)


def seeds_text(seeds: range) -> str:
    """``range`` -> ``"A-B"`` (the inverse of ``seed_range``), for defaults and help."""
    return f"{seeds.start}-{seeds.stop - 1}" if len(seeds) else "none"


def new_weights_folder(weights: str | Path | None, out: str | Path, env_id: str) -> Path:
    """``--weights DIR --out DIR`` of the commands that update weights: copy the input weights (default: the
    shipped ones of ``env_id``) into the new folder ``out`` and return it; the update is then written there.
    ``out`` equal to the input updates it in place (only when the user names that folder)."""
    from uno_gym.perception.weights import shipped_dir

    src = Path(weights) if weights else shipped_dir(env_id)
    out = Path(out)
    if not src.is_dir():
        raise ValueError(f"--weights {src}: no such weights directory")
    if out.resolve() != src.resolve():
        shutil.copytree(src, out, dirs_exist_ok=True)
    return out


def _plugins_in(argv: list[str]) -> str | None:
    """The value of ``--plugins`` in ``argv`` (``--plugins M`` or ``--plugins=M``), read before parsing, so that
    plugin names are valid while the arguments are checked."""
    for i, a in enumerate(argv):
        if a == "--plugins" and i + 1 < len(argv):
            return argv[i + 1]
        if a.startswith("--plugins="):
            return a.split("=", 1)[1]
    return None


def _summary(module) -> str:
    return (module.__doc__ or "").strip().splitlines()[0] if module.__doc__ else ""


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with every group and leaf command of ``COMMANDS``."""
    parser = argparse.ArgumentParser(prog="uno-gym", description=__doc__)
    top = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    groups: dict[str, argparse._SubParsersAction] = {}
    for cmd in COMMANDS:
        if cmd.group is None:
            sub = top
        elif cmd.group in groups:
            sub = groups[cmd.group]
        else:
            gp = top.add_parser(cmd.group, help=GROUPS[cmd.group], description=GROUPS[cmd.group])
            sub = groups[cmd.group] = gp.add_subparsers(dest="subcommand", required=True, metavar="COMMAND")
        module = importlib.import_module(cmd.module)
        p = sub.add_parser(cmd.name, help=_summary(module), description=module.__doc__,
                           formatter_class=argparse.ArgumentDefaultsHelpFormatter)
        module.add_arguments(p)
        p.add_argument("--plugins", default=None, metavar="MODULE[,MODULE]", help=PLUGIN_HELP)
        p.set_defaults(_run=module.run, _name=full_name(cmd))
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``uno-gym`` console script."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in FORMER_NAMES:
        print(f"uno-gym: error: `uno-gym {argv[0]}` is now `uno-gym {FORMER_NAMES[argv[0]]}` "
              f"(see `uno-gym --help`)", file=sys.stderr)
        return 2
    from uno_gym.plugins import load_plugins

    try:
        load_plugins(_plugins_in(argv))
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
