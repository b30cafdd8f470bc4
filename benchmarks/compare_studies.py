"""Episode by episode, do two study runs agree? (A code change that should not change behaviour, checked.)

Compares the ``episodes.jsonl`` of two ``uno-gym evaluate`` runs on their common (condition, front-end, seed)
episodes: identical records (success, steps, return, deviation, collision, scene hash), and every difference.

Run: ``python benchmarks/compare_studies.py RUN_A RUN_B [--out FILE.md]``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

FIELDS = ("success", "steps", "return", "deviation", "collision", "scene_hash")


def load(run: Path) -> dict:
    out = {}
    for line in (run / "episodes.jsonl").read_text().splitlines():
        if line.strip():
            r = json.loads(line)
            out[(r["condition"], r["front_end"], int(r["seed"]))] = r
    return out


def compare(a: dict, b: dict) -> list[str]:
    """Markdown lines: the counts, then one row per differing episode."""
    keys = sorted(set(a) & set(b))
    diff = [k for k in keys if any(a[k][f] != b[k][f] for f in FIELDS)]
    flips = [k for k in diff if a[k]["success"] != b[k]["success"]]
    per_fe: dict[str, int] = {}
    for k in diff:
        per_fe[k[1]] = per_fe.get(k[1], 0) + 1
    lines = [f"{len(keys)} common episodes: {len(keys) - len(diff)} identical records, {len(diff)} differ "
             f"({len(flips)} in success); differing per front-end: "
             f"{', '.join(f'{fe} {n}' for fe, n in sorted(per_fe.items())) or 'none'}.", ""]
    if diff:
        lines += ["| condition | front-end | seed | success | steps | return |", "|---|---|---|---|---|---|"]
        for k in diff:
            ra, rb = a[k], b[k]
            lines.append(f"| {k[0]} | {k[1]} | {k[2]} | {ra['success']} → {rb['success']} | {ra['steps']} → "
                         f"{rb['steps']} | {ra['return']:.3f} → {rb['return']:.3f} |")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", type=Path)
    ap.add_argument("b", type=Path)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    lines = compare(load(args.a), load(args.b))
    print("\n".join(lines))
    if args.out:
        args.out.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
