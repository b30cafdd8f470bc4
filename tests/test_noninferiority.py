"""The exact paired non-inferiority test: its restricted MLE, its behaviour at the ceiling and its type-I error at
the null boundary (by simulation and exactly)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import minimize

from uno_gym.agents.benchmark import noninferiority as ni

N_SEEDS = 30
N_SIM = 20_000
LEVELS = (0.05, 0.05 / 24)  # nominal, and the strictest Holm threshold over v1's 24 endpoints per environment


def _boundary_cells(margin: float, p_b: float) -> list[np.ndarray]:
    """Cell probabilities on the null boundary p_a = margin p_b (most and least concordant pairs, independent arms)."""
    return list(ni.null_boundary_cells(margin, p_b).values())


@pytest.mark.parametrize("margin", [0.9, 0.95])
@pytest.mark.parametrize("p_b", [0.8, 0.95, 1.0])
def test_type_one_error_at_the_null_boundary_by_simulation(margin, p_b):
    """30 paired seeds drawn at p_a = margin * p_b: the rejection rate stays within Monte-Carlo error of the nominal
    level, at alpha = 0.05 and at the strictest Holm threshold."""
    _, pvalues = ni._pvalue_table(N_SEEDS, margin)
    rng = np.random.default_rng(12345)
    for cells in _boundary_cells(margin, p_b):
        draws = rng.multinomial(N_SEEDS, cells / cells.sum(), size=N_SIM)
        idx = [ni.table_index(int(a), int(b), int(c), N_SEEDS) for a, b, c, _ in draws]
        p = pvalues[np.asarray(idx)]
        for alpha in LEVELS:
            rate = float(np.mean(p <= alpha))
            mc = 3.0 * math.sqrt(alpha * (1 - alpha) / N_SIM)
            assert rate <= alpha + mc, (margin, p_b, cells.round(3).tolist(), alpha, rate)


@pytest.mark.parametrize("margin", [0.9, 0.95])
def test_exact_size_never_exceeds_the_level_on_the_boundary(margin):
    """Summed over every table, the probability of rejecting is at most alpha at boundary points off the test's
    own grid too."""
    x = ni.tables(N_SEEDS)
    _, pvalues = ni._pvalue_table(N_SEEDS, margin)
    rng = np.random.default_rng(7)
    pts = []
    for p_b in np.concatenate([rng.uniform(0.05, 1.0, 40), [0.8, 0.95, 1.0, 0.9997]]):
        p_a = margin * p_b
        lo, hi = max(0.0, p_a + p_b - 1.0), min(p_a, p_b)
        p11 = rng.uniform(lo, hi)
        pts.append(np.clip([p11, p_a - p11, p_b - p11, 1.0 - p_a - p_b + p11], 0.0, 1.0))
    pmf = np.exp(ni._log_pmf(x, np.asarray(pts)))
    assert np.allclose(pmf.sum(axis=1), 1.0)
    for alpha in LEVELS:
        size = pmf[:, pvalues <= alpha].sum(axis=1)
        assert size.max() <= alpha * 1.001, (alpha, float(size.max()))


def test_the_ceiling_is_not_evidence_of_non_inferiority():
    """30/30 against 30/30: p is the chance of 30 successes at p_a = margin (0.95^30 = 0.215, 0.9^30 = 0.042), where
    the seed bootstrap gave 1/10001; the lower bound is the margin whose 30th power is 0.05."""
    ok = np.ones(N_SEEDS, bool)
    assert ni.paired_ratio_test(ok, ok, 0.95)["p"] == pytest.approx(0.95**30, rel=1e-9)
    assert ni.paired_ratio_test(ok, ok, 0.9)["p"] == pytest.approx(0.9**30, rel=1e-9)
    assert ni.ratio_lower_bound(ok, ok) == pytest.approx(0.05 ** (1 / 30), abs=2e-3)


def test_clear_evidence_is_met_and_a_worse_arm_is_not():
    """a succeeds on all 30 seeds, b on 20: non-inferior at 0.9 with a tiny p; the reverse is not."""
    a = np.ones(N_SEEDS, bool)
    b = np.arange(N_SEEDS) < 20
    assert ni.paired_ratio_test(a, b, 0.9)["p"] < 1e-3
    assert ni.paired_ratio_test(b, a, 0.9)["p"] > 0.5
    assert ni.ratio_lower_bound(b, a) < 20 / 30 < ni.ratio_lower_bound(a, b) + 1  # a bound below the point ratio


def test_p_value_table_agrees_with_the_one_table_path():
    """The all-tables p-values (used by the endpoints) equal the single-table tail sums (used by the bound)."""
    x = ni.tables(N_SEEDS)
    _, pvalues = ni._pvalue_table(N_SEEDS, 0.9)
    for k in np.random.default_rng(3).choice(len(x), 12, replace=False):
        assert ni.pvalue_at(tuple(int(v) for v in x[k]), 0.9) == pytest.approx(pvalues[k], rel=1e-9, abs=1e-15)


def test_restricted_mle_maximises_the_likelihood_on_the_boundary():
    """Against a numerical constrained maximisation, on random tables with empty cells among them."""
    theta = 0.9
    x = ni.tables(12)
    for k in np.random.default_rng(0).choice(len(x), 10, replace=False):
        xx = x[k].astype(float)
        p = ni.restricted_mle(xx[None], theta)[0]
        assert p.min() >= 0 and p.sum() == pytest.approx(1.0)
        assert p[0] + p[1] == pytest.approx(theta * (p[0] + p[2]), abs=1e-9)

        def nll(z, xx=xx):
            p11, p01 = z
            q = np.array([p11, theta * p01 - (1 - theta) * p11, p01, 1 - theta * p11 - (1 + theta) * p01])
            return 1e9 if (q < -1e-12).any() else -float(np.sum(xx * np.log(np.clip(q, 1e-300, 1))))

        best = min((minimize(nll, z0, method="Nelder-Mead", options={"xatol": 1e-10, "fatol": 1e-12, "maxiter": 4000})
                    for z0 in ((0.3, 0.2), (0.1, 0.4), (0.6, 0.1))), key=lambda r: r.fun)
        assert nll((p[0], p[2])) <= best.fun + 1e-7


def test_table_index_matches_the_enumeration_and_bad_input_is_refused():
    x = ni.tables(9)
    assert all(ni.table_index(*map(int, x[i][:3]), 9) == i for i in range(len(x)))
    with pytest.raises(ValueError, match="margin"):
        ni.paired_ratio_test(np.ones(3, bool), np.ones(3, bool), 1.2)
    with pytest.raises(ValueError, match="1-D vectors"):
        ni.paired_ratio_test(np.ones(3, bool), np.ones(4, bool), 0.9)
