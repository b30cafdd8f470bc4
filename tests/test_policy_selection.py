"""The policy-selection rule ignores the UNO family's validation episodes."""

from __future__ import annotations

import pytest

from uno_gym.agents.policy.select import select, selection_key


def _val(**successes):
    return {"front_ends": {k.replace("unopp", "uno++"): {"success_rate": v / 20} for k, v in successes.items()}}


def test_uno_validation_does_not_move_the_choice():
    # the two Navigate runs of the shipped manifest: they differ only in UNO++ (18 vs 19)
    seed0 = _val(oracle=19, unopp=18, ssma=19, fusenet=18)
    seed1 = _val(oracle=19, unopp=19, ssma=19, fusenet=18)
    assert selection_key(seed0) == selection_key(seed1) == (0.95, 0.925)
    chosen, keys = select([("seed0", seed0), ("seed1", seed1)])
    assert chosen == "seed0" and [k for _, k in keys] == [(0.95, 0.925), (0.95, 0.925)]  # a tie: the earlier


def test_oracle_first_then_the_baselines_mean():
    a = _val(oracle=18, ssma=20, fusenet=20, uno=20)
    b = _val(oracle=19, ssma=10, fusenet=10, uno=0)
    c = _val(oracle=19, ssma=12, fusenet=10, uno=0)
    assert select([("a", a), ("b", b), ("c", c)])[0] == "c"


def test_the_oracle_is_required():
    with pytest.raises(ValueError, match="no 'oracle'"):
        selection_key(_val(ssma=20))
