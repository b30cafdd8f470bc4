"""The check users care about: the same closed-loop episodes give the same outcome down every arithmetic path.

Runs one set of episodes (clean and four degradations, several front-ends including the protocol's subject, one
episode per seed) with ``uno-gym evaluate`` once per configuration: 1 and 2 workers, the fast path and the eager
modules, oneDNN on and off (``benchmarks/plugins/no_onednn.py``). Then compares every episode's success, steps and
return with the first configuration's and reports how many are identical. Each configuration resumes like any study.

    python benchmarks/episode_agreement.py uno_gym/Drive-v0 --out docs/results/determinism/Drive-v0-episodes.json
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CONFIGS: dict[str, tuple[str, ...]] = {
    "w1-fast": ("--workers", "1", "--perception-backend", "auto"),
    "w2-fast": ("--workers", "2", "--perception-backend", "auto"),
    "w1-eager": ("--workers", "1", "--perception-backend", "eager"),
    "w1-eager-no-onednn": ("--workers", "1", "--perception-backend", "eager",
                           "--plugins", "benchmarks/plugins/no_onednn.py"),
}
"""Configuration (workers, perception path, oneDNN) -> the ``uno-gym evaluate`` flags that make it; the first is
the reference."""
FIELDS = ("success", "steps", "return")
"""What must agree per episode: success and steps exactly, the return within ``RETURN_RTOL``."""
RETURN_RTOL = 1e-6
"""Relative tolerance of the return: the policy network's own float rounding changes with oneDNN (actions move by
~1e-7), so the summed reward can differ in its last digits while every decision is the same."""


def _same(a: dict, b: dict) -> bool:
    return (a["success"] == b["success"] and a["steps"] == b["steps"]
            and abs(a["return"] - b["return"]) <= RETURN_RTOL * max(1.0, abs(a["return"])))


def episodes(folder: Path) -> dict[tuple[str, str, int], dict]:
    """(condition, front-end, seed) -> the episode record of a study folder."""
    out = {}
    for line in (folder / "episodes.jsonl").read_text().splitlines():
        e = json.loads(line)
        out[(e["condition"], e["front_end"], int(e["seed"]))] = e
    return out


def compare(reference: dict, other: dict) -> dict:
    """How many episodes of ``other`` agree with ``reference``'s in every field of ``FIELDS`` (and which do not),
    and the largest return gap."""
    if set(reference) != set(other):
        raise ValueError(f"the runs hold different episodes: {sorted(set(reference) ^ set(other))[:5]} ...")
    differ = [k for k in reference if not _same(reference[k], other[k])]
    gap = max((abs(reference[k]["return"] - other[k]["return"]) for k in reference), default=0.0)
    return {"episodes": len(reference), "identical": len(reference) - len(differ), "max_return_gap": gap,
            "differ": [{"condition": c, "front_end": f, "seed": s,
                        **{k: [reference[(c, f, s)][k], other[(c, f, s)][k]] for k in FIELDS}}
                       for c, f, s in differ]}


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("env_id")
    p.add_argument("--conditions", default="fog_0,snow,blackout,depth_gaussian_noise,comp_blackout_lr")
    p.add_argument("--front-ends", default="uno++-gdc,uno++,ssma,delta-switch")
    p.add_argument("--seeds", default="1000-1006", help="one episode per seed, per (condition, front-end)")
    p.add_argument("--runs", default="runs/episode_agreement", help="folder of the per-configuration studies")
    p.add_argument("--weights", default=None, help="perception weights directory (default: the shipped ones)")
    p.add_argument("--configs", default="all", help=f"comma-separated names of {list(CONFIGS)}, or all")
    p.add_argument("--out", required=True, help="JSON file to write")
    args = p.parse_args(argv)
    names = list(CONFIGS) if args.configs == "all" else [c.strip() for c in args.configs.split(",")]
    bad = [n for n in names if n not in CONFIGS]
    if bad:
        raise ValueError(f"unknown configuration(s) {bad}; valid: {list(CONFIGS)}")
    base = ["evaluate", args.env_id, "--conditions", args.conditions, "--front-ends", args.front_ends,
            "--seeds", args.seeds, "--no-video"] + (["--weights", args.weights] if args.weights else [])
    folders = {}
    for name in names:
        folder = Path(args.runs) / args.env_id.split("/")[-1] / name
        folders[name] = folder
        cmd = [sys.executable, "-m", "uno_gym.cli", *base, *CONFIGS[name], "--out", str(folder)]
        print(f"{name}: uno-gym {' '.join(cmd[3:])}", flush=True)
        subprocess.run(cmd, check=True, cwd=ROOT)
    reference = episodes(folders[names[0]])
    result = {"env_id": args.env_id, "conditions": args.conditions.split(","), "front_ends": args.front_ends.split(","),
              "seeds": args.seeds, "reference": names[0], "fields": list(FIELDS),
              "configs": {n: compare(reference, episodes(folders[n])) for n in names[1:]}}
    for n, row in result["configs"].items():
        print(f"{n}: {row['identical']} of {row['episodes']} episodes agree with {names[0]} (success, steps; return "
              f"within {RETURN_RTOL:g}); largest return gap {row['max_return_gap']:.2g}")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    return result


if __name__ == "__main__":
    main()
