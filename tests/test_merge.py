"""Joining two studies of one grid that ran different front-ends."""

from __future__ import annotations

import pytest

from uno_gym.agents.engine.merge import merge_results


def _study(front_ends, seed=1000, policy="abc"):
    pairs = {f"fog_0|{fe}": {"condition": "fog_0", "front_end": fe, "reused_from": None,
                             "episodes": [{"seed": seed, "success": True}]} for fe in front_ends}
    return {"config": {"env_id": "uno_gym/Drive-v0", "episodes": 1, "seed": seed, "semantic_size": 32,
                       "env_kwargs": {}, "weights": None, "conditions": ["fog_0"], "front_ends": list(front_ends)},
            "policy_sha256": policy, "config_hash": f"h{len(front_ends)}", "pairs": pairs, "reused": {},
            "seconds": 10.0, "comparisons": [1]}


def test_merge_joins_pairs_and_front_ends():
    m = merge_results(_study(["oracle", "uno++"]), _study(["uno++-cl"]))
    assert m["config"]["front_ends"] == ["oracle", "uno++", "uno++-cl"]
    assert set(m["pairs"]) == {"fog_0|oracle", "fog_0|uno++", "fog_0|uno++-cl"}
    assert "comparisons" not in m and m["seconds"] == 20.0 and len(m["merged_from"]) == 2
    assert "plugins" not in m


def test_merge_keeps_both_studies_plugins_once():
    a, b = _study(["oracle"]), _study(["maxconf"])
    a["plugins"], b["plugins"] = ["examples/rain_streaks.py"], ["examples/max_confidence_fusion.py",
                                                                "examples/rain_streaks.py"]
    assert merge_results(a, b)["plugins"] == ["examples/rain_streaks.py", "examples/max_confidence_fusion.py"]


@pytest.mark.parametrize("b, match", [
    (_study(["uno-cl"], seed=2000), "seed"),
    (_study(["uno-cl"], policy="other"), "policy_sha256"),
    (_study(["uno++"]), "both studies ran"),
])
def test_merge_refuses_studies_that_are_not_one_paired_study(b, match):
    with pytest.raises(ValueError, match=match):
        merge_results(_study(["oracle", "uno++"]), b)
