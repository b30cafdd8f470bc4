"""The spread of the perception figures over training seeds: the shipped network's figure with its scene-bootstrap
interval beside the mean and range over every training seed evaluated on the same test split.

Scene intervals say how much a figure would move on other test scenes; the seed spread says how much it would move
if the same recipe were trained again. Both are needed before a difference between front-ends means anything.
Seeds that lack a front-end (a calibration fitted only for the shipped seed) give it no spread, and the table says
how many seeds each figure rests on.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from uno_gym import catalog
from uno_gym import conditions as cond_lib
from uno_gym.provenance import write_json_atomic

from .tables import best_learned, label, methods

SCOPES = ("in_dist_average", "ood_average", "average")
"""The averages given a spread (each condition's figure gets one too)."""


def _scope_conditions(results: dict) -> dict[str, list[str]]:
    conds = results["conditions"]
    ind = [c for c in conds if cond_lib.resolve(c).in_distribution]
    return {"in_dist_average": ind, "ood_average": [c for c in conds if c not in ind], "average": list(conds)}


def figure(results: dict, method: str, key: str) -> float | None:
    """One method's mIoU under a condition or over a scope (None where the results lack the method)."""
    scopes = _scope_conditions(results)
    conds = scopes.get(key, [key])
    vals = [results["miou"][c].get(method) for c in conds]
    return None if not conds or any(v is None for v in vals) else float(np.mean(vals))


def headline_ratio(results: dict) -> float | None:
    """UNO++'s OOD mean over the best learned fusion's (``tables.best_learned`` on that mean), as the tables give it."""
    ours = figure(results, catalog.HEADLINE, "ood_average")
    if ours is None:
        return None
    return ours / figure(results, best_learned(results, _scope_conditions(results)["ood_average"]), "ood_average")


def _interval(results: dict, method: str, key: str) -> list[float] | None:
    if key in SCOPES:
        return (results.get("intervals", {}).get(key) or {}).get(method)
    return (results.get("miou_ci95", {}).get(key) or {}).get(method)


def _stats(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"mean": None, "min": None, "max": None}
    return {"mean": float(np.mean(values)), "min": float(min(values)), "max": float(max(values))}


def training_spread(shipped: dict, others: list[dict]) -> dict[str, Any]:
    """The spread of every figure of ``shipped`` (the evaluation of the shipped weights) over it and ``others``
    (evaluations of the same recipe's other training seeds on the same test split). ValueError if they differ in
    environment, conditions or seed, or share a training seed."""
    runs = [shipped, *others]
    for r in others:
        if r["env_id"] != shipped["env_id"] or r["conditions"] != shipped["conditions"]:
            raise ValueError(f"a seed's evaluation ({r['env_id']}, {len(r['conditions'])} conditions) is not on the "
                             f"shipped one's grid ({shipped['env_id']}, {len(shipped['conditions'])} conditions)")
    seeds = [(r.get("weights") or {}).get("training_seed") for r in runs]
    if None in seeds:
        raise ValueError("every evaluation must record its training seed (results['weights']['training_seed']; "
                         "evaluations made before it was recorded: rerun uno-gym perception eval)")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"the evaluations share a training seed: {seeds}")
    keys = [*shipped["conditions"], *SCOPES]
    table: dict[str, dict] = {}
    for m in methods(shipped):
        table[m] = {}
        for k in keys:
            per_seed = {str(s): v for s, r in zip(seeds, runs) if (v := figure(r, m, k)) is not None}
            table[m][k] = {"shipped": figure(shipped, m, k), "ci95": _interval(shipped, m, k), "seeds": per_seed,
                           **_stats(list(per_seed.values()))}
    ratios = {str(s): v for s, r in zip(seeds, runs) if (v := headline_ratio(r)) is not None}
    return {"env_id": shipped["env_id"], "training_seeds": seeds, "shipped_seed": seeds[0], "conditions": keys[:-3],
            "miou": table, "headline_ratio": {"name": f"{catalog.HEADLINE} / best learned fusion (OOD mean)",
                                              "shipped": headline_ratio(shipped),
                                              "ci95": (shipped.get("intervals", {}).get("headline_ratio") or {})
                                              .get("ood_average"), "seeds": ratios,
                                              **_stats(list(ratios.values()))}}


def _cell(f: dict, digits: int = 1) -> str:
    if f["shipped"] is None:
        return "n/a"
    ci = f" [{f['ci95'][0]:.{digits}f}, {f['ci95'][1]:.{digits}f}]" if f.get("ci95") else ""
    n = len(f["seeds"])
    spread = (f"{f['mean']:.{digits}f} ({f['min']:.{digits}f}-{f['max']:.{digits}f})" if n > 1
              else "shipped seed only")
    return f"{f['shipped']:.{digits}f}{ci}; {spread}" + (f", {n} seeds" if n > 1 else "")


def _per_condition(f: dict) -> str:
    n = len(f["seeds"])
    return ("n/a" if not n else f"{f['mean']:.1f} (seed {next(iter(f['seeds']))} only)" if n == 1
            else f"{f['mean']:.1f} ({f['min']:.1f}-{f['max']:.1f})")


def render_markdown(spread: dict) -> str:
    """spread.md: per method the shipped figure [scene interval]; mean (min-max) over the training seeds."""
    seeds = ", ".join(map(str, spread["training_seeds"]))
    lines = [f"# Perception on {spread['env_id']}: the shipped weights and the spread over training seeds", "",
             f"Each cell: the shipped network (training seed {spread['shipped_seed']}) [95 % scene-bootstrap interval]; "
             f"then the mean (min-max) over training seeds {seeds}, each trained by the same recipe and evaluated on "
             "the same test split. mIoU %.", "",
             "| method | in distribution | OOD mean | all conditions |", "|---|---|---|---|"]
    for m, row in spread["miou"].items():
        lines.append(f"| {label(m)} | " + " | ".join(_cell(row[k]) for k in SCOPES) + " |")
    h = spread["headline_ratio"]
    if h.get("shipped") is not None and h.get("mean") is not None:
        ci = f" [{h['ci95'][0]:.2f}, {h['ci95'][1]:.2f}]" if h.get("ci95") else ""
        lines += ["", f"{h['name']}: {h['shipped']:.2f}{ci} for the shipped seed; over the training seeds "
                      f"{h['mean']:.2f} ({h['min']:.2f}-{h['max']:.2f})."]
    conds = spread["conditions"]
    lines += ["", "Per condition, mean (min-max) over the training seeds:", "",
              "| method | " + " | ".join(conds) + " |", "|---|" + "---|" * len(conds)]
    for m, row in spread["miou"].items():
        lines.append(f"| {label(m)} | " + " | ".join(_per_condition(row[c]) for c in conds) + " |")
    return "\n".join(lines) + "\n"


def write_spread(results_dir: str | Path, seed_dirs: list[str | Path]) -> dict:
    """spread.json and spread.md in ``results_dir`` (the shipped weights' evaluation) from the evaluations in
    ``seed_dirs``."""
    def load(d: str | Path) -> dict:
        path = Path(d) / "results.json"
        if not path.is_file():
            raise ValueError(f"no results.json in {d}; give the directories `uno-gym perception eval --out` wrote")
        return json.loads(path.read_text())

    spread = training_spread(load(results_dir), [load(d) for d in seed_dirs])
    write_json_atomic(Path(results_dir) / "spread.json", spread)
    (Path(results_dir) / "spread.md").write_text(render_markdown(spread))
    return spread
