"""The declared endpoints of a protocol, evaluated on a study's results exactly as the protocol states them.

Every endpoint is paired by seed (the scene), the unit: per seed ``s`` the outcomes of ``a`` and ``b`` over the
endpoint's conditions give sums ``A_s``, ``B_s`` over ``n_s`` cells. A reused, condition-independent measurement
(the oracle) enters each condition of its seed with its one outcome, as in ``stats.compare``; it never adds seeds.

* **superiority** (``a`` above ``b``): one-sided sign-flip permutation test of ``T = sum_s d_s``, ``d_s = (A_s -
  B_s) / n_s`` (``p = P(T* >= T)`` over the ``2^m`` equally likely sign patterns of the nonzero ``d_s``;
  ``stats.sign_flip_test`` with ``alternative="greater"``, the study report's test: exact when the distribution is
  small, else ``n_perm`` seeded draws). For one condition it is the exact one-sided sign test on the discordant seeds
  (McNemar's). Interval: paired bootstrap over seeds of the pooled difference and ratio (``stats.resample_counts``;
  the conditions are fixed by the protocol, so only seeds are resampled).
* **non-inferiority** (``success(a) >= margin * success(b)``, one condition, so one paired outcome per seed): the
  exact unconditional paired score test of ``noninferiority`` (``H0: p_a <= margin p_b``; its p-value is the
  supremum over the null boundary, so it stays valid at the ceiling, where both arms succeed on every seed and a
  seed bootstrap has no spread); reported with the ratio's one-sided 95 % lower bound from inverting the same
  test. The paired bootstrap interval is descriptive only.

Holm's step-down over all declared endpoints gives each its adjusted p; an endpoint is met when that is at most the
protocol's alpha. ``best_learned`` is resolved by the protocol's rule (``stats.best_learned``: higher pooled OOD
success in this run, ties to the first listed candidate) before any test.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from uno_gym.agents.benchmark import noninferiority
from uno_gym.agents.benchmark.protocol import BEST_LEARNED, BEST_SWITCH, RESOLVED, Endpoint, Protocol, load_protocol
from uno_gym.agents.report import stats
from uno_gym.project_files import docs_path, recorded_path
from uno_gym.provenance import sha256_file, write_json_atomic

TEST_SUPERIORITY = "one-sided seed sign-flip permutation"
TEST_NON_INFERIORITY = noninferiority.TEST_NAME


# ---------------------------------------------------------------------- tests
def holm(pvalues: list[float]) -> list[float]:
    """Holm's step-down adjusted p-values (same order as given)."""
    m = len(pvalues)
    order = sorted(range(m), key=lambda i: pvalues[i])
    out, running = [0.0] * m, 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * pvalues[i]))
        out[i] = running
    return out


# ---------------------------------------------------------------------- per-seed sums
def seed_sums(results: dict, a: str, b: str, conds: tuple[str, ...]) -> dict[str, Any]:
    """Per seed both arms ran (on the cells both have): ``A``, ``B`` successes and ``n`` cells; ValueError if an arm
    lacks a condition."""
    _, _, grid = stats.study_grid(results)
    cells: dict[str, dict[tuple[str, int], bool]] = {}
    for fe in (a, b):
        missing = [c for c in conds if (c, fe) not in grid]
        if missing:
            raise ValueError(f"the results have no episodes of {fe!r} under {missing}")
        cells[fe] = {(c, s): ok for c in conds for s, (ok, _) in stats.outcomes(grid[(c, fe)], c).items()}
    shared = sorted(k for k in cells[a] if k in cells[b])
    seeds = sorted({s for _, s in shared})
    at = {s: i for i, s in enumerate(seeds)}
    A, B, n = (np.zeros(len(seeds)) for _ in range(3))
    for c, s in shared:
        A[at[s]] += cells[a][(c, s)]
        B[at[s]] += cells[b][(c, s)]
        n[at[s]] += 1
    return {"seeds": seeds, "A": A, "B": B, "n": n}


def analyse(results: dict, e: Endpoint, b: str, conds: tuple[str, ...], n_boot: int, n_perm: int,
            seed: int, lower_bound: bool = True) -> dict[str, Any]:
    """One endpoint's estimate, interval and one-sided p (before the multiplicity rule); a non-inferiority
    endpoint also gets the ratio's one-sided 95 % lower bound from the same exact test (``lower_bound``: False skips
    that inversion, the slow part)."""
    d = seed_sums(results, e.a, b, conds)
    A, B, n = d["A"], d["B"], d["n"]
    if not len(n):
        raise ValueError(f"endpoint {e.id}: {e.a!r} and {b!r} share no seed under {list(conds)}")
    mean_a, mean_b = float(A.sum() / n.sum()), float(B.sum() / n.sum())
    w = stats.resample_counts(np.random.default_rng(seed), len(n), n_boot)  # seeds only: the conditions are fixed
    ba, bb = (w @ A) / (w @ n), (w @ B) / (w @ n)
    out = {"n_seeds": len(n), "cells": int(n.sum()), "mean_a": mean_a, "mean_b": mean_b, "diff": mean_a - mean_b,
           "diff_ci95": stats.interval95(ba - bb), "ratio": stats.ratio(mean_a, mean_b),
           "ratio_ci95": stats.interval95(stats.ratio_array(ba, bb))}
    if e.type == "superiority":
        num = np.rint(A - B).astype(int).tolist()
        out["p"], out["test"] = stats.sign_flip_test(num, np.rint(n).astype(int).tolist(), n_perm=n_perm, seed=seed,
                                                     alternative="greater")
        out["seeds_better"] = [int((A / n > B / n).sum()), int((A / n < B / n).sum())]
    else:
        if np.any(n != 1):
            raise ValueError(f"endpoint {e.id}: a non-inferiority endpoint is tested on one condition (one paired "
                             f"outcome per seed), got {int(n.max())} cells on some seed over {list(conds)}")
        a_ok, b_ok = A > 0.5, B > 0.5
        r = noninferiority.paired_ratio_test(a_ok, b_ok, e.margin)
        out["p"], out["test"], out["table"] = r["p"], r["test"], r["table"]
        out["statistic"] = r["statistic"]
        out["ratio_lower95"] = noninferiority.ratio_lower_bound(a_ok, b_ok) if lower_bound else None
        out["margin"] = e.margin
    return out


# ---------------------------------------------------------------------- the protocol on the results
def best_learned(results: dict, proto: Protocol) -> str:
    """The protocol's rule (``stats.best_learned``) on its candidates over its OOD scope: the highest pooled success; a
    tie goes to the first listed. ValueError if no candidate ran."""
    best = stats.best_learned(results, proto.best_learned_candidates, proto.scope_conditions("ood"))
    if best is None:
        raise ValueError(f"none of the best-learned candidates {list(proto.best_learned_candidates)} is in the results")
    return best


def resolve_opponents(results: dict, proto: Protocol) -> dict[str, str]:
    """Each resolved opponent the protocol declares -> the front-end it is in this run: ``best_learned`` always,
    ``best_switch`` when declared, both by the one rule (the highest pooled OOD success; a tie goes to the first
    listed)."""
    out = {BEST_LEARNED: best_learned(results, proto)}
    if proto.best_switch_candidates:
        best = stats.best_learned(results, proto.best_switch_candidates, proto.scope_conditions("ood"))
        if best is None:
            raise ValueError(f"none of the best-switch candidates {list(proto.best_switch_candidates)} is in the "
                             "results")
        out[BEST_SWITCH] = best
    return out


def check_results(results: dict, proto: Protocol, front_ends: tuple[str, ...] | None = None) -> str:
    """ValueError unless ``results`` are a run of ``proto``: its environment, seeds, episodes and every declared
    condition for ``front_ends`` (default: every front-end an endpoint names). Returns the env id."""
    stats.check_seeds(results)
    cfg = results.get("config") or {}
    env = cfg.get("env_id")
    if env not in proto.envs:
        raise ValueError(f"the results are of {env!r}; protocol {proto.version} covers {list(proto.envs)}")
    if cfg.get("seed") != proto.seed_start or cfg.get("episodes") != proto.episodes:
        raise ValueError(f"the results ran seeds {cfg.get('seed')} + {cfg.get('episodes')} episodes; protocol "
                         f"{proto.version} declares {proto.seed_start} + {proto.episodes}")
    if dict(cfg.get("env_kwargs") or {}) != proto.env_kwargs:
        raise ValueError(f"the results ran env_kwargs {cfg.get('env_kwargs')}; the protocol declares {proto.env_kwargs}")
    _, fes, grid = stats.study_grid(results)
    wanted = front_ends or tuple(dict.fromkeys(x for e in proto.endpoints for x in (e.a, e.b) if x not in RESOLVED))
    missing = [f"{c}|{fe}" for fe in wanted for c in proto.conditions if (c, fe) not in grid]
    if missing:
        raise ValueError(f"the results lack pairs the protocol declares: {missing[:8]}"
                         + (f" and {len(missing) - 8} more" if len(missing) > 8 else ""))
    seeds = set(proto.seeds)
    for (c, fe), pair in grid.items():
        got = {int(ep["seed"]) for ep in stats.pair_episodes(pair)}
        if c in proto.conditions and got - seeds:
            raise ValueError(f"pair {c}|{fe} ran seeds {sorted(got - seeds)[:5]} outside the protocol's "
                             f"{proto.seeds.start}-{proto.seeds.stop - 1}")
        if c in proto.conditions and seeds - got:
            raise ValueError(f"pair {c}|{fe} lacks seeds {sorted(seeds - got)[:5]} of the protocol's "
                             f"{proto.seeds.start}-{proto.seeds.stop - 1}: the run is incomplete (resume it)")
    return str(env)


def evaluate_endpoints(results: dict, proto: Protocol, protocol_file: str | Path | None = None) -> dict[str, Any]:
    """Every declared endpoint of ``proto`` on ``results``: estimate, interval, one-sided p, Holm-adjusted p, met.

    With ``protocol_file`` (the file ``proto`` was read from) the results must be a recorded run of that very file
    (``check_protocol_record``); without one, a protocol the results record must still agree with ``proto``."""
    check_protocol_record(results, proto, protocol_file)
    env = check_results(results, proto)
    resolved = resolve_opponents(results, proto)
    rows = []
    for e in proto.endpoints:
        b = resolved.get(e.b, e.b)
        conds = proto.scope_conditions(e.scope)
        r = analyse(results, e, b, conds, proto.n_boot, proto.n_perm, proto.bootstrap_seed)
        rows.append({"id": e.id, "primary": e.primary, "type": e.type, "a": e.a, "b": e.b, "b_front_end": b,
                     "scope": e.scope, "conditions": list(conds), **r})
    for r, p in zip(rows, holm([r["p"] for r in rows])):
        r["p_holm"] = p
        r["met"] = bool(p <= proto.alpha)
    return {"protocol": proto.version, "status": proto.status, "frozen_commit": proto.frozen_commit, "env_id": env,
            "alpha": proto.alpha, "multiplicity": f"{proto.multiplicity} over the {len(rows)} declared endpoints of "
                                                  f"{env} (scope {proto.multiplicity_scope})",
            "best_learned": resolved[BEST_LEARNED], "best_learned_rule": proto.best_learned_rule,
            **({"best_switch": resolved[BEST_SWITCH], "best_switch_rule": proto.best_switch_rule}
               if BEST_SWITCH in resolved else {}), "unit": "seed",
            "n_boot": proto.n_boot, "bootstrap_seed": proto.bootstrap_seed, "endpoints": rows}


def _f(x: float | None, digits: int = 2) -> str:
    return "n/a" if x is None or math.isnan(x) else "inf" if math.isinf(x) else f"{x:.{digits}f}"


def _p(p: float) -> str:
    return f"{p:.2g}" if p >= 1e-3 else f"{p:.1e}"


def render_markdown(ev: dict) -> str:
    """endpoints.md: one row per declared endpoint, met or missed by the protocol's analysis."""
    lines = [f"# Declared endpoints of protocol {ev['protocol']} on {ev['env_id']}", "",
             f"Protocol status {ev['status']}, frozen commit `{ev['frozen_commit']}`. Unit: the seed; paired by seed. "
             f"Multiplicity: {ev['multiplicity']}, familywise alpha = {ev['alpha']:g}; met = Holm-adjusted one-sided "
             f"p <= alpha. Best learned fusion by the declared rule ({ev['best_learned_rule']}): "
             f"`{ev['best_learned']}`." + (f" Best switch by the declared rule ({ev['best_switch_rule']}): "
                                           f"`{ev['best_switch']}`." if ev.get("best_switch") else ""), "",
             "| endpoint | | hypothesis | scope | seeds | success a / b | a / b [95% CI] | lower bound | p (one-sided) "
             "| Holm p | verdict |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in ev["endpoints"]:
        b = f"{r['b']} ({r['b_front_end']})" if r["b"] in RESOLVED else r["b"]
        hyp = (f"{r['a']} > {b}" if r["type"] == "superiority" else f"{r['a']} >= {r['margin']:g} x {b}")
        lb = _f(r.get("ratio_lower95")) if r["type"] == "non_inferiority" else ""
        lines.append(f"| {r['id']} | {'primary' if r['primary'] else 'secondary'} | {hyp} | {r['scope']} | "
                     f"{r['n_seeds']} | {_f(r['mean_a'])} / {_f(r['mean_b'])} | {_f(r['ratio'])} "
                     f"[{_f(r['ratio_ci95'][0])}, {_f(r['ratio_ci95'][1])}] | {lb} | {_p(r['p'])} | "
                     f"{_p(r['p_holm'])} | **{'met' if r['met'] else 'missed'}** |")
    met = [r["id"] for r in ev["endpoints"] if r["met"]]
    lines += ["", f"Met: {len(met)} of {len(ev['endpoints'])} ({', '.join(met) or 'none'}). Superiority: one-sided seed "
              "sign-flip permutation test of the per-seed mean differences; non-inferiority: one-sided exact "
              "unconditional paired score test of success(a) <= margin x success(b) (the supremum over the null "
              "boundary, valid at the ceiling), lower bound = the ratio's one-sided 95 % bound from the same test. "
              "Intervals: paired bootstrap over seeds.", ""]
    return "\n".join(lines)


def protocol_path(results: dict, given: str | Path | None = None) -> Path | None:
    """The protocol to evaluate: ``given``, else the one recorded in the results (``results["protocol"]["file"]``)."""
    if given:
        return Path(given)
    rec = results.get("protocol")
    return docs_path(rec["file"]) if isinstance(rec, dict) and rec.get("file") else None


def protocol_record(path: str | Path, proto: Protocol, git: dict | None = None) -> dict:
    """What a run records of its protocol: the file, its version, the file's hash and the protocol's frozen commit;
    with ``git`` (the run's ``provenance.git_state``) the commit that ran (``head_commit``) and whether its tree was
    ``clean``."""
    rec = {"file": recorded_path(path), "version": proto.version, "sha256": sha256_file(path),
           "frozen_commit": proto.frozen_commit}
    if git is not None:
        rec["head_commit"], rec["clean"] = git.get("commit"), git.get("clean")
    return rec


RECORDED_PROTOCOL_FIELDS = ("sha256", "frozen_commit", "version")
"""What a run's recorded protocol must share with the protocol it is evaluated against."""


def check_protocol_record(results: dict, proto: Protocol, path: str | Path | None = None) -> None:
    """ValueError unless ``results`` record a run of this protocol: the recorded ``sha256`` equals the hash of the
    file at ``path`` and the recorded ``frozen_commit`` (and version) the protocol's, naming each field that differs
    with both values. Results that record no protocol are refused against a file (they are no protocol's run);
    without ``path`` they pass, and a recorded protocol is compared on its frozen commit and version only."""
    rec = results.get("protocol")
    where = f"protocol {proto.version}" + (f" ({path})" if path else "")
    if not isinstance(rec, dict):
        if path is None:
            return
        raise ValueError(f"the results record no protocol, so they are not a run of {where}: a protocol's run records "
                         "its protocol file's sha256 and frozen commit (`uno-gym benchmark --make-reference`); "
                         "evaluate an ordinary study without --protocol")
    current = {"frozen_commit": proto.frozen_commit, "version": proto.version}
    if path is not None:
        current["sha256"] = sha256_file(path)
    differs = [f"{k}: recorded {rec.get(k)!r}, {where} has {current[k]!r}" for k in RECORDED_PROTOCOL_FIELDS
               if k in current and rec.get(k) != current[k]]
    if differs:
        raise ValueError(f"the results are not a run of {where}: " + "; ".join(differs)
                         + " (evaluate a run against the protocol file it recorded)")


def write_endpoints(results: dict, out_dir: str | Path, protocol: str | Path | None = None) -> dict | None:
    """endpoints.json and endpoints.md in ``out_dir`` for the protocol given or recorded (None: no protocol)."""
    path = protocol_path(results, protocol)
    if path is None:
        return None
    proto = load_protocol(path)
    ev = {**evaluate_endpoints(results, proto, path), "protocol_file": str(path), "protocol_sha256": sha256_file(path)}
    out = Path(out_dir)
    write_json_atomic(out / "endpoints.json", _clean(ev), newline=True, allow_nan=False)
    (out / "endpoints.md").write_text(render_markdown(ev))
    return ev


def _clean(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x
