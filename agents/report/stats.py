"""Statistics for the robustness study, with the episode seed (the scene) as the unit.

Every front-end runs the same episode seeds, so front-ends are compared per seed (paired), never as
independent samples. Input is the study's ``results`` dict (``agents/engine/run.py``):
``results["pairs"]["<condition>|<front-end>"]`` holds the episodes of one pair, under ``"episodes"``
(a list) or ``"per_episode"``. Episodes are matched across front-ends and conditions by their ``"seed"``
only; results whose episodes carry no seed cannot be paired and are refused (``ValueError``).

What is counted, per scope of a comparison (``compare``):

* **One condition**: the units are the seeds; ``n`` = seeds both arms ran. ``p``: exact McNemar on the
  discordant seeds (``binomtest(b, b + c)``); intervals: paired bootstrap over seeds.
* **Pooled (several conditions)**: the unit is still the seed. Per seed s, ``d_s`` = the mean over the
  scope's conditions of ``success(a) - success(b)``. ``p``: two-sided paired sign-flip permutation test of
  ``T = sum_s d_s`` (under H0 each ``d_s`` is symmetric about 0, so every sign pattern is equally likely):
  exact, by convolving the distribution of ``+-d_s`` on their common lattice (``d_s`` are fractions with the
  number of conditions as denominator), whenever that lattice is small, or by enumerating the ``2^m`` sign
  patterns when the ``m`` seeds with ``d_s != 0`` are at most ``EXACT_MAX_SEEDS``; else a seeded Monte-Carlo
  of ``N_PERM`` sign draws, ``p = (1 + hits) / (1 + draws)``. ``test`` names which. McNemar over
  (seed x condition) cells is never used: cells of one scene are not independent, and a reused arm's single
  outcome would be paired with many outcomes of the other arm. Intervals: paired bootstrap resampling seeds
  and, independently, conditions (a crossed design).

Reused measurements: a pair whose input does not depend on the condition (the oracle; the depth expert
under RGB-only corruptions) may be a copy of another condition's episodes, marked by
``pair["reused_from"] = "<condition>"``, ``episode["reused_from"] = "<condition>"`` or
``episode["reused"] = True``. In a comparison a copy enters every condition of its seed with its one
outcome, so it weighs in ``d_s`` like a measured cell but can never add seeds: the seed is the unit. For a
front-end's pooled success (``pooled_success``) the interval is a Wilson interval at the seed-clustered
effective sample size ``n_eff`` (see there), never at the count of cells or of distinct measurements.

This module is the one statistics core of the study report and of a protocol's endpoints (``endpoints``): the
sign-flip test (``sign_flip_test``, two-sided here, one-sided for a superiority endpoint), the seed resampling of
the bootstraps (``resample_counts``) and the best-learned rule (``best_learned``); condition kinds come from
``uno_gym.conditions``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from uno_gym import catalog
from uno_gym import conditions as cond_lib
from uno_gym.intervals import wilson_interval

BEST_LEARNED = "best_learned"
"""The label of the comparison against the best learned fusion (``best_learned``: the highest pooled OOD success;
a tie goes to the first listed candidate)."""
N_BOOT = 10_000
"""Default bootstrap resamples."""
N_PERM = 100_000
"""Sign draws of the Monte-Carlo sign-flip test (used only when the exact distribution is too large)."""
EXACT_MAX_SEEDS = 20
"""Up to this many seeds with a nonzero difference, the sign-flip test enumerates all ``2^m`` patterns."""
EXACT_MAX_WORK = 20_000_000
"""Largest (seeds x lattice width) for which the exact sign-flip distribution is computed by convolution."""
TEST_MCNEMAR = "exact McNemar"
TEST_SIGN_FLIP = "exact seed sign-flip permutation"
TEST_SIGN_FLIP_MC = "Monte-Carlo seed sign-flip permutation"
TEST_SIGN_FLIP_GREATER = "exact one-sided seed sign-flip permutation"
TEST_SIGN_FLIP_GREATER_MC = "Monte-Carlo one-sided seed sign-flip permutation"
SIGN_FLIP_TESTS: dict[str, tuple[str, str]] = {"two-sided": (TEST_SIGN_FLIP, TEST_SIGN_FLIP_MC),
                                               "greater": (TEST_SIGN_FLIP_GREATER, TEST_SIGN_FLIP_GREATER_MC)}
"""``sign_flip_test``'s alternatives -> the names of its (exact, Monte-Carlo) test."""
COMPARISON_KEYS: tuple[str, ...] = ("a", "b", "scope", "ratio", "ratio_ci95", "diff", "diff_ci95", "p", "test", "n",
                                    "n_conditions")
"""Keys of every entry ``comparisons`` returns: ``p`` from ``test``; ``n`` = seeds (the unit) both arms ran in
the scope; ``n_conditions`` = conditions pooled (1: a single condition, ``test`` is exact McNemar)."""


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


def sign_flip_test(numerators: Sequence[int], denominators: Sequence[int] | None = None, n_perm: int = N_PERM,
                   seed: int = 0, alternative: str = "two-sided") -> tuple[float, str]:
    """Paired sign-flip permutation test of per-unit differences ``d_s = numerators[s] / denominators[s]``.

    The statistic is ``T = sum_s d_s``; under H0 every ``d_s`` is symmetric about 0, so each of the ``2^m``
    sign patterns of the ``m`` nonzero ``d_s`` is equally likely. ``alternative``: ``"two-sided"``
    (``p = P(|T*| >= |T|)``, the study report) or ``"greater"`` (``p = P(T* >= T)``, a protocol's superiority
    endpoint). The ``d_s`` are exact fractions (default denominator 1), put on their common lattice
    ``1/lcm(denominators)`` as integers. Exact when ``m * lattice width <= EXACT_MAX_WORK`` (the null distribution
    by convolution) or ``m <= EXACT_MAX_SEEDS`` (all patterns enumerated); otherwise ``n_perm`` seeded random sign
    draws with ``p = (1 + hits) / (1 + n_perm)``. Returns ``(p, test name)`` (``SIGN_FLIP_TESTS``).
    """
    if alternative not in SIGN_FLIP_TESTS:
        raise ValueError(f"alternative must be one of {list(SIGN_FLIP_TESTS)}, got {alternative!r}")
    num = [int(x) for x in numerators]
    den = [1] * len(num) if denominators is None else [int(x) for x in denominators]
    if len(num) != len(den) or any(d <= 0 for d in den) or any(x != n for x, n in zip(num, numerators)):
        raise ValueError(f"need integer numerators and positive integer denominators of one length, got {numerators!r}, "
                         f"{denominators!r}")
    exact, monte_carlo = SIGN_FLIP_TESTS[alternative]
    two_sided = alternative == "two-sided"
    lattice = math.lcm(*den) if den else 1
    signed = [x * (lattice // d) for x, d in zip(num, den)]
    v = [abs(x) for x in signed if x != 0]
    t = abs(sum(signed)) if two_sided else sum(signed)
    if not v or (two_sided and t == 0):
        return 1.0, exact
    if len(v) * (2 * sum(v) + 1) <= EXACT_MAX_WORK:
        return _sign_flip_convolve(v, t, two_sided), exact
    if len(v) <= EXACT_MAX_SEEDS:
        return _sign_flip_enumerate(v, t, two_sided), exact
    if n_perm < 1:
        raise ValueError(f"n_perm must be positive, got {n_perm}")
    rng = np.random.default_rng(seed)
    va = np.asarray(v, np.float64)  # lattice integers: exact in float64 below 2^53
    hits, left = 0, n_perm
    while left:
        k = min(left, 10_000)
        draws = (rng.integers(0, 2, size=(k, len(v))) * 2 - 1) @ va
        hits += int(np.sum((np.abs(draws) if two_sided else draws) >= t))
        left -= k
    return (1 + hits) / (1 + n_perm), f"{monte_carlo} ({n_perm} draws)"


def _sign_flip_convolve(v: list[int], t: int, two_sided: bool) -> float:
    """Exact ``P(|sum_s +-v_s| >= t)`` (one-sided: ``P(sum_s +-v_s >= t)``) by convolving the sign distributions on
    the integer lattice."""
    total = sum(v)
    dist = np.zeros(2 * total + 1)
    dist[total] = 1.0  # index = value + total
    for x in v:
        new = np.zeros_like(dist)
        new[x:] += 0.5 * dist[:-x]
        new[:-x] += 0.5 * dist[x:]
        dist = new
    values = np.arange(-total, total + 1)
    return float(min(1.0, dist[(np.abs(values) if two_sided else values) >= t].sum()))


def _sign_flip_enumerate(v: list[int], t: int, two_sided: bool) -> float:
    """Exact ``P(|sum_s +-v_s| >= t)`` (one-sided: ``P(sum_s +-v_s >= t)``) over all ``2^m`` sign patterns (meet in
    the middle, integer arithmetic)."""
    def sums(x: list[int]) -> np.ndarray:
        k = len(x)
        signs = 1 - 2 * ((np.arange(2 ** k)[:, None] >> np.arange(k)) & 1)
        return signs @ np.asarray(x, np.int64) if k else np.zeros(1, np.int64)

    h = len(v) // 2
    left, right = sums(v[:h]), np.sort(sums(v[h:]))
    hits = len(right) - np.searchsorted(right, t - left, side="left")  # l + r >= t
    if two_sided:  # |l + r| >= t  <=>  r >= t - l  or  r <= -t - l  (disjoint, t > 0)
        hits = hits + np.searchsorted(right, -t - left, side="right")
    return float(min(1.0, int(hits.sum()) / 2 ** len(v)))


def ratio(a: float, b: float) -> float:
    """``a / b`` for success rates; 1 when both are 0 (equal), ``inf`` when only ``b`` is 0."""
    if b > 0:
        return a / b
    return 1.0 if a == 0 else math.inf


def ratio_array(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``ratio`` elementwise over bootstrap draws."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(b > 0, a / np.where(b > 0, b, 1.0), np.where(a > 0, np.inf, 1.0))


def paired_bootstrap(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None, n_boot: int = N_BOOT,
                     seed: int = 0) -> dict[str, Any]:
    """Paired bootstrap of the success difference ``mean(a) - mean(b)`` and ratio ``mean(a) / mean(b)``.

    ``a``/``b``: outcomes (0/1) per seed, shape (n_seeds,), or per (condition, seed), shape (n_conditions,
    n_seeds); ``mask`` marks the cells both arms have (default: all). Seeds, and for 2-D input conditions
    too, are resampled with replacement, independently (a crossed design: every condition runs the same
    seeds); a seed is drawn with all its conditions, so cells of one scene move together. Returns the point
    estimates and 2.5/97.5 percentile intervals (the lower/higher order statistics, so an infinite ratio
    stays infinite rather than becoming NaN).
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
    ck = resample_counts(rng, k, n_boot) if k > 1 else np.ones((n_boot, 1))
    cn = resample_counts(rng, n, n_boot)
    def weighted(x: np.ndarray) -> np.ndarray:  # sum over cells of (condition count * seed count * x), per draw
        return ((ck @ x) * cn).sum(axis=1)

    tot = weighted(w)
    keep = tot > 0  # a draw of only missing cells has no estimate
    ba = weighted(w * a)[keep] / tot[keep]
    bb = weighted(w * b)[keep] / tot[keep]
    diffs, ratios = ba - bb, ratio_array(ba, bb)
    return {
        "diff": mean_a - mean_b, "diff_ci95": interval95(diffs),
        "ratio": ratio(mean_a, mean_b), "ratio_ci95": interval95(ratios),
        "mean_a": mean_a, "mean_b": mean_b, "n_boot": int(keep.sum()),
    }


def resample_counts(rng: np.random.Generator, n: int, n_boot: int) -> np.ndarray:
    """(n_boot, n) float counts: how often each of ``n`` units is drawn in each resample with replacement.

    The one seed resampling of the study report (``paired_bootstrap``) and of a protocol's endpoints
    (``endpoints.analyse``): the same ``rng`` state gives the same draws, so intervals are reproducible per seed."""
    idx = rng.integers(0, n, size=(n_boot, n)) + (np.arange(n_boot) * n)[:, None]
    return np.bincount(idx.ravel(), minlength=n_boot * n).reshape(n_boot, n).astype(np.float64)


def interval95(values: np.ndarray) -> list[float]:
    """The 2.5/97.5 percentile interval of bootstrap draws, as the lower/higher order statistics (an infinite
    ratio stays infinite rather than becoming NaN)."""
    return [float(np.quantile(values, 0.025, method="lower")), float(np.quantile(values, 0.975, method="higher"))]


# ---------------------------------------------------------------------- the study's results
condition_kind = cond_lib.condition_kind
"""``"clean"``, ``"in_distribution"``, ``"ood"`` or ``"unknown"`` (``uno_gym.conditions.condition_kind``)."""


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


def check_seeds(results: dict) -> None:
    """Raise ``ValueError`` unless every episode record carries its ``"seed"`` (the only pairing there is)."""
    for key, pair in (results.get("pairs") or {}).items():
        for i, ep in enumerate(pair_episodes(pair)):
            if "seed" not in ep:
                raise ValueError(f"episode {i} of pair {key!r} has no 'seed': episodes are paired across front-ends "
                                 "by seed only; rerun the study with a current `uno-gym evaluate`")


def pair_source(pair: dict, condition: str) -> str:
    """The condition whose measurement this pair is (itself unless marked as reused)."""
    src = pair.get("reused_from")
    return str(src) if src else condition


def is_reused(pair: dict) -> bool:
    """Whether a pair (or any of its episodes) is marked as a copy of a condition-independent measurement."""
    return bool(pair.get("reused_from")) or any(e.get("reused") or e.get("reused_from") for e in pair_episodes(pair))


def outcomes(pair: dict, condition: str) -> dict[int, tuple[bool, str]]:
    """Episode seed -> (success, measurement source) for one pair."""
    out: dict[int, tuple[bool, str]] = {}
    src = pair_source(pair, condition)
    for i, ep in enumerate(pair_episodes(pair)):
        if "seed" not in ep:
            raise ValueError(f"episode {i} of {condition}|{pair.get('front_end')} has no 'seed': episodes are paired "
                             "by seed only")
        ep_src = src
        if ep.get("reused_from"):
            ep_src = str(ep["reused_from"])
        elif ep.get("reused"):
            ep_src = str(pair.get("reused_from") or "*reused*")
        out[int(ep["seed"])] = (bool(ep["success"]), ep_src)
    return out


def scope_conditions(conds: Iterable[str]) -> dict[str, list[str]]:
    """Pooled scopes: ``"ood"`` and ``"clean"`` -> the conditions of ``conds`` that belong to them."""
    kinds = {c: condition_kind(c) for c in conds}
    return {"ood": [c for c, k in kinds.items() if k == "ood"], "clean": [c for c, k in kinds.items() if k == "clean"]}


def _arm_cells(fe: str, conds: Sequence[str], grid: dict) -> dict[tuple[str, int], tuple[bool, str]]:
    """(condition, seed) -> (success, measurement source) of one front-end over ``conds``."""
    cells = {}
    for c in conds:
        if (c, fe) in grid:
            for s, rec in outcomes(grid[(c, fe)], c).items():
                cells[(c, s)] = rec
    return cells


def pooled_success(results: dict, front_end: str, conds: Sequence[str]) -> dict[str, Any] | None:
    """Success of one front-end pooled over ``conds`` (None if it ran none of them), the seed as the unit.

    ``success_rate``: the mean over (condition, seed) cells (conditions weigh equally on a full grid).
    ``success_ci95``: Wilson interval at the seed-clustered effective sample size ``n_eff = p(1-p) / V``,
    where ``V = sum_s n_s^2 (m_s - p)^2 / N^2`` is the cluster-robust variance of the pooled mean over seeds
    (``m_s``, ``n_s``: seed s's mean and cell count, ``N`` cells), so outcomes of one scene across conditions
    are never taken as independent. ``n_eff`` is clipped to [``N^2 / sum_s n_s^2`` (= seeds on a full grid:
    every cell of a scene identical), ``n_kish``], where ``n_kish = 1 / sum_j w_j^2`` over the distinct
    measurements j (a reused copy adds its cell weight to its source's ``w_j``): the effective n if distinct
    measurements were independent. A fully reused arm (the oracle) therefore gets ``n_eff`` = seeds; when
    ``p`` is 0 or 1 (no variance to estimate a design effect from) ``n_eff = n_kish``.
    Also returned: ``n_seeds``, ``measurements`` (distinct), ``cells``, ``n_kish``, ``conditions``.
    """
    _, _, grid = study_grid(results)
    cells = _arm_cells(front_end, conds, grid)
    if not cells:
        return None
    x = np.array([float(s) for s, _ in cells.values()])
    big_n, rate = len(x), float(x.mean())
    per_seed: dict[int, list[float]] = {}
    weight: dict[tuple[str, int], int] = {}
    for (_, seed), (s, src) in cells.items():
        per_seed.setdefault(seed, []).append(float(s))
        weight[(src, seed)] = weight.get((src, seed), 0) + 1
    n_s = np.array([len(v) for v in per_seed.values()], np.float64)
    m_s = np.array([np.mean(v) for v in per_seed.values()])
    n_kish = big_n**2 / float(sum(w * w for w in weight.values()))
    n_floor = min(n_kish, big_n**2 / float((n_s**2).sum()))
    var = float((n_s**2 * (m_s - rate) ** 2).sum()) / big_n**2
    n_eff = rate * (1 - rate) / var if var > 0 and 0 < rate < 1 else n_kish
    n_eff = float(min(n_kish, max(n_floor, n_eff)))
    lo, hi = wilson_interval(rate * n_eff, n_eff)
    return {"success_rate": rate, "success_ci95": [lo, hi], "n_eff": n_eff, "n_seeds": len(per_seed),
            "measurements": len(weight), "n_kish": n_kish, "cells": big_n,
            "conditions": [c for c in conds if (c, front_end) in grid]}


def compare(results: dict, a: str, b: str, conds: Sequence[str], n_boot: int = N_BOOT, seed: int = 0,
            n_perm: int = N_PERM) -> dict[str, Any] | None:
    """Paired comparison of front-ends ``a`` and ``b`` over the (condition, seed) cells both have in ``conds``.

    None if they share none. The seed is the unit: ``n`` = seeds shared. One condition: exact McNemar on
    the discordant seeds, bootstrap over seeds. Several: the seed sign-flip permutation test of the per-seed
    mean differences (``sign_flip_test``; Monte-Carlo draws seeded by ``seed``) and the bootstrap over seeds
    and conditions. ``seeds_better`` = [seeds where a's per-seed mean is higher, seeds where b's is] (the
    discordant counts for one condition).
    """
    _, _, grid = study_grid(results)
    ca = _arm_cells(a, conds, grid)
    cb = _arm_cells(b, conds, grid)
    shared = [k for k in ca if k in cb]
    if not shared:
        return None
    rows = [c for c in conds if any(k[0] == c for k in shared)]
    cols = sorted({k[1] for k in shared})
    ri, ci = {c: i for i, c in enumerate(rows)}, {k: j for j, k in enumerate(cols)}
    sa, sb, m = (np.zeros((len(rows), len(cols))) for _ in range(3))
    for c, s in shared:
        sa[ri[c], ci[s]], sb[ri[c], ci[s]], m[ri[c], ci[s]] = ca[(c, s)][0], cb[(c, s)][0], 1
    boot = paired_bootstrap(sa, sb, m.astype(bool), n_boot=n_boot, seed=seed)
    num = np.rint(((sa - sb) * m).sum(axis=0)).astype(int)  # per seed: sum over conditions of a - b
    den = np.rint(m.sum(axis=0)).astype(int)
    better = [int((num > 0).sum()), int((num < 0).sum())]
    if len(rows) == 1:
        p, test = mcnemar_p(*better), TEST_MCNEMAR
    else:
        p, test = sign_flip_test(num, den, n_perm=n_perm, seed=seed)
    return {"ratio": boot["ratio"], "ratio_ci95": boot["ratio_ci95"], "diff": boot["diff"],
            "diff_ci95": boot["diff_ci95"], "p": p, "test": test, "n": len(cols), "n_conditions": len(rows),
            "cells": len(shared), "mean_a": boot["mean_a"], "mean_b": boot["mean_b"], "seeds_better": better}


def best_learned(results: dict, candidates: Sequence[str] | None = None,
                 conds: Sequence[str] | None = None) -> str | None:
    """The best learned fusion: the candidate with the highest pooled success (``pooled_success``) over ``conds``; a
    tie goes to the first listed candidate. None if no candidate ran any of ``conds``.

    The one rule of the study report and of a protocol (``endpoints.evaluate_endpoints`` passes the protocol's
    candidates and its OOD scope). Defaults: ``candidates`` = ``catalog.best_learned_candidates()`` (``ssma``
    before ``fusenet``, plugins last: the order protocol v1 declares); ``conds`` = the results' OOD
    conditions (all of them if none is OOD). Rates closer than 1e-12 are a tie.
    """
    candidates = catalog.best_learned_candidates() if candidates is None else candidates
    if conds is None:
        all_conds = study_grid(results)[0]
        conds = scope_conditions(all_conds)["ood"] or all_conds
    best, best_rate = None, -1.0
    for fe in candidates:
        s = pooled_success(results, fe, conds)
        if s is not None and s["success_rate"] > best_rate + 1e-12:
            best, best_rate = fe, s["success_rate"]
    return best


def comparisons(results: dict, a: str = catalog.HEADLINE, n_boot: int = N_BOOT, seed: int = 0,
                extra: bool = False, n_perm: int = N_PERM) -> list[dict[str, Any]]:
    """Paired comparisons of ``a`` against every other front-end and ``"best_learned"``, pooled OOD, clean and
    per condition: a list of dicts with ``COMPARISON_KEYS`` (``extra`` adds means, cells and ``seeds_better``)."""
    check_seeds(results)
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
            r = compare(results, a, fe, scope_conds, n_boot=n_boot, seed=seed, n_perm=n_perm)
            if r is None:
                continue
            entry = {"a": a, "b": label, "scope": scope, **{k: r[k] for k in COMPARISON_KEYS[3:]}}
            if extra:
                entry.update(mean_a=r["mean_a"], mean_b=r["mean_b"], cells=r["cells"], seeds_better=r["seeds_better"],
                             b_front_end=fe)
            out.append(entry)
    return out
