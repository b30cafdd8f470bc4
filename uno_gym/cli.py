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
    "train-policy": "uno_gym.agents.train",
    "train-policy-dagger": "uno_gym.agents.dagger",
    "evaluate": "uno_gym.agents.evaluate",
    "report": "uno_gym.agents.report",
}


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with every available subcommand."""
    parser = argparse.ArgumentParser(prog="uno-gym", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, module_name in COMMANDS.items():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as err:  # a subcommand whose module is not built yet
            if err.name != module_name:
                raise
            continue
        p = sub.add_parser(name, help=module.__doc__.strip().splitlines()[0], description=module.__doc__,
                           formatter_class=argparse.ArgumentDefaultsHelpFormatter)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``uno-gym`` console script."""
    args = build_parser().parse_args(argv)
    try:
        rc = args._run(args)
    except ValueError as err:  # bad input: a clear message, not a traceback
        print(f"uno-gym {args.command}: error: {err}", file=sys.stderr)
        return 2
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
