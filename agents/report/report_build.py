"""A study's report as numbers: per-pair rows, pooled success, the best learned fusion, the paired comparisons
(``stats``) and the graceful-degradation rows, added to a copy of its results (``build_report``).

Part of ``uno_gym.agents.report.report``, which re-exports the public names; Markdown is ``report_markdown``,
figures ``report_figures``.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from uno_gym import catalog
from uno_gym import conditions as cond_lib
from uno_gym.agents.report import stats

log = logging.getLogger("uno_gym.agents.report.report")  # one logger for every part of the report

__all__ = ["DEGRADATION_SHARE", "build_report", "degradation_rows", "pair_rows"]


def _mean(values: list[float]) -> float:
    return float(np.mean(values)) if values else math.nan


def pair_rows(results: dict) -> list[dict[str, Any]]:
    """One row per (condition, front-end): episodes, successes, success rate + Wilson 95%, collision, return, reuse."""
    rows = []
    for (cond, fe), pair in stats.study_grid(results)[2].items():
        eps = stats.pair_episodes(pair)
        if eps:
            n = len(eps)
            k = sum(bool(e["success"]) for e in eps)
            rate, coll = k / n, _mean([float(bool(e.get("collision", False))) for e in eps])
            ret = _mean([float(e["return"]) for e in eps if "return" in e])
        else:  # a summary without per-episode records
            n = int(pair["episodes"]) if isinstance(pair.get("episodes"), (int, float)) else 0
            rate = float(pair.get("success_rate", math.nan))
            k = round(rate * n) if n and math.isfinite(rate) else 0
            coll, ret = float(pair.get("collision_rate", math.nan)), float(pair.get("mean_return", math.nan))
        lo, hi = stats.wilson_interval(k, n)
        rows.append({"condition": cond, "front_end": fe, "kind": stats.condition_kind(cond), "episodes": n,
                     "successes": k, "success_rate": rate if n else math.nan, "success_ci95": [lo, hi],
                     "collision_rate": coll, "mean_return": ret, "reused": stats.is_reused(pair),
                     "reused_from": pair.get("reused_from")})
    return rows


def build_report(results: dict, a: str = catalog.HEADLINE, n_boot: int = stats.N_BOOT, seed: int = 0) -> dict[str, Any]:
    """A shallow copy of ``results`` with ``rows``, ``pooled``, ``best_learned`` and ``comparisons`` added (each
    left out, with a warning, if it cannot be computed: results without per-episode seeds cannot be paired)."""
    out = dict(results)
    out.pop("pairing", None)  # older reports named a pairing mode; there is only pairing by seed
    out["rows"] = _guard("per-pair rows", lambda: pair_rows(results), [])
    conds, fes, _ = stats.study_grid(results)
    scopes = stats.scope_conditions(conds)

    def pooled() -> dict:
        return {scope: {fe: s for fe in fes if (s := stats.pooled_success(results, fe, cs)) is not None}
                for scope, cs in scopes.items() if cs}

    out["pooled"] = _guard("pooled success", pooled, {})
    # the protocol's rule (a tie goes to the first listed) in catalog.best_learned_candidates() order: ssma, fusenet
    out["best_learned"] = _guard("best learned fusion",
                                 lambda: stats.best_learned(results, catalog.best_learned_candidates()), None)
    if a in fes:
        out["comparisons"] = _guard("paired comparisons",
                                    lambda: stats.comparisons(results, a=a, n_boot=n_boot, seed=seed), [])
    else:
        log.warning("no %r front-end in the results (have %s): no paired comparisons", a, fes)
        out["comparisons"] = []
    out["comparisons_a"] = a
    out["bootstrap"] = {"resamples": int(n_boot), "seed": int(seed)}
    return out


def _guard(what: str, fn: Callable[[], Any], default: Any = None) -> Any:
    try:
        return fn()
    except Exception:  # reporting must never fail a finished run
        log.warning("report: %s failed; continuing without it", what, exc_info=True)
        return default


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None  # strict JSON: inf/NaN become null
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, Path):
        return str(x)
    return x


def _env_name(results: dict) -> str:
    env_id = (results.get("config") or {}).get("env_id") or "study"
    return str(env_id).split("/")[-1]


def _order(report: dict) -> tuple[list[str], list[str]]:
    conds, fes, _ = stats.study_grid(report)
    rank = {"clean": 0, "in_distribution": 1, "ood": 2, "unknown": 3}
    conds = sorted(conds, key=lambda c: (rank[stats.condition_kind(c)], conds.index(c)))
    return conds, fes


def _row_map(report: dict) -> dict[tuple[str, str], dict]:
    return {(r["condition"], r["front_end"]): r for r in report.get("rows") or []}


DEGRADATION_SHARE = 0.9
"""Graceful degradation: success at least this fraction of the better single expert's under a one-sensor failure."""


def degradation_rows(report: dict, subject: str, reference: str = catalog.HEADLINE) -> list[dict]:
    """Per OOD condition that degrades one sensor: success of each single expert, ``reference`` and ``subject``,
    and whether ``subject`` reaches ``DEGRADATION_SHARE`` of the better single expert and ``reference``.
    Empty unless the study has ``rgb``, ``depth``, ``subject`` and ``reference``."""
    conds, fes = _order(report)
    if not {"rgb", "depth", subject, reference} <= set(fes) or subject == reference:
        return []
    rows = _row_map(report)
    out = []
    for cond in conds:
        sensors = cond_lib.degraded_sensors(cond) if stats.condition_kind(cond) == "ood" else ()
        sensor = sensors[0] if len(sensors) == 1 else None
        rate = {fe: rows[(cond, fe)]["success_rate"] for fe in ("rgb", "depth", subject, reference)
                if (cond, fe) in rows}
        if sensor is None or len(rate) < 4:
            continue
        best = max(rate["rgb"], rate["depth"])
        out.append({"condition": cond, "sensor": sensor, "rgb": rate["rgb"], "depth": rate["depth"],
                    "reference": rate[reference], "subject": rate[subject],
                    "share_of_best_single": rate[subject] / best if best > 0 else math.nan,
                    "meets_share": rate[subject] >= DEGRADATION_SHARE * best - 1e-12,
                    "meets_reference": rate[subject] >= rate[reference] - 1e-12})
    return out
