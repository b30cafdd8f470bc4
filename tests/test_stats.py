"""Study statistics: hand-worked Wilson, McNemar, sign-flip and bootstrap values; the seed as the unit; honest reuse."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from uno_gym import catalog
from uno_gym import conditions as cond_lib
from uno_gym.agents.report import stats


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


# ---------------------------------------------------------------------- seed sign-flip permutation
def test_sign_flip_hand_worked():
    # d = [1, 1, 1, -1], T = 2; sums of four +-1: -4..4 with counts 1, 4, 6, 4, 1 -> P(|T*| >= 2) = 10/16
    assert stats.sign_flip_test([1, 1, 1, -1]) == (pytest.approx(10 / 16), stats.TEST_SIGN_FLIP)
    # d = [2/3, 1/3, 1/3], T = 4/3; in thirds +-2 +-1 +-1 takes 4, 2, 2, 0 and mirrored: |T*| >= 4 in 2 of 8
    assert stats.sign_flip_test([2, 1, 1], [3, 3, 3])[0] == pytest.approx(2 / 8)
    # mixed denominators: d = [1/2, 1/3] -> lattice 1/6: +-3 +-2, |T*| >= 5 in 2 of 4
    assert stats.sign_flip_test([1, 1], [2, 3])[0] == pytest.approx(0.5)
    # zeros carry no sign: 10 seeds all for a -> 2 / 2^10; no difference at all -> 1
    assert stats.sign_flip_test([1] * 10 + [0] * 5)[0] == pytest.approx(2 / 1024)
    assert stats.sign_flip_test([0, 0, 0])[0] == 1.0 and stats.sign_flip_test([1, -1])[0] == 1.0
    with pytest.raises(ValueError, match="integer numerators"):
        stats.sign_flip_test([0.5, 1])


def _brute_force_p(d: np.ndarray) -> float:
    t = abs(d.sum())
    signs = np.array(list(itertools.product([-1, 1], repeat=len(d))))
    return float(np.mean(np.abs(signs @ d) >= t - 1e-9))


def test_sign_flip_exact_paths_agree_with_brute_force(monkeypatch):
    rng = np.random.default_rng(7)
    for _ in range(40):
        m = int(rng.integers(1, 11))
        den = rng.integers(1, 5, m)
        num = np.array([rng.integers(-d, d + 1) for d in den])
        want = _brute_force_p(num / den)
        assert stats.sign_flip_test(num, den)[0] == pytest.approx(want, abs=1e-12)  # convolution
        monkeypatch.setattr(stats, "EXACT_MAX_WORK", 0)  # force the enumeration of all 2^m patterns
        assert stats.sign_flip_test(num, den) == (pytest.approx(want, abs=1e-12), stats.TEST_SIGN_FLIP)
        monkeypatch.undo()


def test_sign_flip_monte_carlo_seeded_and_close(monkeypatch):
    monkeypatch.setattr(stats, "EXACT_MAX_WORK", 0)
    monkeypatch.setattr(stats, "EXACT_MAX_SEEDS", 0)
    num = [3, 2, 1, -1, 2, 3, -2, 1, 1, 0, 2, -1]
    exact = _brute_force_p(np.array(num, float) / 3)
    p, test = stats.sign_flip_test(num, [3] * len(num), n_perm=20_000, seed=5)
    assert test == f"{stats.TEST_SIGN_FLIP_MC} (20000 draws)"
    assert abs(p - exact) < 0.01 and p >= 1 / 20_001
    assert stats.sign_flip_test(num, [3] * len(num), n_perm=20_000, seed=5)[0] == p  # seeded: deterministic
    assert stats.sign_flip_test([1] * 30, n_perm=999)[0] == pytest.approx(1 / 1000)  # no draw reaches |T| = 30


def test_one_sided_sign_flip_exact_paths_agree_with_brute_force(monkeypatch):
    rng = np.random.default_rng(11)
    for _ in range(30):
        m = int(rng.integers(1, 10))
        den = rng.integers(1, 5, m)
        num = np.array([rng.integers(-d, d + 1) for d in den])
        d = num / den
        signs = np.array(list(itertools.product([-1, 1], repeat=m)))
        want = float(np.mean(signs @ d >= d.sum() - 1e-9))
        assert stats.sign_flip_test(num, den, alternative="greater") == (pytest.approx(want, abs=1e-12),
                                                                          stats.TEST_SIGN_FLIP_GREATER)
        monkeypatch.setattr(stats, "EXACT_MAX_WORK", 0)  # the enumeration of all 2^m patterns
        assert stats.sign_flip_test(num, den, alternative="greater")[0] == pytest.approx(want, abs=1e-12)
        monkeypatch.undo()
    with pytest.raises(ValueError, match="alternative"):
        stats.sign_flip_test([1], alternative="less")


def test_sign_flip_of_one_condition_is_mcnemar():
    # d_s in {-1, 0, 1}: the sign-flip distribution is the binomial of McNemar's exact test
    for b, c in [(0, 5), (1, 9), (3, 3), (7, 2), (0, 1)]:
        assert stats.sign_flip_test([1] * b + [-1] * c + [0] * 4)[0] == pytest.approx(stats.mcnemar_p(b, c))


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
SIX = ["fog_100", "snow", "frost", "motion_blur", "brightness", "blackout"]  # OOD conditions


def test_one_seed_with_every_discordant_cell_is_not_evidence():
    # 4 seeds x 6 conditions: a beats b at seed 1000 in all 6 conditions, every other cell is a tie.
    # Naive McNemar over the 24 cells: b = 6, c = 0 -> 2 / 2^6 = 0.03125 ("significant").
    # By seed: d = [1, 0, 0, 0]; one nonzero seed -> both signs as extreme -> p = 2/2 = 1.
    out = {}
    for c in SIX:
        out[(c, "uno++")] = [1, 1, 0, 1]
        out[(c, "ssma")] = [0, 1, 0, 1]
    res = make_results(out)
    cells_a = [x for c in SIX for x in out[(c, "uno++")]]
    cells_b = [x for c in SIX for x in out[(c, "ssma")]]
    assert stats.mcnemar_exact(cells_a, cells_b) == pytest.approx(1 / 32)  # what the old pooled scope reported
    r = stats.compare(res, "uno++", "ssma", SIX, n_boot=200)
    assert r["p"] == 1.0 and r["test"] == stats.TEST_SIGN_FLIP
    assert r["n"] == 4 and r["n_conditions"] == 6 and r["cells"] == 24 and r["seeds_better"] == [1, 0]
    assert r["diff"] == pytest.approx(0.25)


def test_clustered_p_hand_worked_vs_naive_mcnemar():
    # 4 seeds x 3 conditions; a - b per seed, summed over conditions: [3, 2, 1, -1] (in thirds of a success).
    # Sign-flip: T = 3+2+1-1 = 5; subsets S of {3, 2, 1, 1} flipped give T* = 7 - 2 sum(S):
    #   7, 1, 3, 5, 5, -3, -1, -1, 1, 1, 3, -5, -5, -3, -1, -7 -> |T*| >= 5 in 6 of 16 -> p = 0.375.
    # Naive McNemar over cells: b = 6, c = 1 -> 2 (1 + 7) / 2^7 = 0.125.
    conds = ["fog_100", "snow", "frost"]
    a = {"fog_100": [1, 1, 1, 0], "snow": [1, 1, 0, 1], "frost": [1, 1, 0, 0]}
    b = {"fog_100": [0, 0, 0, 0], "snow": [0, 0, 0, 1], "frost": [0, 1, 0, 1]}
    out = {**{(c, "uno++"): a[c] for c in conds}, **{(c, "ssma"): b[c] for c in conds}}
    per_seed = [sum(a[c][s] - b[c][s] for c in conds) for s in range(4)]
    assert per_seed == [3, 2, 1, -1]
    res = make_results(out)
    r = stats.compare(res, "uno++", "ssma", conds, n_boot=200)
    assert r["p"] == pytest.approx(6 / 16) and r["seeds_better"] == [3, 1]
    naive = stats.mcnemar_exact([x for c in conds for x in a[c]], [x for c in conds for x in b[c]])
    assert naive == pytest.approx(16 / 128)
    assert stats.compare(res, "uno++", "ssma", ["snow"], n_boot=50)["test"] == stats.TEST_MCNEMAR


def test_reused_arm_paired_with_many_outcomes_counts_its_seed_once():
    # the oracle is measured once (fog_0) and reused in 6 OOD conditions; uno++ fails seed 1000 in all 6.
    # The old unit (source_a, source_b, seed) made 6 discordant "pairs" of one oracle episode: McNemar(0, 6) = 1/32.
    out = {("fog_0", "oracle"): [1, 1, 1, 1]}
    reused = {}
    for c in SIX:
        out[(c, "oracle")] = [1, 1, 1, 1]
        reused[(c, "oracle")] = "fog_0"
        out[(c, "uno++")] = [0, 1, 1, 1]
    r = stats.compare(make_results(out, reused=reused), "uno++", "oracle", SIX, n_boot=200)
    assert stats.mcnemar_p(0, 6) == pytest.approx(1 / 32)
    assert r["p"] == 1.0 and r["n"] == 4 and r["seeds_better"] == [0, 1]


def test_pairing_by_seed_survives_episode_order():
    outcomes = {("snow", "uno++"): [1, 1, 1, 0], ("snow", "ssma"): [1, 0, 0, 0]}
    straight = stats.compare(make_results(outcomes), "uno++", "ssma", ["snow"], n_boot=100)
    shuffled = stats.compare(make_results(outcomes, shuffle=("snow", "ssma")), "uno++", "ssma", ["snow"], n_boot=100)
    assert straight["seeds_better"] == shuffled["seeds_better"] == [2, 0]
    assert shuffled["diff"] == pytest.approx(0.5) and shuffled["p"] == pytest.approx(0.5)
    assert shuffled["test"] == stats.TEST_MCNEMAR


def test_episodes_without_seeds_are_refused():
    res = make_results({("snow", "uno++"): [1, 0], ("snow", "ssma"): [0, 0]})
    for p in res["pairs"].values():
        for i, e in enumerate(p["episodes"]):
            del e["seed"]
            e["seed_slot"], e["episode"] = i % 2, i // 2  # the old fallback keys: no longer a pairing
    assert not hasattr(stats, "pairing_mode")
    with pytest.raises(ValueError, match="no 'seed'"):
        stats.check_seeds(res)
    with pytest.raises(ValueError, match="no 'seed'"):
        stats.compare(res, "uno++", "ssma", ["snow"], n_boot=50)
    with pytest.raises(ValueError, match="no 'seed'"):
        stats.comparisons(res, n_boot=50)


def test_comparisons_scopes_keys_and_best_learned():
    out = {("fog_0", "uno++"): [1, 1, 1, 1], ("fog_0", "ssma"): [1, 1, 1, 0], ("fog_0", "fusenet"): [1, 1, 1, 1],
           ("snow", "uno++"): [1, 1, 0, 0], ("snow", "ssma"): [1, 0, 0, 0], ("snow", "fusenet"): [0, 0, 0, 0],
           ("fog_100", "uno++"): [1, 0, 1, 0], ("fog_100", "ssma"): [1, 0, 0, 0], ("fog_100", "fusenet"): [0, 0, 0, 0]}
    comps = stats.comparisons(make_results(out), n_boot=200)
    assert all(tuple(c) == stats.COMPARISON_KEYS for c in comps) and "mcnemar_p" not in stats.COMPARISON_KEYS
    assert {c["scope"] for c in comps} == {"ood", "clean", "fog_0", "snow", "fog_100"}
    by = {(c["b"], c["scope"]): c for c in comps}
    # OOD means: uno++ 4/8, ssma 2/8, fusenet 0/8 -> best learned is ssma
    assert by[("best_learned", "ood")]["diff"] == pytest.approx(by[("ssma", "ood")]["diff"]) == pytest.approx(0.25)
    assert by[("ssma", "ood")]["ratio"] == pytest.approx(2.0)
    assert by[("ssma", "ood")]["n"] == 4 and by[("ssma", "ood")]["n_conditions"] == 2  # 4 seeds, not 8 cells
    assert by[("fusenet", "ood")]["ratio"] == math.inf
    assert by[("ssma", "clean")]["diff"] == pytest.approx(0.25) and by[("ssma", "clean")]["n"] == 4
    # OOD, per seed (snow + fog_100): uno++ - ssma = [0, 1, 1, 0] -> two nonzero seeds, p = 2/4
    assert by[("ssma", "ood")]["p"] == pytest.approx(0.5) and by[("ssma", "ood")]["test"] == stats.TEST_SIGN_FLIP
    # one condition: exact McNemar (fog_0: b = 1, c = 0 -> p = 1)
    assert by[("ssma", "clean")]["test"] == by[("ssma", "fog_0")]["test"] == stats.TEST_MCNEMAR
    assert by[("ssma", "snow")]["p"] == pytest.approx(1.0)  # one discordant seed
    # fusenet fails every OOD cell, so per seed uno++ - fusenet = snow [1,1,0,0] + fog_100 [1,0,1,0] = [2, 1, 1, 0]:
    # T = 4; +-2 +-1 +-1 gives 4, 2, 2, 0 and mirrored -> |T*| >= 4 in 2 of 8 patterns
    assert by[("fusenet", "ood")]["p"] == pytest.approx(0.25)
    with pytest.raises(ValueError, match="valid"):
        stats.comparisons(make_results(out), a="nope")


def test_best_learned_tie_goes_to_the_first_listed_candidate():
    """One rule for the study report and the protocols: highest pooled OOD success, a tie to the first listed; the
    report and protocol v1 list them in ``catalog.best_learned_candidates()`` order (ssma, then fusenet)."""
    out = {("fog_0", "uno++"): [1, 1, 1, 1], ("fog_0", "ssma"): [1, 1, 1, 1], ("fog_0", "fusenet"): [0, 0, 0, 0],
           ("snow", "uno++"): [1, 1, 0, 0], ("snow", "ssma"): [1, 0, 0, 0], ("snow", "fusenet"): [0, 1, 0, 0],
           ("fog_100", "uno++"): [1, 0, 1, 0], ("fog_100", "ssma"): [1, 1, 0, 0], ("fog_100", "fusenet"): [0, 1, 1, 0]}
    res = make_results(out)  # OOD: ssma 3/8 = fusenet 3/8 (fog_0, not OOD, would favour ssma)
    assert catalog.best_learned_candidates()[:2] == ("ssma", "fusenet")
    assert stats.best_learned(res) == stats.best_learned(res, ["ssma", "fusenet"]) == "ssma"  # protocol v1's order
    assert stats.best_learned(res, ["fusenet", "ssma"]) == "fusenet"  # the order decides a tie, nothing else
    assert stats.best_learned(res, ["ssma", "fusenet"], ["fog_0"]) == "ssma"  # another scope: no tie
    assert stats.best_learned(res, ["rgb-only-fusion"]) is None
    out[("snow", "ssma")] = [1, 1, 0, 0]  # no tie: the higher rate wins whatever the order
    assert stats.best_learned(make_results(out)) == stats.best_learned(make_results(out), ["fusenet", "ssma"]) == "ssma"
    comps = stats.comparisons(res, n_boot=50)
    assert {c["b"] for c in comps} >= {"best_learned"}
    by = {(c["b"], c["scope"]): c for c in comps}
    assert by[("best_learned", "ood")]["diff"] == by[("ssma", "ood")]["diff"]


def test_reused_pairs_count_once():
    out = {}
    for cond in ("fog_0", "snow", "fog_100"):
        out[(cond, "oracle")] = [1, 1, 1, 0]
        out[(cond, "depth")] = [1, 0, 0, 0]
        out[(cond, "uno++")] = [1, 1, 0, 0] if cond != "fog_0" else [1, 1, 1, 1]
    reused = {(c, fe): "fog_0" for c in ("snow", "fog_100") for fe in ("oracle", "depth")}
    res = make_results(out, reused=reused)
    pooled = stats.pooled_success(res, "oracle", ["snow", "fog_100"])
    assert pooled["cells"] == 8 and pooled["measurements"] == 4 and pooled["success_rate"] == 0.75
    assert pooled["n_eff"] == pytest.approx(4) and pooled["n_seeds"] == 4  # one measurement per seed
    assert pooled["success_ci95"] == pytest.approx(list(stats.wilson_interval(3, 4)))
    both = stats.compare(res, "oracle", "depth", ["snow", "fog_100"], n_boot=200)
    assert both["n"] == 4 and both["seeds_better"] == [2, 0]  # one measurement, not two conditions' worth
    assert both["p"] == pytest.approx(stats.mcnemar_p(2, 0))  # both reused: the sign-flip is McNemar on seeds
    mixed = stats.compare(res, "uno++", "oracle", ["snow", "fog_100"], n_boot=200)
    assert mixed["n"] == 4 and mixed["cells"] == 8  # uno++ measured anew under each condition; still 4 seeds


def test_reuse_marked_per_episode_like_the_engine():
    # agents/engine/store.py copies the source's episodes with episode["reused_from"] and pair["reused_from"]
    res = make_results({("snow", "depth"): [1, 0, 1], ("frost", "depth"): [1, 0, 1], ("snow", "uno++"): [1, 1, 1],
                        ("frost", "uno++"): [0, 0, 1]})
    for e in res["pairs"]["frost|depth"]["episodes"]:
        e["reused_from"] = "snow"
    assert stats.is_reused(res["pairs"]["frost|depth"]) and not stats.is_reused(res["pairs"]["snow|depth"])
    pooled = stats.pooled_success(res, "depth", ["snow", "frost"])
    assert pooled["measurements"] == 3 and pooled["n_eff"] == pytest.approx(3)
    r = stats.compare(res, "uno++", "depth", ["snow", "frost"], n_boot=50)
    assert r["n"] == 3 and r["cells"] == 6


# ---------------------------------------------------------------------- pooled success intervals
def _width(ci: list[float]) -> float:
    return ci[1] - ci[0]


def test_pooled_interval_clustered_effective_n_hand_worked():
    # 4 seeds x 2 conditions, all measured: seeds [1,1], [1,1], [0,0], [1,0]; p = 5/8, m_s = [1, 1, 0, 1/2].
    # V = sum_s n_s^2 (m_s - p)^2 / N^2 = 4 (9/64 + 9/64 + 25/64 + 1/64) / 64 = 44/1024;
    # n_eff = p(1-p) / V = (15/64) / (44/1024) = 60/11 = 5.45, not the 8 cells.
    res = make_results({("snow", "uno++"): [1, 1, 0, 1], ("frost", "uno++"): [1, 1, 0, 0]})
    s = stats.pooled_success(res, "uno++", ["snow", "frost"])
    assert s["success_rate"] == pytest.approx(5 / 8) and s["n_eff"] == pytest.approx(60 / 11)
    assert s["n_kish"] == pytest.approx(8) and s["cells"] == 8 and s["measurements"] == 8
    assert s["success_ci95"] == pytest.approx(list(stats.wilson_interval(5 / 8 * 60 / 11, 60 / 11)))
    assert _width(s["success_ci95"]) > _width(stats.wilson_interval(5, 8))
    # independent-looking seeds (each seed one success, one failure): V = 0 -> n_eff = Kish = 8 (upper clip)
    flat = stats.pooled_success(make_results({("snow", "uno++"): [1, 0, 1, 0], ("frost", "uno++"): [0, 1, 0, 1]}),
                                "uno++", ["snow", "frost"])
    assert flat["n_eff"] == pytest.approx(8)
    # negatively correlated within seeds: seeds [1,0], [1,0], [0,1], [1,1]; m_s = [1/2, 1/2, 1/2, 1], p = 5/8,
    # V = 4 (3/64 + 9/64) / 64 = 48/4096 -> p(1-p)/V = 960/48 = 20 > 8 cells: clipped to Kish n = 8
    neg = stats.pooled_success(make_results({("snow", "uno++"): [1, 1, 0, 1], ("frost", "uno++"): [0, 0, 1, 1]}),
                               "uno++", ["snow", "frost"])
    assert neg["n_eff"] == pytest.approx(8) and neg["success_ci95"] == pytest.approx(list(stats.wilson_interval(5, 8)))


def test_partly_reused_arm_interval_is_wider_than_the_distinct_count():
    # depth: measured in fog_0 (outside the scope) and reused in 3 RGB-only OOD conditions, measured anew under
    # depth_shot_noise. fog_0 = [1, 1, 0, 0], depth_shot_noise = [0, 1, 1, 0]: p = (3*2 + 2) / 16 = 1/2,
    # m_s = [3/4, 1, 1/4, 0] -> V = 16 (1/16 + 1/4 + 1/16 + 1/4) / 256 = 10/256 -> n_eff = (1/4) / (10/256) = 6.4;
    # Kish: per seed weights 3 and 1 of 4 -> N^2 / sum w^2 = 256 / 40 = 6.4. The old n: 8 distinct measurements.
    rgb_only = ["snow", "frost", "brightness"]
    out = {("fog_0", "depth"): [1, 1, 0, 0], ("depth_shot_noise", "depth"): [0, 1, 1, 0]}
    out.update({(c, "depth"): [1, 1, 0, 0] for c in rgb_only})
    res = make_results(out, reused={(c, "depth"): "fog_0" for c in rgb_only})
    s = stats.pooled_success(res, "depth", [*rgb_only, "depth_shot_noise"])
    assert s["success_rate"] == pytest.approx(0.5) and s["measurements"] == 8 and s["cells"] == 16
    assert s["n_eff"] == pytest.approx(6.4) and s["n_kish"] == pytest.approx(6.4)
    naive = stats.wilson_interval(4, 8)  # what the old code reported (n = distinct measurements)
    assert _width(s["success_ci95"]) > _width(naive) + 0.02
    assert s["success_ci95"] == pytest.approx(list(stats.wilson_interval(3.2, 6.4)))
