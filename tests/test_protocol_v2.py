"""Protocol v2's declaration from the subject rule's pick: the best switch as a resolved opponent, the region
front-ends as the protocol's plugin, and the selection run's outcomes read back per seed."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
from test_protocol import _results, _tiny  # tests/ is on sys.path (no package)

import uno_gym
from uno_gym import catalog
from uno_gym.agents.benchmark import endpoints, protocol, select_subject
from uno_gym.agents.benchmark import subject_rule as rule
from uno_gym.agents.benchmark.protocol import BEST_SWITCH, check_runnable, load_protocol, parse_protocol
from uno_gym.provenance import sha256_file


def _choice(tmp_path, pick: str, note: str | None = None):
    f = tmp_path / "choice.json"
    f.write_text(json.dumps({"pick": pick, "note": note, "table": {pick: {"pooled": 0.8}}}))
    return f


def test_v2_draft_takes_the_pick_as_subject_against_the_best_switch(tmp_path):
    proto = protocol.write_v2(_choice(tmp_path, "uno++-region"), tmp_path / "v2.md")
    assert proto.version == "v2" and proto.status == "draft" and proto.subject == "uno++-region"
    assert proto.seeds == range(600_000, 600_030) and proto.plugins == ("uno_gym.region_front_ends:register",)
    assert proto.best_switch_candidates == protocol.V2_SWITCHES
    assert proto.best_learned_candidates == tuple(catalog.best_learned_candidates())
    by = {e.id: e for e in proto.endpoints}
    assert by["P1"].b == protocol.BEST_LEARNED and by["P2"].b == BEST_SWITCH
    assert {f.name for f in proto.families} == set(catalog.PROTOCOL_GRIDS["v1"])
    text = (tmp_path / "v2.md").read_text()
    assert "**Best switch**" in text and "`uno_gym.region_front_ends:register`" in text and "the best switch (" in text
    assert proto.data["selection"]["sha256"] == sha256_file(tmp_path / "choice.json")
    with uno_gym.registry_scope(), pytest.raises(ValueError, match="frozen_commit is TBD") as err:
        check_runnable(proto)  # its plugin loads: the region front-ends are known, only the freeze is missing
    assert "unknown front-ends" not in str(err.value)


@pytest.mark.parametrize("pick, group", [("delta-switch", "best_switch"), ("ssma", "best_learned")])
def test_a_picked_comparator_leaves_its_own_group(tmp_path, pick, group):
    proto = protocol.write_v2(_choice(tmp_path, pick, "no candidate that fuses by region beat the comparators"),
                              tmp_path / "v2.md")
    assert pick not in proto.data[group]["candidates"] and proto.data[group]["candidates"]
    assert "no candidate that fuses by region" in proto.data["front_ends"]["subject_history"]


def test_v2_writer_refuses_what_the_rule_cannot_give(tmp_path):
    with pytest.raises(ValueError, match="privileged reference"):
        protocol.write_v2(_choice(tmp_path, "privileged-switch"), tmp_path / "v2.md")
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(ValueError, match="names its 'pick'"):
        protocol.write_v2(tmp_path / "bad.json", tmp_path / "v2.md")
    with pytest.raises(ValueError, match="no subject choice"):
        protocol.write_v2(tmp_path / "missing.json", tmp_path / "v2.md")
    protocol.write_v2(_choice(tmp_path, "uno++-region"), tmp_path / "v2.md")
    data = protocol.read_block((tmp_path / "v2.md").read_text())
    protocol.write_protocol({**data, "status": "frozen", "frozen_commit": "abcdef1"}, tmp_path / "v2.md")
    with pytest.raises(ValueError, match="no longer a draft"):
        protocol.write_v2(_choice(tmp_path, "uno-region"), tmp_path / "v2.md")


def test_parser_checks_the_best_switch_and_the_plugins():
    data = _tiny()
    data["endpoints"]["primary"].append({"id": "P2", "type": "superiority", "a": "ssma", "b": BEST_SWITCH,
                                         "scope": "ood"})
    with pytest.raises(ValueError, match="declares no best_switch candidates"):
        parse_protocol(data)
    for bad in ({"candidates": [], "rule": "r"}, {"candidates": ["ssma"], "rule": "r"},
                {"candidates": ["nope"], "rule": "r"}):
        with pytest.raises(ValueError, match="best_switch.candidates"):
            parse_protocol({**data, "best_switch": bad})
    with pytest.raises(ValueError, match="plugins must be a list"):
        parse_protocol({**data, "best_switch": {"candidates": ["rgb"], "rule": "r"}, "plugins": "uno_gym.x"})
    proto = parse_protocol({**data, "best_switch": {"candidates": ["rgb", "depth"], "rule": "r"},
                            "plugins": ["no_such_plugin_module"]})
    with uno_gym.registry_scope(), pytest.raises(ValueError, match="do not load"):
        check_runnable(proto)


def test_best_switch_is_resolved_in_the_run_by_the_declared_rule():
    data = _tiny()
    data["episodes_per_pair"] = 30
    data["best_switch"] = {"candidates": ["rgb", "depth"], "rule": "higher pooled OOD success; a tie to the first"}
    data["endpoints"]["primary"].append({"id": "P2", "type": "superiority", "a": "ssma", "b": BEST_SWITCH,
                                         "scope": "ood"})
    proto = parse_protocol(data)
    rng = np.random.default_rng(1)
    out = {("fog_0", fe): [1] * 30 for fe in ("ssma", "rgb", "depth")}
    out |= {("blackout", "ssma"): [1] * 28 + [0] * 2, ("blackout", "rgb"): [0] * 30,
            ("blackout", "depth"): list(rng.permutation([1] * 20 + [0] * 10))}
    ev = endpoints.evaluate_endpoints(_results(out, proto), proto)
    p2 = next(r for r in ev["endpoints"] if r["id"] == "P2")
    assert ev["best_switch"] == "depth" and p2["b_front_end"] == "depth" and p2["mean_b"] == pytest.approx(2 / 3)
    assert "Best switch by the declared rule" in endpoints.render_markdown(ev)
    tied = copy.deepcopy(out)
    tied[("blackout", "depth")] = [0] * 30  # a tie goes to the first listed
    assert endpoints.evaluate_endpoints(_results(tied, proto), proto)["best_switch"] == "rgb"
    v1_like = endpoints.evaluate_endpoints(_results(out, parse_protocol({**_tiny(), "episodes_per_pair": 30})),
                                           parse_protocol({**_tiny(), "episodes_per_pair": 30}))
    assert "best_switch" not in v1_like  # a protocol without the group reports exactly what it did before


def _selection_results(env_id: str, succ: dict[tuple[str, str], list[bool]]) -> dict:
    pairs = {f"{c}|{fe}": {"condition": c, "front_end": fe, "episodes": [
        {"seed": s, "success": x} for s, x in zip(rule.SEEDS, xs)]} for (c, fe), xs in succ.items()}
    return {"config": {"env_id": env_id}, "pairs": pairs}


def test_selection_outcomes_are_read_per_seed_and_the_choice_is_rendered(tmp_path):
    names = (*rule.CANDIDATES, *rule.COMPARATORS, rule.REFERENCE)
    conds = tuple(c for fam in rule.validation_families().values() for c in fam)
    rng = np.random.default_rng(0)
    succ = {(c, fe): list(rng.random(len(rule.SEEDS)) < (0.9 if fe == "uno++-region" else 0.6))
            for c in conds for fe in names}
    got = select_subject.outcomes_from_results(_selection_results("uno_gym/Drive-v0", succ), names, conds)
    assert got["uno++-region"][conds[0]] == succ[(conds[0], "uno++-region")]
    choice = rule.choose_subject({"uno_gym/Drive-v0": got})
    choice["targets"] = rule.validation_targets({"uno_gym/Drive-v0": got}, choice["pick"], n_boot=500)
    choice["rule_commit"] = "abc"
    md = select_subject.render(choice)
    assert f"**Pick: `{choice['pick']}`**" in md and "best switch" in md
    del succ[(conds[1], "ssma")]
    short = _selection_results("uno_gym/Drive-v0", succ)
    short["pairs"][f"{conds[0]}|rgb"]["episodes"] = short["pairs"][f"{conds[0]}|rgb"]["episodes"][:10]
    with pytest.raises(ValueError, match="incomplete") as err:
        select_subject.outcomes_from_results(short, names, conds)
    assert "ssma is missing" in str(err.value) and "rgb ran seeds" in str(err.value)


def test_checking_v2_leaves_the_registry_as_it_was(tmp_path):
    proto = protocol.write_v2(_choice(tmp_path, "uno++-region"), tmp_path / "v2.md")
    before = set(catalog.front_ends())
    with uno_gym.registry_scope(), pytest.raises(ValueError, match="TBD"):
        check_runnable(proto)
    assert set(catalog.front_ends()) == before and "uno++-region" not in before


def test_the_written_v2_reads_back_from_its_file(tmp_path):
    protocol.write_v2(_choice(tmp_path, "uno-region"), tmp_path / "v2.md")
    again = load_protocol(tmp_path / "v2.md")
    assert again.subject == "uno-region" and again.best_switch_rule and again.plugins
