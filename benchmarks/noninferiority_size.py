"""Type-I error of protocol v1's non-inferiority test at its null boundary, by simulation (issue 31 item 1).

30 paired seeds are drawn at ``p_a = margin * p_b`` for each boundary point (most and least concordant pairs and
independent arms; one point at ``p_b = 1``), and the share of draws the exact test rejects is reported at the
nominal level and at the strictest Holm threshold over 24 endpoints, with its Monte-Carlo standard error.

    python benchmarks/noninferiority_size.py --out docs/results/protocol/v1/noninferiority_size.md
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from uno_gym.agents.benchmark import noninferiority as ni
from uno_gym.provenance import command_line

LEVELS = (0.05, 0.05 / 24)
"""The nominal level and the strictest Holm threshold over v1's 24 endpoints per environment."""


def rejection_rates(margin: float, p_b: float, seeds: int, draws: int, rng: np.random.Generator) -> list[dict]:
    """One row per boundary point: the rejection rate at each level."""
    _, pvalues = ni._pvalue_table(seeds, margin)
    rows = []
    for name, cells in ni.null_boundary_cells(margin, p_b).items():
        sample = rng.multinomial(seeds, cells / cells.sum(), size=draws)
        p = pvalues[np.asarray([ni.table_index(int(a), int(b), int(c), seeds) for a, b, c, _ in sample])]
        rows.append({"margin": margin, "p_b": p_b, "dependence": name,
                     "rates": [float(np.mean(p <= alpha)) for alpha in LEVELS]})
    return rows


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=30, help="paired seeds per draw")
    parser.add_argument("--draws", type=int, default=20_000, help="simulated runs per boundary point")
    parser.add_argument("--seed", type=int, default=12345, help="seed of the simulation")
    parser.add_argument("--out", type=Path, default=None, help="also write the table (with its command) here")
    args = parser.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    mc = [math.sqrt(a * (1 - a) / args.draws) for a in LEVELS]
    lines = [f"| margin | p_b | dependence of the arms | rejected at {LEVELS[0]:g} | rejected at {LEVELS[1]:.5f} |",
             "|---|---|---|---|---|"]
    for margin in (0.9, 0.95):
        for p_b in (0.8, 0.95, 1.0):
            for row in rejection_rates(margin, p_b, args.seeds, args.draws, rng):
                lines.append(f"| {margin:g} | {p_b:g} | {row['dependence']} | {row['rates'][0]:.4f} | "
                             f"{row['rates'][1]:.5f} |")
    note = (f"{args.seeds} paired seeds, {args.draws} simulated runs per boundary point; Monte-Carlo standard error "
            f"at the nominal rate: {mc[0]:.4f} and {mc[1]:.5f}.")
    print("\n".join(lines) + "\n\n" + note)
    if args.out:
        cmd = command_line(argv, prog="python benchmarks/noninferiority_size.py")
        args.out.write_text(f"# Type-I error of the non-inferiority test at its null boundary\n\n`{cmd}`\n\n"
                            + "\n".join(lines) + "\n\n" + note + "\n")


if __name__ == "__main__":
    main()
