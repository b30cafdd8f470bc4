"""Choose the ``-gd`` front-ends' relative link power k by closed-loop validation episodes.

The ``-gd`` front-ends (``uno-gd``, ``uno++-gd``; not in the paper) weight each expert's Noisy-Or link by
``(δ_i / max_j δ_j)^k`` on top of the in-loop statistics of the ``-cl`` ones. k is what the robot needs when
a sensor fails, so it is chosen on the task itself: the shipped policy drives ``uno++-gd`` with each candidate
k on policy-validation seeds (never a study seed) under the validation degradations and the validation sensor
failures (``catalog.VALIDATION_DEGRADATIONS`` + ``catalog.VALIDATION_SENSOR_FAILURES``, disjoint from every
study condition and schedule stage) and under the training conditions (fog 0 and 50). No study condition,
seed or result enters. The choice and its table go into ``calibration_loop.json``. The same job chooses k of
every link type with ``chooser="link"`` on its front-end with ``Link(choose=True)`` (``--front-end``, e.g.
``uno++-gdc``); the links' maths is ``uno_gym.links``.

``uno-gym calibrate link uno_gym/Drive-v0 --out results/weights/drive`` (a copy of the shipped weights with k
written in; the candidates' study in ``results/weights/drive/link_study``)
"""

from __future__ import annotations

import argparse
from pathlib import Path

from uno_gym import catalog, plugins
from uno_gym.options import add_env, add_out, add_resume, add_seeds, add_weights
from uno_gym.provenance import command_line

CANDIDATES: tuple[float, ...] = (0.0, 2.0, 6.0, 20.0)
"""Relative link powers tried (0: the fusion of ``uno++-cl`` without its link; 20: nearly a hard choice)."""
FRONT_END = "uno++-gd"
"""The default front-end whose k is chosen (``uno-gd`` uses the same k)."""


def link_keys() -> dict[str, str]:
    """Front-ends whose k this job chooses (``Link(choose=True)`` in the catalogue) -> their link type's key stem in
    ``calibration_loop.json`` (``<stem>_power`` holds k, ``<stem>_selection`` the table) and in the weights'
    manifest (the command)."""
    return {name: kind.stem for name, kind in catalog.chosen_links().items()}


LINK_KEYS: dict[str, str] = link_keys()
"""``link_keys()`` of the built-in catalogue at import (the front-ends with ``Link(choose=True)``)."""
PLUGIN = "uno_gym.agents.calibrate.link_candidates"
"""The plugin module that registers the candidates, imported by every study worker too."""
IN_DIST_SLACK = 0.95
"""A candidate is eligible if its in-distribution success is at least this fraction of k = 0's."""


def candidate_name(k: float, front_end: str = FRONT_END) -> str:
    """The plugin front-end name of ``front_end``'s candidate ``k`` (registered by ``link_candidates``)."""
    return f"{front_end}-k{k:g}"


def check_front_end(name: str) -> str:
    """``name`` if its k is chosen here, else ValueError naming the valid ones."""
    keys = link_keys()
    if name not in keys:
        raise ValueError(f"choose-link chooses k for {list(keys)}, not {name!r}")
    return name


def validation_conditions() -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The conditions of the choice: (training fogs, validation degradations + validation sensor failures)."""
    from uno_gym import conditions as cond_lib

    return (tuple(c.name for c in cond_lib.TRAIN_CONDITIONS),
            (*catalog.VALIDATION_DEGRADATIONS, *catalog.VALIDATION_SENSOR_FAILURES))


def success_table(results: dict) -> dict[str, dict[str, float]]:
    """front-end -> condition -> success rate, from a study's results."""
    table: dict[str, dict[str, list[bool]]] = {}
    for pair in results["pairs"].values():
        for e in pair["episodes"]:
            table.setdefault(e["front_end"], {}).setdefault(e["condition"], []).append(bool(e["success"]))
    return {fe: {c: sum(v) / len(v) for c, v in per.items()} for fe, per in table.items()}


def choose(table: dict[str, dict[str, float]], candidates: tuple[float, ...], in_dist: tuple[str, ...],
           validation: tuple[str, ...], front_end: str = FRONT_END) -> tuple[float, dict]:
    """The k with the best mean success over ``validation`` among those whose mean in-distribution success is at
    least ``IN_DIST_SLACK`` times k = 0's (ties: the smaller k); returns it with a per-candidate summary."""
    summary = {}
    for k in candidates:
        row = table[candidate_name(k, front_end)]
        summary[f"{k:g}"] = {"in_distribution": sum(row[c] for c in in_dist) / len(in_dist),
                             "validation": sum(row[c] for c in validation) / len(validation)}
    base = summary[f"{candidates[0]:g}"]["in_distribution"]
    eligible = [k for k in candidates if summary[f"{k:g}"]["in_distribution"] >= IN_DIST_SLACK * base - 1e-12]
    best = max(eligible, key=lambda k: (round(summary[f"{k:g}"]["validation"], 9), -k))
    return float(best), summary


def write_choice(weights: Path, k: float, selection: dict, front_end: str = FRONT_END) -> Path:
    """Add ``front_end``'s k (``<stem>_power``, its link type's stem: ``relative_link_power`` for ``uno++-gd``) and
    its selection record to ``calibration_loop.json`` (and its sha256 to the weights' manifest)."""
    from uno_gym.perception import loop_calibration

    stem = link_keys()[check_front_end(front_end)]
    missing = (f"{loop_calibration.path_of(weights)} is missing: run `uno-gym calibrate loop` first (the -gd "
               "front-ends build on it)")
    return loop_calibration.update(weights, {f"{stem}_power": float(k), f"{stem}_selection": selection},
                                   command=selection.get("command"), key=stem, missing=missing)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``uno-gym calibrate link``."""
    block = catalog.seed_block("policy_validation")
    add_env(p)
    p.add_argument("--front-end", default=FRONT_END, help=f"whose k to choose: one of {list(LINK_KEYS)}")
    add_seeds(p, range(block.start + 100, block.start + 108), "episode seeds A-B per (candidate, condition), inside "
              f"the policy-validation block {block.start}..{block.stop - 1}")
    p.add_argument("--workers", type=int, default=0, help="study workers (0: all cores)")
    add_weights(p, "input weights directory, with calibration_loop.json (default: the shipped weights of the "
                "environment; never written)")
    add_out(p, "new weights folder: a copy of --weights whose calibration_loop.json gets k, with the candidates' study "
            "(results, episodes) in OUT/link_study", required=True)
    add_resume(p, "continue an interrupted candidates' study in OUT/link_study (--no-resume starts over)")


def run(args: argparse.Namespace) -> int:
    """Entry point of ``uno-gym calibrate link``."""
    from uno_gym.agents.engine.run import EvalConfig, run_study
    from uno_gym.options import new_weights_folder

    entry = catalog.env_entry(args.env_id)
    front_end = check_front_end(args.front_end)
    block = catalog.seed_block("policy_validation")
    seed, episodes = args.seeds.start, len(args.seeds)
    if seed not in block or args.seeds[-1] not in block:
        raise ValueError(f"seeds {seed}..{args.seeds[-1]} leave the policy-validation block "
                         f"{block.start}..{block.stop - 1}")
    weights = new_weights_folder(args.weights, args.out, entry.id)
    study = weights / "link_study"
    plugins.load_plugins(PLUGIN)  # remembered, so every worker registers the candidates too
    train, validation = validation_conditions()
    conds = (*train, *validation)
    names = tuple(candidate_name(k, front_end) for k in CANDIDATES)
    cfg = EvalConfig(env_id=entry.id, episodes=episodes, conditions=conds, front_ends=names, seed=seed,
                     workers=args.workers, video=False, weights=args.weights)
    results = run_study(cfg, study, resume=args.resume)
    table = success_table(results)
    k, summary = choose(table, CANDIDATES, train, validation, front_end)
    selection = {"rule": choose.__doc__.split("\n\n")[0].replace("\n", " ").replace("``", ""),
                 "front_end": front_end, "candidates": list(CANDIDATES), "chosen": k, "summary": summary,
                 "success": {f"{c:g}": table[candidate_name(c, front_end)] for c in CANDIDATES},
                 "episodes": episodes, "seeds": [seed, args.seeds[-1]],
                 "conditions": list(conds), "study": str(study),
                 "command": command_line()}
    path = write_choice(weights, k, selection, front_end)
    print(f"{front_end}: link power k = {k:g} (wrote {path})")
    for c in CANDIDATES:
        s = summary[f"{c:g}"]
        print(f"  k = {c:>4g}: in distribution {s['in_distribution']:.3f}, validation {s['validation']:.3f}")
    return 0
