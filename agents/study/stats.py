"""Statistics for the robustness study: Wilson intervals, exact McNemar and paired bootstrap over shared seeds.

Every front-end runs the same episode seeds, so front-ends are compared per seed (paired), never as
independent samples. Input is the study's ``results`` dict (``agents/evaluate.py``):
``results["pairs"]["<condition>|<front-end>"]`` holds the episodes of one pair, under ``"episodes"``
(a list) or, as ``evaluate.py`` writes today, ``"per_episode"``. Episodes are matched across front-ends
by ``"seed"``; older results without it by ``("seed_slot", "episode")`` and, failing that, by index
(``pairing_mode`` says which).

Reused measurements: a pair whose input does not depend on the condition (the oracle; the depth
expert under RGB-only corruptions) may be a copy of another condition's episodes, marked by
``pair["reused_from"] = "<condition>"``, ``episode["reused_from"] = "<condition>"`` or
``episode["reused"] = True``. Copies are one measurement: they never add to ``n``, to a Wilson
interval's sample size or to McNemar's discordant counts; in pooled scopes their outcome is simply
perfectly correlated across conditions, which the bootstrap over conditions already reflects.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from uno_gym import catalog
from uno_gym import conditions as cond_lib
from uno_gym.intervals import wilson_interval

"""The learned fusions ``best_learned`` chooses from (the better on the OOD mean; ties go to the first)."""
BEST_LEARNED = "best_learned"
N_BOOT = 10_000
"""Default bootstrap resamples."""
COMPARISON_KEYS: tuple[str, ...] = ("a", "b", "scope", "ratio", "ratio_ci95", "diff", "diff_ci95", "mcnemar_p", "n")
"""Keys of every entry ``comparisons`` returns."""


# ---------------------------------------------------------------------- intervals and tests
def mcnemar_p(b: int, c: int) -> float:
    """Exact two-sided McNemar p-value from the discordant counts (``binomtest(b, b + c)``); 1 when ``b + c == 0``."""
    if min(b, c) < 0 or int(b) != b or int(c) != c:
        raise ValueError(f"discordant counts must be non-negative integers, got b={b!r}, c={c!r}")
    if b + c == 0:
        return 1.0
    from scipy.stats import binomtest

    return float(min(1.0, binomtest(int(b), int(b + c), 0.5).pvalue))


def mcnemar_exact(a: Sequence[bool], b: Sequence[bool]) -> float:
    """Exact McNemar p-value of paired binary outcomes ``a[i]`` vs ``b[i]``."""
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    if a.shape != b.shape:
        raise ValueError(f"paired outcomes need equal shapes, got {a.shape} and {b.shape}")
    return mcnemar_p(int(np.sum(a & ~b)), int(np.sum(~a & b)))


def ratio(a: float, b: float) -> float:
    """``a / b`` for success rates; 1 when both are 0 (equal), ``inf`` when only ``b`` is 0."""
    if b > 0:
        return a / b
    return 1.0 if a == 0 else math.inf


def _ratios(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(b > 0, a / np.where(b > 0, b, 1.0), np.where(a > 0, np.inf, 1.0))


def paired_bootstrap(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None, n_boot: int = N_BOOT,
                     seed: int = 0) -> dict[str, Any]:
    """Paired bootstrap of the success difference ``mean(a) - mean(b)`` and ratio ``mean(a) / mean(b)``.

    ``a``/``b``: outcomes (0/1) per seed, shape (n_seeds,), or per (condition, seed), shape (n_conditions,
    n_seeds); ``mask`` marks the cells both arms have (default: all). Seeds, and for 2-D input conditions
    too, are resampled with replacement, independently (a crossed design: every condition runs the same
    seeds). Returns the point estimates and 2.5/97.5 percentile intervals (the lower/higher order
    statistics, so an infinite ratio stays infinite rather than becoming NaN).
    """
    a = np.atleast_2d(np.asarray(a, np.float64))
    b = np.atleast_2d(np.asarray(b, np.float64))
    m = np.ones_like(a, bool) if mask is None else np.atleast_2d(np.asarray(mask, bool))
    if not a.shape == b.shape == m.shape:
        raise ValueError(f"a, b and mask need one shape, got {a.shape}, {b.shape}, {m.shape}")
    if n_boot < 1:
        raise ValueError(f"n_boot must be positive, got {n_boot}")
    w = m.astype(np.float64)
    a, b = np.where(m, a, 0.0), np.where(m, b, 0.0)
    if w.sum() == 0:
        raise ValueError("no paired cells to compare")
    mean_a, mean_b = float((w * a).sum() / w.sum()), float((w * b).sum() / w.sum())
    k, n = a.shape
    rng = np.random.default_rng(seed)
    ck = _resample_counts(rng, k, n_boot) if k > 1 else np.ones((n_boot, 1))
    cn = _resample_counts(rng, n, n_boot)
    def weighted(x: np.ndarray) -> np.ndarray:  # sum over cells of (condition count * seed count * x), per draw
        return ((ck @ x) * cn).sum(axis=1)

    tot = weighted(w)
    keep = tot > 0  # a draw of only missing cells has no estimate
    ba = weighted(w * a)[keep] / tot[keep]
    bb = weighted(w * b)[keep] / tot[keep]
    diffs, ratios = ba - bb, _ratios(ba, bb)
    return {
        "diff": mean_a - mean_b, "diff_ci95": _interval(diffs),
        "ratio": ratio(mean_a, mean_b), "ratio_ci95": _interval(ratios),
        "mean_a": mean_a, "mean_b": mean_b, "n_boot": int(keep.sum()),
    }


def _resample_counts(rng: np.random.Generator, n: int, n_boot: int) -> np.ndarray:
    """(n_boot, n) float counts: how often each of ``n`` units is drawn in each resample with replacement."""
    idx = rng.integers(0, n, size=(n_boot, n)) + (np.arange(n_boot) * n)[:, None]
    return np.bincount(idx.ravel(), minlength=n_boot * n).reshape(n_boot, n).astype(np.float64)


def _interval(values: np.ndarray) -> list[float]:
    return [float(np.quantile(values, 0.025, method="lower")), float(np.quantile(values, 0.975, method="higher"))]


# ---------------------------------------------------------------------- the study's results
def condition_kind(name: str) -> str:
    """``"clean"``, ``"in_distribution"``, ``"ood"`` (per ``uno_gym.conditions``) or ``"unknown"`` for a condition.

    A schedule is OOD when any of its stages is not a training condition. ``fog_0`` is ``"clean"``
    (it is also in distribution).
    """
    try:
        stages = [c for _, c in cond_lib.stages(name)]
    except ValueError:
        return "unknown"
    if any(not c.in_distribution for c in stages):
        return "ood"
    if all(c.fog == 0 and c.corruption is None for c in stages):
        return "clean"
    return "in_distribution"


def _split_key(key: str, pair: dict) -> tuple[str, str]:
    cond, fe = pair.get("condition"), pair.get("front_end")
    if cond is None or fe is None:
        if "|" not in key:
            raise ValueError(f"pair key {key!r} is not '<condition>|<front-end>' and the pair names neither")
        c2, f2 = key.rsplit("|", 1)
        cond, fe = cond or c2, fe or f2
    return str(cond), str(fe)


def pair_episodes(pair: dict) -> list[dict]:
    """The per-episode records of one pair (``"episodes"`` when a list, else ``"per_episode"``)."""
    eps = pair.get("episodes")
    if isinstance(eps, list):
        return eps
    eps = pair.get("per_episode")
    return list(eps) if isinstance(eps, list) else []


def study_grid(results: dict) -> tuple[list[str], list[str], dict[tuple[str, str], dict]]:
    """Conditions and front-ends in first-seen order, and the pairs keyed by (condition, front-end)."""
    conds: list[str] = []
    fes: list[str] = []
    grid: dict[tuple[str, str], dict] = {}
    for key, pair in (results.get("pairs") or {}).items():
        cond, fe = _split_key(key, pair)
        grid[(cond, fe)] = pair
        if cond not in conds:
            conds.append(cond)
        if fe not in fes:
            fes.append(fe)
    return conds, fes, grid


def pairing_mode(results: dict) -> str:
    """How episodes are matched across front-ends: ``"seed"``, ``"slot"`` (seed_slot, episode) or ``"index"``."""
    eps = [e for p in (results.get("pairs") or {}).values() for e in pair_episodes(p)]
    if eps and all("seed" in e for e in eps):
        return "seed"
    if eps and all("seed_slot" in e and "episode" in e for e in eps):
        return "slot"
    return "index"


def _episode_key(ep: dict, i: int, mode: str) -> Any:
    if mode == "seed":
        return int(ep["seed"])
    if mode == "slot":
        return int(ep["seed_slot"]), int(ep["episode"])
    return i


def pair_source(pair: dict, condition: str) -> str:
    """The condition whose measurement this pair is (itself unless marked as reused)."""
    src = pair.get("reused_from")
    return str(src) if src else condition


def is_reused(pair: dict) -> bool:
    """Whether a pair (or any of its episodes) is marked as a copy of a condition-independent measurement."""
    return bool(pair.get("reused_from")) or any(e.get("reused") or e.get("reused_from") for e in pair_episodes(pair))


def outcomes(pair: dict, condition: str, mode: str) -> dict[Any, tuple[bool, str]]:
    """Episode key -> (success, measurement source) for one pair."""
    out: dict[Any, tuple[bool, str]] = {}
    src = pair_source(pair, condition)
    for i, ep in enumerate(pair_episodes(pair)):
        ep_src = src
        if ep.get("reused_from"):
            ep_src = str(ep["reused_from"])
        elif ep.get("reused"):
            ep_src = str(pair.get("reused_from") or "*reused*")
        out[_episode_key(ep, i, mode)] = (bool(ep["success"]), ep_src)
    return out


def scope_conditions(conds: Iterable[str]) -> dict[str, list[str]]:
    """Pooled scopes: ``"ood"`` and ``"clean"`` -> the conditions of ``conds`` that belong to them."""
    kinds = {c: condition_kind(c) for c in conds}
    return {"ood": [c for c, k in kinds.items() if k == "ood"], "clean": [c for c, k in kinds.items() if k == "clean"]}


def _arm_cells(results: dict, fe: str, conds: Sequence[str], mode: str, grid: dict) -> dict[tuple[str, Any], tuple]:
    cells = {}
    for c in conds:
        if (c, fe) in grid:
            for key, (s, src) in outcomes(grid[(c, fe)], c, mode).items():
                cells[(c, key)] = (s, src)
    return cells


def pooled_success(results: dict, front_end: str, conds: Sequence[str]) -> dict[str, Any] | None:
    """Success of one front-end pooled over ``conds``: the mean over (condition, episode) cells, with a Wilson
    interval whose sample size is the number of distinct measurements (reused copies count once)."""
    _, _, grid = study_grid(results)
    cells = _arm_cells(results, front_end, conds, pairing_mode(results), grid)
    if not cells:
        return None
    rate = float(np.mean([s for s, _ in cells.values()]))
    distinct = {(src, key) for (_, key), (_, src) in cells.items()}
    n = len(distinct)
    lo, hi = wilson_interval(rate * n, n)
    return {"success_rate": rate, "success_ci95": [lo, hi], "n": n, "cells": len(cells),
            "conditions": [c for c in conds if (c, front_end) in grid]}


def compare(results: dict, a: str, b: str, conds: Sequence[str], n_boot: int = N_BOOT, seed: int = 0
            ) -> dict[str, Any] | None:
    """Paired comparison of front-ends ``a`` and ``b`` over the episodes they share in ``conds`` (None if none).

    One condition: bootstrap over seeds. Several: over conditions and seeds. ``n`` and McNemar count each
    distinct (measurement of a, measurement of b, seed) unit once.
    """
    _, _, grid = study_grid(results)
    mode = pairing_mode(results)
    ca = _arm_cells(results, a, conds, mode, grid)
    cb = _arm_cells(results, b, conds, mode, grid)
    shared = [k for k in ca if k in cb]
    if not shared:
        return None
    rows = [c for c in conds if any(k[0] == c for k in shared)]
    cols = list(dict.fromkeys(k[1] for k in shared))
    ri, ci = {c: i for i, c in enumerate(rows)}, {k: j for j, k in enumerate(cols)}
    sa, sb, m = (np.zeros((len(rows), len(cols))) for _ in range(3))
    units: dict[tuple, tuple[bool, bool]] = {}
    for c, key in shared:
        (xa, src_a), (xb, src_b) = ca[(c, key)], cb[(c, key)]
        sa[ri[c], ci[key]], sb[ri[c], ci[key]], m[ri[c], ci[key]] = xa, xb, 1
        units.setdefault((src_a, src_b, key), (xa, xb))
    boot = paired_bootstrap(sa, sb, m.astype(bool), n_boot=n_boot, seed=seed)
    disc_b = sum(1 for xa, xb in units.values() if xa and not xb)
    disc_c = sum(1 for xa, xb in units.values() if xb and not xa)
    return {"ratio": boot["ratio"], "ratio_ci95": boot["ratio_ci95"], "diff": boot["diff"],
            "diff_ci95": boot["diff_ci95"], "mcnemar_p": mcnemar_p(disc_b, disc_c), "n": len(units),
            "mean_a": boot["mean_a"], "mean_b": boot["mean_b"], "discordant": [disc_b, disc_c]}


def best_learned(results: dict, candidates: Sequence[str] | None = None) -> str | None:
    """The better of ``candidates`` on pooled OOD success (all conditions if none is OOD); None if none ran."""
    candidates = catalog.learned_fusions() if candidates is None else candidates
    conds, fes, _ = study_grid(results)
    pool = scope_conditions(conds)["ood"] or conds
    best, best_rate = None, -1.0
    for fe in candidates:
        if fe in fes:
            s = pooled_success(results, fe, pool)
            if s is not None and s["success_rate"] > best_rate:
                best, best_rate = fe, s["success_rate"]
    return best


def comparisons(results: dict, a: str = catalog.HEADLINE, n_boot: int = N_BOOT, seed: int = 0,
                extra: bool = False) -> list[dict[str, Any]]:
    """Paired comparisons of ``a`` against every other front-end and ``"best_learned"``, pooled OOD, clean and
    per condition: a list of dicts with ``COMPARISON_KEYS`` (``extra`` adds means and discordant counts)."""
    conds, fes, _ = study_grid(results)
    if a not in fes:
        raise ValueError(f"front-end {a!r} is not in the results; valid: {fes}")
    scopes = {k: v for k, v in scope_conditions(conds).items() if v}
    scopes.update({c: [c] for c in conds})
    others = [(fe, fe) for fe in fes if fe != a]
    best = best_learned(results)
    if best is not None and best != a:
        others.insert(0, (BEST_LEARNED, best))  # the headline comparison first
    out = []
    for scope, scope_conds in scopes.items():
        for label, fe in others:
            r = compare(results, a, fe, scope_conds, n_boot=n_boot, seed=seed)
            if r is None:
                continue
            entry = {"a": a, "b": label, "scope": scope, **{k: r[k] for k in COMPARISON_KEYS[3:]}}
            if extra:
                entry.update(mean_a=r["mean_a"], mean_b=r["mean_b"], discordant=r["discordant"], b_front_end=fe)
            out.append(entry)
    return out
