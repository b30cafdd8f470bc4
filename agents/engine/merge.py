"""Join two studies of the same grid and seeds that ran different front-ends into one, for one report.

A new front-end (a plugin, or the ``-cl`` ones) can be added to a committed study without re-running the
others: run it alone on the same environment, policy, conditions, episodes and base seed, then
``uno-gym study merge OLD NEW --out DIR`` and ``uno-gym study report DIR``. Every episode is a function of its
seed and the code; the merge refuses studies whose settings differ, and records both runs' config hashes.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from uno_gym.options import add_out
from uno_gym.provenance import write_json_atomic

MUST_MATCH = ("env_id", "episodes", "seed", "semantic_size", "env_kwargs", "weights")
"""Config fields two studies must share to be one paired study (with the policy hash and the conditions)."""


def merge_results(a: dict, b: dict) -> dict:
    """One results dict holding both studies' pairs; ValueError naming what differs."""
    ca, cb = a["config"], b["config"]
    diff = [k for k in MUST_MATCH if ca.get(k) != cb.get(k)]
    # studies from before the backend option ran the eager modules
    if ca.get("perception_backend", "eager") != cb.get("perception_backend", "eager"):
        diff.append("perception_backend")
    if a.get("policy_sha256") != b.get("policy_sha256"):
        diff.append("policy_sha256")
    if list(ca["conditions"]) != list(cb["conditions"]):
        diff.append("conditions")
    if diff:
        raise ValueError(f"the two studies differ in {diff}: not one paired study")
    shared = sorted(set(ca["front_ends"]) & set(cb["front_ends"]))
    if shared:
        raise ValueError(f"both studies ran front-ends {shared}; merge studies of different front-ends only")
    out = {k: v for k, v in a.items() if k not in ("comparisons", "pooled", "best_learned", "pairing", "rows", "run",
                                                    "seconds", "comparisons_a", "bootstrap")}
    out["config"] = {**ca, "front_ends": [*ca["front_ends"], *cb["front_ends"]]}
    out["pairs"] = {**a["pairs"], **b["pairs"]}
    out["reused"] = {**a.get("reused", {}), **b.get("reused", {})}
    plugins = list(dict.fromkeys([*a.get("plugins", ()), *b.get("plugins", ())]))  # both studies' plugins, once
    if plugins:
        out["plugins"] = plugins
    out["merged_from"] = [{"config_hash": r.get("config_hash"), "front_ends": list(r["config"]["front_ends"]),
                           "seconds": r.get("seconds")} for r in (a, b)]
    out["seconds"] = sum(float(r.get("seconds") or 0.0) for r in (a, b))
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``uno-gym study merge``."""
    p.add_argument("first", type=Path, help="a study directory (results.json, episodes.jsonl)")
    p.add_argument("second", type=Path, help="another study of the same grid with other front-ends")
    add_out(p, "directory of the merged study", type=Path, required=True)


def run(args: argparse.Namespace) -> int:
    """Entry point of ``uno-gym study merge``."""
    results = []
    for d in (args.first, args.second):
        path = d / "results.json"
        if not path.is_file():
            raise ValueError(f"no results.json in {d}")
        results.append(json.loads(path.read_text()))
    merged = merge_results(*results)
    args.out.mkdir(parents=True, exist_ok=True)
    lines = b"".join((d / "episodes.jsonl").read_bytes() for d in (args.first, args.second)
                     if (d / "episodes.jsonl").is_file())
    (args.out / "episodes.jsonl").write_bytes(lines)
    write_json_atomic(args.out / "results.json", merged)
    from uno_gym.agents.report.report import write_report

    write_report(merged, args.out)
    print(f"merged {len(merged['pairs'])} pairs into {args.out}")
    return 0
