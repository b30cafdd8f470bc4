"""Protocol v2's subject rule (declared in docs/protocols/declarations.md) on made-up validation outcomes."""

from __future__ import annotations

import pytest

import uno_gym
from uno_gym import catalog
from uno_gym.agents.benchmark import subject_rule as rule
from uno_gym.cli import check_recorded_command

N = len(rule.SEEDS)


def _runs(k: int) -> list[bool]:
    """k successes of 30, the first k seeds."""
    return [i < k for i in range(N)]


def _outcomes(rates: dict[str, int], overrides: dict[tuple[str, str], int] | None = None) -> dict:
    """Every front-end succeeds on ``rates[fe]`` of 30 seeds in every condition, except ``overrides``."""
    conds = catalog.protocol_grid("v1", validation=True)
    table = {}
    for fe in {*rule.CANDIDATES, *rule.COMPARATORS}:
        table[fe] = {c: _runs((overrides or {}).get((fe, c), rates.get(fe, 20))) for c in conds}
    return {"Drive": table}


def test_the_highest_pooled_success_among_the_eligible_wins():
    out = rule.choose_subject(_outcomes({"uno++-region": 27, "uno-region": 25, "delta-switch": 24}))
    assert out["pick"] == "uno++-region" and out["note"] is None
    assert out["table"]["uno++-region"]["eligible"]


def test_falling_below_the_healthy_expert_on_one_failure_makes_it_ineligible():
    rgb_failure = catalog.VALIDATION_GRIDS["v1"]["rgb"][0]
    out = rule.choose_subject(_outcomes({"uno++-region": 29, "uno-region": 26, "depth": 20},
                                        {("uno++-region", rgb_failure): 17, ("depth", rgb_failure): 20}))
    assert not out["table"]["uno++-region"]["eligible"] and out["pick"] == "uno-region"
    assert rgb_failure in out["table"]["uno++-region"]["short_of_healthy"][0]


def test_ties_go_to_the_simpler_method_and_the_note_says_when_a_switch_wins():
    out = rule.choose_subject(_outcomes({"uno++-region": 25, "delta-switch": 25, "region-switch": 25}))
    assert out["pick"] == "delta-switch" and set(out["tied"]) >= {"uno++-region", "delta-switch", "region-switch"}
    assert "no candidate" in out["note"]
    conds = catalog.protocol_grid("v1", validation=True)
    one_more = {("uno++-region", conds[0]): 26}  # one episode's worth more: still a tie
    assert rule.choose_subject(_outcomes({"uno++-region": 25, "delta-switch": 25}, one_more))["pick"] == "delta-switch"
    two_more = {("uno++-region", conds[0]): 27}
    assert rule.choose_subject(_outcomes({"uno++-region": 25, "delta-switch": 25}, two_more))["pick"] == "uno++-region"


def test_the_rule_refuses_a_short_or_missing_run():
    out = _outcomes({})
    del out["Drive"]["region-switch"]
    with pytest.raises(ValueError, match="region-switch"):
        rule.choose_subject(out)
    short = _outcomes({})
    short["Drive"]["rgb"]["contrast"] = [True] * 10
    with pytest.raises(ValueError, match="30 paired seeds"):
        rule.choose_subject(short)


def test_targets_compare_the_pick_with_the_best_switch_and_each_healthy_expert():
    both = [*catalog.VALIDATION_GRIDS["v1"]["joint"], *catalog.VALIDATION_GRIDS["v1"]["complementary"]]
    over = {("uno++-region", c): 30 for c in both} | {("delta-switch", c): 20 for c in both}
    out = rule.validation_targets(_outcomes({"uno++-region": 30, "rgb": 30, "depth": 30, "max-confidence": 10,
                                             "region-switch": 12}, over), "uno++-region", n_boot=500)
    assert out["fusion_vs_switches"]["best_switch"] == "delta-switch"
    assert out["fusion_vs_switches"]["ratio"] == pytest.approx(1.5) and out["fusion_vs_switches"]["met"]
    row = out["single_sensor"]["Drive contrast"]
    assert row["healthy"] == "depth" and row["p"] == pytest.approx(0.9 ** 30, rel=1e-3) and row["met"]


def test_the_selection_run_is_a_command_users_type_today():
    argv = rule.selection_argv("uno_gym/Drive-v0", "docs/results/v2_selection/Drive-v0")
    with uno_gym.registry_scope():  # parsing loads its --plugins: the region front-ends stay registered only here
        check_recorded_command("uno-gym " + " ".join(argv))
    assert "--seeds" in argv and argv[argv.index("--seeds") + 1] == "600-629"
    assert rule.REFERENCE in argv[argv.index("--front-ends") + 1].split(",")
    assert rule.healthy_expert("depth_holes") == "rgb" and rule.healthy_expert("val_comp_signal_loss_lr") is None
