"""The ``uno-gym`` command line: one subcommand per job, each defined next to the code it runs."""

from __future__ import annotations

import argparse
import importlib
import sys

# subcommand -> module defining ``add_arguments(parser)`` and ``run(args)``
COMMANDS: dict[str, str] = {
    "show": "uno_gym.show",
    "collect": "uno_gym.perception.collect",
    "train-perception": "uno_gym.perception.train",
    "perception-eval": "uno_gym.perception.evaluate",
    "perception-report": "uno_gym.perception.report",
    "train-policy": "uno_gym.agents.policy.ppo",
    "train-policy-dagger": "uno_gym.agents.policy.dagger",
    "evaluate": "uno_gym.agents.study.run",
    "report": "uno_gym.agents.study.report",
    "diagnose": "uno_gym.agents.study.diagnose",
    "calibrate-loop": "uno_gym.agents.study.calibrate_loop",
    "calibrate-consistency": "uno_gym.agents.study.calibrate_consistency",
    "choose-link": "uno_gym.agents.study.choose_link",
    "merge-studies": "uno_gym.agents.study.merge",
    "delta-profile": "uno_gym.agents.study.delta_profile",
}
PLUGIN_HELP = ("comma-separated modules to import first, in this process and every worker; they register front-ends "
               "and degradations (uno_gym.register_front_end / register_degradation)")


def comma_list(value: str | None, all_values: tuple[str, ...]) -> tuple[str, ...]:
    """A CLI list: ``"all"`` is ``all_values``, else the comma-separated names (blanks dropped, order kept)."""
    if value is None or value.strip() == "all":
        return tuple(all_values)
    return tuple(v.strip() for v in value.split(",") if v.strip())


def _plugins_in(argv: list[str]) -> str | None:
    """The value of ``--plugins`` in ``argv`` (``--plugins M`` or ``--plugins=M``), read before parsing, so that
    plugin names are valid while the arguments are checked."""
    for i, a in enumerate(argv):
        if a == "--plugins" and i + 1 < len(argv):
            return argv[i + 1]
        if a.startswith("--plugins="):
            return a.split("=", 1)[1]
    return None


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with every subcommand."""
    parser = argparse.ArgumentParser(prog="uno-gym", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, module_name in COMMANDS.items():
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=module.__doc__.strip().splitlines()[0], description=module.__doc__,
                           formatter_class=argparse.ArgumentDefaultsHelpFormatter)
        module.add_arguments(p)
        p.add_argument("--plugins", default=None, metavar="MODULE[,MODULE]", help=PLUGIN_HELP)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``uno-gym`` console script."""
    argv = sys.argv[1:] if argv is None else list(argv)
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
        print(f"uno-gym {args.command}: error: {err}", file=sys.stderr)
        return 2
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
