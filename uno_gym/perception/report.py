"""Regenerate a perception study's tables and README block from its committed ``results.json``.

``uno-gym perception report DIR [--readme README.md] [--seed-runs DIR1,DIR2]`` rewrites DIR's tables.md / CSVs
from DIR/results.json (no network is run); with ``--readme``, the README block between
``<!-- perception:<Env>:start -->`` and ``<!-- perception:<Env>:end -->``; with ``--seed-runs`` (the evaluations of
other training seeds of the same recipe), DIR/spread.md and spread.json: every figure's spread over training seeds.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from uno_gym.provenance import environment_lines

from .tables import write_readme, write_tables


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``uno-gym perception report``."""
    p.add_argument("results_dir", type=Path, help="directory holding the perception study's results.json")
    p.add_argument("--readme", type=Path, default=None, help="also rewrite this README's generated perception block")
    p.add_argument("--seed-runs", default=None,
                   help="comma-separated directories of the same recipe's other training seeds' evaluations: write "
                        "spread.md / spread.json (each figure's mean and range over the seeds) beside the tables")


def run(args: argparse.Namespace) -> int:
    """Entry point of ``uno-gym perception report``."""
    path = Path(args.results_dir) / "results.json"
    if not path.is_file():
        raise ValueError(f"no results.json in {args.results_dir}; give the directory `uno-gym perception eval --out` wrote")
    try:
        results = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path} is not valid JSON: {err}") from None
    if not isinstance(results, dict) or "miou" not in results:
        raise ValueError(f"{path} is not a perception study's results.json (no 'miou')")
    if args.readme is not None and not Path(args.readme).is_file():
        raise ValueError(f"no README at {args.readme}")
    write_tables(results, Path(args.results_dir))
    if args.seed_runs:
        from .spread import write_spread

        write_spread(args.results_dir, [d.strip() for d in args.seed_runs.split(",") if d.strip()])
    if args.readme is not None:
        write_readme(args.results_dir, args.readme)
    print("environment of the evaluation:" if results.get("environment") else "environment of the evaluation: not recorded")
    for line in environment_lines(results["environment"]) if results.get("environment") else ():
        print(" ", line)
    return 0
