"""Study statistics: hand-worked Wilson, McNemar and bootstrap values, pairing by seed, honest reuse."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uno_gym import conditions as cond_lib
from uno_gym.agents.study import stats


def make_results(outcomes: dict[tuple[str, str], list[int]], seeds: list[int] | None = None,
                 reused: dict[tuple[str, str], str] | None = None, shuffle: tuple[str, str] | None = None) -> dict:
    """A results dict in evaluate.py's schema from per-(condition, front-end) success lists."""
    pairs = {}
    for (cond, fe), succ in outcomes.items():
        s = seeds or list(range(1000, 1000 + len(succ)))
        eps = [{"seed": s[i], "success": bool(x), "collision": not x, "return": float(x), "steps": 10}
               for i, x in enumerate(succ)]
        if shuffle == (cond, fe):
            eps = eps[::-1]
        pair = {"condition": cond, "front_end": fe, "success_rate": float(np.mean(succ)), "episodes": eps}
        if reused and (cond, fe) in reused:
            pair["reused_from"] = reused[(cond, fe)]
        pairs[f"{cond}|{fe}"] = pair
    return {"config": {"env_id": "uno_gym/Drive-v0", "seed": 1000}, "pairs": pairs}


# ---------------------------------------------------------------------- Wilson
def test_wilson_all_successes_upper_bound_is_exactly_one():
    lo, hi = stats.wilson_interval(4, 4)
    assert hi == 1.0 and lo == pytest.approx(0.5101, abs=1e-4)  # 4/(4+z^2) = 0.5101
    assert stats.wilson_interval(0, 4)[0] == 0.0


def test_wilson_hand_worked_and_contains_estimate():
    lo, hi = stats.wilson_interval(5, 10)  # centre 0.5, half 1.96*sqrt(0.034604)/1.38415 = 0.26341
    assert lo == pytest.approx(0.23659, abs=1e-4) and hi == pytest.approx(0.76341, abs=1e-4)
    for n in range(1, 40):
        for k in range(n + 1):
            lo, hi = stats.wilson_interval(k, n)
            assert 0.0 <= lo <= k / n <= hi <= 1.0
    assert stats.wilson_interval(np.int64(3), np.int64(3))[1] == 1.0
    assert stats.wilson_interval(0, 0) == (0.0, 1.0)


@pytest.mark.parametrize("k,n", [(-1, 3), (4, 3), (1, -1), (math.nan, 3)])
def test_wilson_rejects_bad_counts(k, n):
    with pytest.raises(ValueError, match="successes <= n"):
        stats.wilson_interval(k, n)


# ---------------------------------------------------------------------- McNemar
def test_mcnemar_exact_hand_worked():
    assert stats.mcnemar_p(0, 5) == pytest.approx(2 * 0.5**5)  # 0.0625
    assert stats.mcnemar_p(1, 9) == pytest.approx(22 / 1024)  # 2 * (1 + 10) / 2^10
    assert stats.mcnemar_p(3, 3) == 1.0
    assert stats.mcnemar_p(0, 0) == 1.0  # no discordant pairs
    # concordant pairs do not matter: a = [1,1,1,0,0], b = [0,0,0,0,0] + one tie -> b=3, c=0 -> p = 2/8
    assert stats.mcnemar_exact([1, 1, 1, 0, 1], [0, 0, 0, 0, 1]) == pytest.approx(0.25)
    with pytest.raises(ValueError, match="non-negative integers"):
        stats.mcnemar_p(-1, 2)


# ---------------------------------------------------------------------- bootstrap
def test_bootstrap_identical_arms_ratio_one_diff_zero():
    a = np.array([1, 0, 1, 1, 0, 1])
    r = stats.paired_bootstrap(a, a, n_boot=500)
    assert r["ratio"] == 1.0 and r["ratio_ci95"] == [1.0, 1.0]
    assert r["diff"] == 0.0 and r["diff_ci95"] == [0.0, 0.0]


def test_bootstrap_point_estimates_and_ci_contains_them():
    a = np.array([1, 1, 1, 1, 0] * 6)
    b = np.array([0, 1, 1, 1, 0] * 6)
    r = stats.paired_bootstrap(a, b, n_boot=2000, seed=3)
    assert r["diff"] == pytest.approx(0.2) and r["ratio"] == pytest.approx(4 / 3)
    assert r["diff_ci95"][0] <= 0.2 <= r["diff_ci95"][1]
    assert r["diff_ci95"][0] > 0  # every pair is a >= b: no resample can give a negative difference
    assert r["ratio_ci95"][0] <= 4 / 3 <= r["ratio_ci95"][1]
    assert stats.paired_bootstrap(a, b, n_boot=2000, seed=3) == r  # seeded: deterministic


def test_bootstrap_reversed_pair_mirrors_diff():
    rng = np.random.default_rng(0)
    a, b = rng.integers(0, 2, 30), rng.integers(0, 2, 30)
    ab, ba = stats.paired_bootstrap(a, b, seed=1), stats.paired_bootstrap(b, a, seed=1)
    assert ba["diff"] == pytest.approx(-ab["diff"])
    assert ba["diff_ci95"] == pytest.approx([-ab["diff_ci95"][1], -ab["diff_ci95"][0]])


def test_bootstrap_zero_denominators():
    r = stats.paired_bootstrap([1, 0, 1], [0, 0, 0], n_boot=200)
    assert r["ratio"] == math.inf and r["ratio_ci95"][1] == math.inf
    z = stats.paired_bootstrap([0, 0], [0, 0], n_boot=50)
    assert z["ratio"] == 1.0 and z["ratio_ci95"] == [1.0, 1.0]
    assert stats.ratio(0.0, 0.0) == 1.0 and stats.ratio(0.5, 0.25) == 2.0


def test_bootstrap_pooled_resamples_conditions():
    # condition 0: a wins every seed, condition 1: a loses every seed -> mean diff 0, but resampling conditions
    # makes the interval span both signs; resampling seeds alone could not (every row is constant).
    a = np.array([[1] * 10, [0] * 10])
    b = np.array([[0] * 10, [1] * 10])
    r = stats.paired_bootstrap(a, b, n_boot=2000)
    assert r["diff"] == 0.0 and r["diff_ci95"][0] == -1.0 and r["diff_ci95"][1] == 1.0


# ---------------------------------------------------------------------- conditions
def test_condition_kinds_come_from_conditions_module():
    assert stats.condition_kind("fog_0") == "clean"
    assert stats.condition_kind("fog_50") == "in_distribution"
    for c in cond_lib.OOD_CONDITIONS:
        assert stats.condition_kind(c.name) == "ood"
    for c in cond_lib.TRAIN_CONDITIONS:
        assert stats.condition_kind(c.name) != "ood"
    assert stats.condition_kind("fog_rolling_in") == "ood"
    assert stats.condition_kind("no_such_condition") == "unknown"


# ---------------------------------------------------------------------- comparisons over results
def test_pairing_by_seed_survives_episode_order():
    outcomes = {("snow", "uno++"): [1, 1, 1, 0], ("snow", "ssma"): [1, 0, 0, 0]}
    straight = stats.compare(make_results(outcomes), "uno++", "ssma", ["snow"], n_boot=100)
    shuffled = stats.compare(make_results(outcomes, shuffle=("snow", "ssma")), "uno++", "ssma", ["snow"], n_boot=100)
    assert straight["discordant"] == shuffled["discordant"] == [2, 0]
    assert shuffled["diff"] == pytest.approx(0.5) and shuffled["mcnemar_p"] == pytest.approx(0.5)


def test_pairing_falls_back_to_slot_then_index():
    res = make_results({("snow", "uno++"): [1, 0], ("snow", "ssma"): [0, 0]})
    assert stats.pairing_mode(res) == "seed"
    for p in res["pairs"].values():
        for i, e in enumerate(p["episodes"]):
            del e["seed"]
            e["seed_slot"], e["episode"] = i % 2, i // 2
    assert stats.pairing_mode(res) == "slot"
    for p in res["pairs"].values():
        for e in p["episodes"]:
            del e["seed_slot"]
    assert stats.pairing_mode(res) == "index"
    assert stats.compare(res, "uno++", "ssma", ["snow"], n_boot=50)["discordant"] == [1, 0]


def test_comparisons_scopes_keys_and_best_learned():
    out = {("fog_0", "uno++"): [1, 1, 1, 1], ("fog_0", "ssma"): [1, 1, 1, 0], ("fog_0", "fusenet"): [1, 1, 1, 1],
           ("snow", "uno++"): [1, 1, 0, 0], ("snow", "ssma"): [1, 0, 0, 0], ("snow", "fusenet"): [0, 0, 0, 0],
           ("fog_100", "uno++"): [1, 0, 1, 0], ("fog_100", "ssma"): [1, 0, 0, 0], ("fog_100", "fusenet"): [0, 0, 0, 0]}
    comps = stats.comparisons(make_results(out), n_boot=200)
    assert all(tuple(c) == stats.COMPARISON_KEYS for c in comps)
    assert {c["scope"] for c in comps} == {"ood", "clean", "fog_0", "snow", "fog_100"}
    by = {(c["b"], c["scope"]): c for c in comps}
    # OOD means: uno++ 4/8, ssma 2/8, fusenet 0/8 -> best learned is ssma
    assert by[("best_learned", "ood")]["diff"] == pytest.approx(by[("ssma", "ood")]["diff"]) == pytest.approx(0.25)
    assert by[("ssma", "ood")]["ratio"] == pytest.approx(2.0) and by[("ssma", "ood")]["n"] == 8
    assert by[("fusenet", "ood")]["ratio"] == math.inf
    assert by[("ssma", "clean")]["diff"] == pytest.approx(0.25) and by[("ssma", "clean")]["n"] == 4
    assert by[("ssma", "ood")]["mcnemar_p"] == pytest.approx(0.5)  # discordant 2 vs 0
    with pytest.raises(ValueError, match="valid"):
        stats.comparisons(make_results(out), a="nope")


def test_reused_pairs_count_once():
    out = {}
    for cond in ("fog_0", "snow", "fog_100"):
        out[(cond, "oracle")] = [1, 1, 1, 0]
        out[(cond, "depth")] = [1, 0, 0, 0]
        out[(cond, "uno++")] = [1, 1, 0, 0] if cond != "fog_0" else [1, 1, 1, 1]
    reused = {(c, fe): "fog_0" for c in ("snow", "fog_100") for fe in ("oracle", "depth")}
    res = make_results(out, reused=reused)
    pooled = stats.pooled_success(res, "oracle", ["snow", "fog_100"])
    assert pooled["cells"] == 8 and pooled["n"] == 4 and pooled["success_rate"] == 0.75
    assert pooled["success_ci95"] == pytest.approx(list(stats.wilson_interval(3, 4)))
    both = stats.compare(res, "oracle", "depth", ["snow", "fog_100"], n_boot=200)
    assert both["n"] == 4 and both["discordant"] == [2, 0]  # one measurement, not two conditions' worth
    mixed = stats.compare(res, "uno++", "oracle", ["snow", "fog_100"], n_boot=200)
    assert mixed["n"] == 8  # uno++ measured anew under each condition


def test_reuse_marked_per_episode_like_the_engine():
    # agents/engine.py copies the source's episodes with episode["reused_from"] and pair["reused_from"]
    res = make_results({("snow", "depth"): [1, 0, 1], ("frost", "depth"): [1, 0, 1], ("snow", "uno++"): [1, 1, 1],
                        ("frost", "uno++"): [0, 0, 1]})
    for e in res["pairs"]["frost|depth"]["episodes"]:
        e["reused_from"] = "snow"
    assert stats.is_reused(res["pairs"]["frost|depth"]) and not stats.is_reused(res["pairs"]["snow|depth"])
    assert stats.pooled_success(res, "depth", ["snow", "frost"])["n"] == 3
    assert stats.compare(res, "uno++", "depth", ["snow", "frost"], n_boot=50)["n"] == 6
