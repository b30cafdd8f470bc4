"""An exact paired non-inferiority test for a ratio of success rates, valid at the ceiling.

Per seed the two arms give one binary outcome each, so ``n`` seeds are a 2x2 table of counts ``x11`` (both
succeed), ``x10`` (only ``a``), ``x01`` (only ``b``), ``x00``. The hypotheses are ``H0: p_a <= theta p_b`` against
``H1: p_a > theta p_b`` (``theta`` the margin, ``p_a = p11 + p10``, ``p_b = p11 + p01``).

* **Statistic:** the score statistic of Tang, Tang & Chan (2003) / Nam & Blackwelder (2002): ``D = p_a - theta
  p_b`` estimated from the table, divided by its standard error under the restricted maximum-likelihood estimate on
  the null boundary (found here by a Lagrange multiplier, with the zero cells' KKT conditions, so it is defined
  for tables with empty cells, the all-success table included).
* **p-value:** exact unconditional: ``sup`` over the null boundary's nuisance parameters ``(p_b, p11)`` of
  ``P(T >= t_obs)``, every ``(n+3 choose 3)`` table enumerated (5456 for 30 seeds), the supremum over a grid
  dense near ``p_b = 1``. Its size is at most the nominal level wherever the grid holds the supremum; the tests
  check it by simulation and exactly at the null boundary.

Why not a seed bootstrap: when both arms succeed on every seed no resample falls at or below 0, so its p-value is
``1/(1 + draws)`` whatever the margin. Here 30/30 against 30/30 at margin 0.95 gives ``p = 0.95^30 = 0.215``:
30 successes are as likely as not under ``p_a = 0.95``.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.special import gammaln

TEST_NAME = "exact unconditional paired score test (Tang-type)"
"""How endpoints and leaderboards name this test."""


@lru_cache(maxsize=8)
def tables(n: int) -> np.ndarray:
    """Every 2x2 paired table of ``n`` seeds: ``(K, 4)`` int counts ``x11, x10, x01, x00``."""
    if n < 1:
        raise ValueError(f"a paired test needs at least one seed, got n = {n}")
    rows = [(a, b, c, n - a - b - c) for a in range(n + 1) for b in range(n + 1 - a) for c in range(n + 1 - a - b)]
    return np.asarray(rows, dtype=np.int64)


def _check_margin(theta: float) -> float:
    theta = float(theta)
    if not 0 < theta <= 1:
        raise ValueError(f"the non-inferiority margin must be in (0, 1], got {theta}")
    return theta


def restricted_mle(x: np.ndarray, theta: float) -> np.ndarray:
    """Cell probabilities ``(K, 4)`` maximising the multinomial likelihood of tables ``x`` (``(K, 4)``) subject to
    ``p_a = theta p_b``.

    Stationarity gives ``p_ij = x_ij / (n + lambda c_ij)`` with ``c = (1 - theta, 1, -theta, 0)``; lambda is the root
    of the constraint in ``[-n, n / theta]``, where every cell keeps ``n + lambda c_ij >= 0``. Where no root lies
    inside, an empty discordant cell takes the slack at that end (the KKT condition of a zero cell)."""
    theta = _check_margin(theta)
    x = np.atleast_2d(np.asarray(x, dtype=np.float64))
    n = x.sum(axis=1)
    c = np.array([1.0 - theta, 1.0, -theta, 0.0])

    def probs(lam: np.ndarray) -> np.ndarray:
        den = n[:, None] + lam[:, None] * c[None, :]
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(x > 0, x / np.where(den > 0, den, 1.0), 0.0)

    def constraint(lam: np.ndarray) -> np.ndarray:
        return probs(lam) @ c

    lo, hi = -n.copy(), n / theta
    g_lo, g_hi = constraint(lo), constraint(hi)
    at_lo = (x[:, 1] == 0) & (g_lo <= 0)  # only-a cell empty and the constraint already met or passed: p10 is slack
    at_hi = ~at_lo & (x[:, 2] == 0) & (g_hi >= 0)  # only-b cell empty: p01 is slack
    a, b = lo.copy(), hi.copy()
    for _ in range(200):  # bisection on the decreasing constraint, all tables at once
        mid = 0.5 * (a + b)
        pos = constraint(mid) > 0
        a, b = np.where(pos, mid, a), np.where(pos, b, mid)
    lam = np.where(at_lo, lo, np.where(at_hi, hi, 0.5 * (a + b)))
    p = probs(lam)
    gap = p @ c  # what the slack cell must absorb so that the constraint holds exactly
    p[at_lo, 1] = np.maximum(0.0, -gap[at_lo])
    p[at_hi, 2] = np.maximum(0.0, gap[at_hi] / theta)
    return p / p.sum(axis=1, keepdims=True)


def score_statistic(x: np.ndarray, theta: float) -> np.ndarray:
    """The score statistic ``(p̂_a - theta p̂_b) / se`` of tables ``x`` ``(K, 4)``, ``se`` from the restricted MLE
    (0 where that variance is 0, which happens only where the estimate is 0 too)."""
    theta = _check_margin(theta)
    x = np.atleast_2d(np.asarray(x, dtype=np.float64))
    n = x.sum(axis=1)
    v = np.array([1.0 - theta, 1.0, -theta, 0.0])  # per-seed value of 1[a] - theta 1[b] in each cell
    d = (x @ v) / n
    var = restricted_mle(x, theta) @ (v * v) / n
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(var > 1e-15, d / np.sqrt(np.maximum(var, 1e-300)), np.sign(d) * np.where(np.abs(d) > 1e-12, np.inf, 0))
    return t


def boundary_grid(theta: float, n_pb: int = 81, n_tail: int = 24, n_p11: int = 25) -> np.ndarray:
    """Nuisance points ``(G, 4)`` on the null boundary ``p_a = theta p_b``: ``p_b`` on a uniform grid plus points
    crowding ``p_b = 1`` (where a ceiling's p-value peaks), ``p11`` across its feasible range at each."""
    theta = _check_margin(theta)
    pb = np.unique(np.concatenate([np.linspace(0.0, 1.0, n_pb), 1.0 - np.logspace(-5, -1, n_tail)]))
    pts = []
    for b in pb:
        a = theta * b
        lo, hi = max(0.0, a + b - 1.0), min(a, b)
        for p11 in np.unique(np.linspace(lo, hi, n_p11)):
            pts.append((p11, a - p11, b - p11, 1.0 - a - b + p11))
    return np.clip(np.asarray(pts), 0.0, 1.0)


def _log_pmf(x: np.ndarray, p: np.ndarray) -> np.ndarray:
    """``(G, K)`` multinomial log-probabilities of tables ``x`` ``(K, 4)`` under cell probabilities ``p`` ``(G, 4)``."""
    n = x.sum(axis=1)
    coef = gammaln(n + 1.0) - gammaln(x + 1.0).sum(axis=1)
    with np.errstate(divide="ignore"):
        logp = np.log(p)
    terms = x[None, :, :] * np.where(np.isfinite(logp), logp, 0.0)[:, None, :]
    impossible = ((x[None, :, :] > 0) & ~np.isfinite(logp)[:, None, :]).any(axis=2)  # a count in a cell of p = 0
    return np.where(impossible, -np.inf, coef[None, :] + terms.sum(axis=2))


@lru_cache(maxsize=16)
def _pvalue_table(n: int, theta: float) -> tuple[np.ndarray, np.ndarray]:
    """Statistic and exact p-value of every table of ``n`` seeds at margin ``theta``: ``(T (K,), p (K,))``."""
    x = tables(n)
    t = score_statistic(x, theta)
    order = np.argsort(-t, kind="stable")
    ts = t[order]
    # the tail of a table includes every table whose statistic ties with it (within rounding)
    tol = np.where(np.isfinite(ts), 1e-9 * np.maximum(1.0, np.abs(np.where(np.isfinite(ts), ts, 0.0))), 0.0)
    last = np.searchsorted(-ts, -ts + tol, side="right") - 1
    grid = boundary_grid(theta)
    best = np.zeros(len(x))
    for start in range(0, len(grid), 64):
        pmf = np.exp(_log_pmf(x[order], grid[start:start + 64]))
        tail = np.cumsum(pmf, axis=1)[:, last]
        best = np.maximum(best, tail.max(axis=0))
    p = np.empty(len(x))
    p[order] = np.minimum(1.0, best)
    return t, p


def table_index(x11: int, x10: int, x01: int, n: int) -> int:
    """Row of table ``(x11, x10, x01, n - ...)`` in ``tables(n)``."""
    idx = 0
    for a in range(x11):
        m = n - a
        idx += (m + 1) * (m + 2) // 2
    m = n - x11
    for b in range(x10):
        idx += m - b + 1
    return idx + x01


def counts(a: np.ndarray, b: np.ndarray) -> tuple[int, int, int, int]:
    """The paired table ``(x11, x10, x01, x00)`` of two per-seed bool outcome vectors."""
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"paired outcomes must be two 1-D vectors of one length, got {a.shape} and {b.shape}")
    return int(np.sum(a & b)), int(np.sum(a & ~b)), int(np.sum(~a & b)), int(np.sum(~a & ~b))


def paired_ratio_test(a: np.ndarray, b: np.ndarray, margin: float) -> dict:
    """One-sided exact test of ``p_a > margin p_b`` on paired per-seed outcomes: ``{"p", "statistic", "table",
    "test"}``."""
    margin = _check_margin(margin)
    x11, x10, x01, x00 = counts(a, b)
    n = x11 + x10 + x01 + x00
    t, p = _pvalue_table(n, margin)
    k = table_index(x11, x10, x01, n)
    return {"p": float(p[k]), "statistic": float(t[k]), "table": [x11, x10, x01, x00], "test": TEST_NAME}


def pvalue_at(x: tuple[int, int, int, int], theta: float) -> float:
    """Exact p-value of one table at margin ``theta`` (computed over that table's tail only: cheap near the
    ceiling)."""
    theta = _check_margin(theta)
    n = int(sum(x))
    allx = tables(n)
    t = score_statistic(allx, theta)
    t_obs = score_statistic(np.asarray([x]), theta)[0]
    tail = allx[t >= t_obs - 1e-9 * max(1.0, abs(t_obs))]
    grid = boundary_grid(theta)
    best = 0.0
    for start in range(0, len(grid), 256):
        best = max(best, float(np.exp(_log_pmf(tail, grid[start:start + 256])).sum(axis=1).max()))
    return min(1.0, best)


def ratio_lower_bound(a: np.ndarray, b: np.ndarray, level: float = 0.05, tol: float = 1e-3) -> float:
    """One-sided ``1 - level`` lower confidence bound of ``p_a / p_b`` by inverting the test: the largest margin in
    (0, 1] the outcomes reject at ``level`` (0 when none, 1 when even margin 1 is rejected: a bound above 1 is
    reported as 1, the test's range)."""
    x = counts(a, b)
    if sum(x) == 0:
        raise ValueError("no paired seeds")
    if pvalue_at(x, 1.0) <= level:
        return 1.0
    lo, hi = 0.0, 1.0  # rejected at lo (or lo = 0), not at hi
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if pvalue_at(x, mid) <= level:
            lo = mid
        else:
            hi = mid
    return lo


def null_boundary_cells(margin: float, p_b: float) -> dict[str, np.ndarray]:
    """Cell probabilities of one seed's pair (both succeed, only a, only b, neither) on the null boundary, by dependence."""
    p_a = margin * p_b
    joint = {"concordant": min(p_a, p_b), "independent": p_a * p_b, "discordant": max(0.0, p_a + p_b - 1.0)}
    cells: dict[str, np.ndarray] = {}
    for name, p11 in joint.items():
        c = np.clip([p11, p_a - p11, p_b - p11, 1.0 - p_a - p_b + p11], 0.0, 1.0)
        if not any(np.allclose(c, other) for other in cells.values()):
            cells[name] = c
    return cells
