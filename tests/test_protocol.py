"""Protocols as data: the file format, its checks, the declared endpoints' analysis and the leaderboard."""

from __future__ import annotations

import copy
import itertools
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from uno_gym import catalog
from uno_gym.agents.benchmark import endpoints, leaderboard, noninferiority, protocol
from uno_gym.agents.benchmark.protocol import check_runnable, load_protocol, parse_protocol, read_block, render_markdown
from uno_gym.agents.report import stats

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "tests" / "fixtures" / "tiny_protocol.md"
V1 = ROOT / "docs" / "protocols" / "v1.md"


def _tiny() -> dict:
    return read_block(TINY.read_text())


# ---------------------------------------------------------------------- the file
@pytest.mark.parametrize("path", [TINY, V1])
def test_protocol_files_are_rendered_from_their_data(path):
    """The prose is generated from the JSON block: rendering the parsed block gives the file byte for byte. A frozen
    file never changes again (its runs record its sha256), so only its prose below the generator's own line (which
    names where the writer lives) must match today's renderer."""
    proto = load_protocol(path)
    text = path.read_text()
    assert read_block(text) == proto.data
    if proto.status == "frozen":
        assert render_markdown(proto).split("\n")[3:] == text.split("\n")[3:]
    else:
        assert render_markdown(proto) == text


def test_a_frozen_protocol_file_is_the_one_its_runs_recorded():
    """Every committed run of v1 (its run.json) recorded the sha256 and frozen commit of the file as it is now."""
    from uno_gym.provenance import sha256_file

    proto = load_protocol(V1)
    for env in proto.envs:
        run = proto.reference_run(env, root=ROOT) / "run.json"
        if run.is_file():
            recorded = json.loads(run.read_text())["config"]["protocol"]
            assert recorded == {"sha256": sha256_file(V1), "frozen_commit": proto.frozen_commit}, env


def test_v1_declares_what_a_reviewer_needs_and_is_runnable_only_once_frozen():
    proto = load_protocol(V1)
    assert set(proto.envs) == set(catalog.ENV_IDS) and proto.version == "v1"
    assert (proto.status, proto.frozen_commit == "TBD") in (("draft", True), ("frozen", False))
    assert proto.episodes >= 30 and proto.seed_start >= 100_000
    assert proto.seed_block == "confirmatory_study" and set(proto.seeds) <= set(catalog.seed_block(proto.seed_block).range)
    protocol.check_fresh_seeds(proto, ROOT / "docs" / "results")  # no committed study used these seeds
    used = protocol.used_seeds(ROOT / "docs" / "results")
    assert any(r.start == 300_000 for r in used.values())  # the scan sees the confirmatory runs
    assert {"oracle", "privileged-switch"} == set(proto.privileged) and proto.subject == "uno++-gdc"
    assert {"delta-switch", "max-confidence", "ssma", "fusenet"} <= set(proto.front_ends)
    primary = [e for e in proto.endpoints if e.primary]
    assert {(e.b, e.scope, e.type) for e in primary} == {("best_learned", "ood", "superiority"),
                                                        ("delta-switch", "ood", "superiority")}
    ni = [e for e in proto.endpoints if e.type == "non_inferiority" and e.b in ("rgb", "depth")]
    assert ni and all(e.margin == 0.9 for e in ni)
    assert any(e.b == "oracle" and e.margin == 0.95 and e.scope == "condition:fog_0" for e in proto.endpoints)
    grid = getattr(catalog, "PROTOCOL_GRIDS", {}).get("v1")
    if grid:
        assert {f.name: f.conditions for f in proto.families} == {k: tuple(v) for k, v in grid.items()}
    if proto.status == "draft":
        with pytest.raises(ValueError, match="TBD"):
            check_runnable(proto)
    else:
        check_runnable(proto)
    assert proto.multiplicity_scope == "env" and "joint" in proto.data["front_ends"]["subject_history"]


def test_v1_is_what_the_writer_makes_frozen_or_not():
    """The file is the writer's draft, with at most its status and frozen commit set by ``freeze``."""
    data = dict(load_protocol(V1).data)
    if data["status"] == "frozen":
        data.update(status="draft", frozen_commit="TBD")
    assert protocol.parse_protocol(protocol.v1_data()).data == data


def test_freeze_sets_status_and_commit_and_refuses_a_second_freeze(tmp_path, capsys):
    path = tmp_path / "v1.md"
    protocol.write_protocol(protocol.v1_data(), path)
    assert protocol._main(["freeze", str(path), "abc1234"]) == 0
    proto = load_protocol(path)
    assert (proto.status, proto.frozen_commit) == ("frozen", "abc1234")
    assert render_markdown(proto) == path.read_text()
    assert protocol._main(["freeze", str(path), "def5678"]) == 1 and "only a draft" in capsys.readouterr().out
    assert load_protocol(path).frozen_commit == "abc1234"


@pytest.mark.parametrize("edit, message", [
    (lambda d: d.pop("episodes_per_pair"), "missing 'episodes_per_pair'"),
    (lambda d: d["endpoints"]["primary"][0].update(scope="family:nope"), r"primary\[0\]: protocol tiny: no family 'nope'"),
    (lambda d: d["endpoints"]["secondary"][0].pop("margin"), "margin"),
    (lambda d: d["endpoints"]["primary"][0].update(b="mystery"), "'mystery', which is not in front_ends.all"),
    (lambda d: d["multiplicity"].update(method="bonferroni"), "holm"),
    (lambda d: d.update(frozen_commit="yesterday"), "frozen_commit"),
    (lambda d: d["seeds"].update(start=99_999), "must lie in the development_study block"),
    (lambda d: d["endpoints"].update(primary=[]), "primary is empty"),
    (lambda d: d["front_ends"].update(privileged=["ssma"]), "subject"),
])
def test_loader_names_what_is_wrong(edit, message):
    data = _tiny()
    edit(data)
    with pytest.raises(ValueError, match=message):
        parse_protocol(data)


def test_a_file_without_exactly_one_json_block_is_refused(tmp_path):
    (tmp_path / "p.md").write_text("# nothing here\n")
    with pytest.raises(ValueError, match="exactly one ```json block"):
        load_protocol(tmp_path / "p.md")


def test_runnable_refuses_placeholders_unknown_names_and_small_confirmatory_runs():
    data = _tiny()
    data["families"]["joint"] = {"conditions": [f"{protocol.PLACEHOLDER}:joint"], "ood": True}
    data["front_ends"]["all"].append("not-a-front-end")
    data["status"] = "draft"
    with pytest.raises(ValueError) as err:
        check_runnable(parse_protocol(data))
    text = str(err.value)
    assert "placeholder conditions" in text and "not-a-front-end" in text and "episodes_per_pair 4 < 30" in text
    assert "confirmatory_study" in text
    check_runnable(parse_protocol(_tiny()))  # the test protocol is runnable


def test_family_ood_flags_must_agree_with_the_conditions():
    data = _tiny()
    data["families"]["rgb"]["ood"] = False
    with pytest.raises(ValueError, match="family 'rgb' says ood=False"):
        check_runnable(parse_protocol(data))


# ---------------------------------------------------------------------- the analysis
def test_one_sided_sign_flip_is_exact():
    rng = np.random.default_rng(1)
    for _ in range(20):
        num = rng.integers(-3, 4, size=7).tolist()
        den = rng.integers(1, 4, size=7).tolist()
        d = [n / k for n, k in zip(num, den)]
        t = sum(d)
        hits = sum(sum(s * x for s, x in zip(signs, d)) >= t - 1e-12 for signs in itertools.product((-1, 1), repeat=7))
        p, test = stats.sign_flip_test(num, den, alternative="greater")
        assert p == pytest.approx(hits / 2**7) and test.startswith("exact")


def test_holm():
    assert endpoints.holm([0.01, 0.04, 0.03, 0.5]) == pytest.approx([0.04, 0.09, 0.09, 0.5])


def _results(outcomes: dict[tuple[str, str], list[int]], proto, **cfg) -> dict:
    """Synthetic results of ``proto``: outcomes[(condition, front-end)] = successes per seed."""
    pairs = {}
    for (c, fe), xs in outcomes.items():
        eps = [{"seed": proto.seed_start + k, "success": bool(x), "steps": 10, "return": float(x)}
               for k, x in enumerate(xs)]
        pairs[f"{c}|{fe}"] = {"condition": c, "front_end": fe, "reused_from": None, "episodes": eps}
    return {"config": {"env_id": proto.envs[0], "seed": proto.seed_start, "episodes": proto.episodes,
                       "env_kwargs": dict(proto.env_kwargs), "conditions": list(proto.conditions),
                       "front_ends": sorted({fe for _, fe in outcomes}), **cfg}, "pairs": pairs}


def _tiny_30() -> protocol.Protocol:
    data = _tiny()
    data["episodes_per_pair"] = 30
    return parse_protocol(data)


def test_endpoints_are_evaluated_as_declared():
    proto = _tiny_30()
    rng = np.random.default_rng(0)
    good = [1] * 27 + [0] * 3
    out = {("fog_0", "ssma"): [1] * 30, ("fog_0", "rgb"): [1] * 30, ("fog_0", "depth"): [1] * 30,
           ("blackout", "ssma"): good, ("blackout", "rgb"): [0] * 30, ("blackout", "depth"): list(rng.permutation(good))}
    ev = endpoints.evaluate_endpoints(_results(out, proto), proto)
    by = {r["id"]: r for r in ev["endpoints"]}
    assert ev["best_learned"] == "ssma" and [r["id"] for r in ev["endpoints"]] == ["P1", "NI-blackout", "CLEAN-rgb"]
    p1 = by["P1"]
    assert p1["mean_a"] == 0.9 and p1["mean_b"] == 0.0 and p1["p"] == pytest.approx(0.5**27) and p1["met"]
    assert p1["test"].startswith("exact one-sided") and p1["n_seeds"] == 30
    ni = by["NI-blackout"]  # equal rates: a - 0.9 b = 0.09 > 0, but with 30 seeds the bound stays below 0.9
    assert ni["ratio"] == 1.0 and ni["ratio_lower95"] < 1.0 and 0 < ni["p"] <= 1
    clean = by["CLEAN-rgb"]  # 30/30 against 30/30 at margin 0.95: as likely as not under p_a = 0.95, never met
    assert clean["p"] == pytest.approx(0.95**30) and not clean["met"]
    assert clean["ratio_lower95"] == pytest.approx(0.05 ** (1 / 30), abs=2e-3)  # theta^30 = 0.05
    ps = [r["p"] for r in ev["endpoints"]]
    assert [r["p_holm"] for r in ev["endpoints"]] == pytest.approx(endpoints.holm(ps))
    assert all(r["met"] == (r["p_holm"] <= 0.05) for r in ev["endpoints"])
    md = endpoints.render_markdown(ev)
    assert "| P1 | primary | ssma > rgb |" in md and "**met**" in md


def test_tiny_protocol_endpoints_are_pinned():
    """The tiny protocol with a two-condition OOD family, on seeded synthetic outcomes: estimates, bootstrap intervals
    and p-values equal (to the bit) what the endpoints gave before the one statistics core (issue 32) - the
    one-sided sign-flip test and the seed resampling now shared with the study report."""
    data = _tiny()
    data["episodes_per_pair"] = 30
    data["families"]["rgb"]["conditions"] = ["blackout", "snow"]
    data["endpoints"]["secondary"].append({"id": "F-rgb-depth", "type": "superiority", "a": "ssma", "b": "depth",
                                           "scope": "family:rgb"})
    proto = parse_protocol(data)
    g = np.random.default_rng(3)
    rates = {"ssma": 0.8, "rgb": 0.5, "depth": 0.7}
    out = {(c, fe): (g.random(30) < rates[fe] + (0.15 if c == "fog_0" else 0)).astype(int).tolist()
           for c in proto.conditions for fe in ("ssma", "rgb", "depth")}
    by = {r["id"]: r for r in endpoints.evaluate_endpoints(_results(out, proto), proto)["endpoints"]}
    sign_flip = "exact one-sided seed sign-flip permutation"
    want = {  # computed with the code before issue 32
        "P1": (0.35, [0.20000000000000007, 0.49999999999999994], [1.3076923076923077, 2.1538461538461537],
               0.0001201629638671875, sign_flip),
        "F-rgb-depth": (0.20000000000000007, [0.09999999999999998, 0.31666666666666665], [1.1224489795918366, 1.5],
                        0.0015869140625, sign_flip),
        "NI-blackout": (0.2666666666666667, [0.06666666666666676, 0.4666666666666667],
                        [1.090909090909091, 1.9333333333333333], 0.001191504815261195, noninferiority.TEST_NAME),
        "CLEAN-rgb": (0.3666666666666667, [0.16666666666666674, 0.5666666666666667],
                      [1.2380952380952381, 2.4166666666666665], 0.0005233563479082523, noninferiority.TEST_NAME),
    }
    for id_, (diff, diff_ci, ratio_ci, p, test) in want.items():
        r = by[id_]
        assert (r["diff"], r["diff_ci95"], r["ratio_ci95"], r["p"], r["test"]) == (diff, diff_ci, ratio_ci, p, test), id_
    assert by["P1"]["n_seeds"] == 30 and by["P1"]["cells"] == 60
    assert [by[i]["p_holm"] for i in ("P1", "NI-blackout", "CLEAN-rgb", "F-rgb-depth")] == [
        0.00048065185546875, 0.00238300963052239, 0.001570069043724757, 0.00238300963052239]


def test_one_sided_monte_carlo_sign_flip_is_pinned(monkeypatch):
    """Past the exact limits the one-sided test draws seeded signs, as the endpoints did before issue 32."""
    monkeypatch.setattr(stats, "EXACT_MAX_WORK", 0)
    num = np.random.default_rng(9).integers(-3, 4, size=25).tolist()  # 23 nonzero seeds > EXACT_MAX_SEEDS
    assert stats.sign_flip_test(num, [3] * 25, n_perm=5000, seed=4, alternative="greater") == (
        0.02439512097580484, "Monte-Carlo one-sided seed sign-flip permutation (5000 draws)")
    assert stats.sign_flip_test([1] * 30, [1] * 30, n_perm=999, alternative="greater")[0] == 0.001


def test_a_worse_subject_misses_and_non_inferiority_is_one_sided():
    proto = _tiny_30()
    out = {(c, fe): [1] * 30 for c in ("fog_0", "blackout") for fe in ("ssma", "rgb", "depth")}
    out[("blackout", "ssma")] = [1] * 20 + [0] * 10  # 0.67 of the healthy expert's 1.0
    ev = endpoints.evaluate_endpoints(_results(out, proto), proto)
    by = {r["id"]: r for r in ev["endpoints"]}
    assert not by["NI-blackout"]["met"] and by["NI-blackout"]["p"] > 0.5
    assert not by["P1"]["met"]  # 0.67 < 1.0 against rgb: one-sided p near 1
    assert by["P1"]["p"] == pytest.approx(1.0)


def test_results_of_another_run_are_refused():
    proto = _tiny_30()
    out = {(c, fe): [1] * 30 for c in ("fog_0", "blackout") for fe in ("ssma", "rgb", "depth")}
    res = _results(out, proto)
    bad = copy.deepcopy(res)
    bad["config"]["seed"] = 2000
    with pytest.raises(ValueError, match="declares 1000"):
        endpoints.evaluate_endpoints(bad, proto)
    bad = copy.deepcopy(res)
    del bad["pairs"]["blackout|depth"]
    with pytest.raises(ValueError, match="blackout|depth"):
        endpoints.evaluate_endpoints(bad, proto)
    short = copy.deepcopy(res)
    short["pairs"]["blackout|rgb"]["episodes"] = short["pairs"]["blackout|rgb"]["episodes"][:26]
    with pytest.raises(ValueError, match=r"blackout\|rgb lacks seeds \[1026, 1027, 1028, 1029\].*incomplete"):
        endpoints.evaluate_endpoints(short, proto)
    outside = copy.deepcopy(res)
    outside["pairs"]["blackout|rgb"]["episodes"][0]["seed"] = 5
    with pytest.raises(ValueError, match=r"blackout\|rgb ran seeds \[5\] outside"):
        endpoints.evaluate_endpoints(outside, proto)


def test_report_reads_the_protocol_and_writes_endpoints(tmp_path):
    from uno_gym.cli import main

    proto = _tiny_30()
    data = copy.deepcopy(proto.data)
    path = protocol.write_protocol(data, tmp_path / "p.md") and tmp_path / "p.md"
    out = {(c, fe): [1] * 30 for c in ("fog_0", "blackout") for fe in ("ssma", "rgb", "depth")}
    res = _results(out, proto)
    res["protocol"] = endpoints.protocol_record(path, proto)  # recorded by the run: no --protocol needed
    (tmp_path / "study").mkdir()
    (tmp_path / "study" / "results.json").write_text(json.dumps(res))
    assert main(["study", "report", str(tmp_path / "study"), "--a", "ssma", "--n-boot", "200"]) == 0
    ev = json.loads((tmp_path / "study" / "endpoints.json").read_text())
    assert [r["id"] for r in ev["endpoints"]] == ["P1", "NI-blackout", "CLEAN-rgb"]
    assert ev["protocol_sha256"] == res["protocol"]["sha256"]
    assert "Declared endpoints of protocol tiny" in (tmp_path / "study" / "endpoints.md").read_text()


# ---------------------------------------------------------------------- the leaderboard
def test_leaderboard_rows_intervals_privileged_and_perception(tmp_path):
    data = _tiny()
    data["episodes_per_pair"] = 30
    data["front_ends"]["all"].append("oracle")
    data["front_ends"]["privileged"] = ["oracle"]
    proto = parse_protocol(data)
    out = {(c, fe): [1] * 30 for c in ("fog_0", "blackout") for fe in ("ssma", "rgb", "depth", "oracle")}
    out[("blackout", "rgb")] = [0] * 30
    out[("blackout", "ssma")] = [1] * 15 + [0] * 15
    board = leaderboard.write_leaderboard(_results(out, proto), proto, tmp_path,
                                          perception_root=ROOT / "docs" / "results" / "perception")
    rows = {r["front_end"]: r for r in board["rows"]}
    assert [r["front_end"] for r in board["rows"]] == ["depth", "ssma", "rgb", "oracle"]  # ranked by pooled OOD
    assert rows["oracle"]["rank"] is None and rows["depth"]["rank"] == 1
    assert rows["ssma"]["worst_single_sensor"]["condition"] == "blackout"
    assert rows["ssma"]["worst_single_sensor"]["ratio"] == 0.5 and rows["ssma"]["worst_single_sensor"]["lower95"] < 0.5
    lo, hi = rows["ssma"]["ood"]["ci95"]
    assert lo < 0.5 < hi
    if (ROOT / "docs/results/perception/drive/results.json").is_file():
        p = rows["ssma"]["perception"]
        assert p["miou_ind"] > p["miou_ood"] > 0 and p["ms_per_frame"] > 0 and len(p["miou_ood_ci95"]) == 2
    md = (tmp_path / "leaderboard.md").read_text()
    assert "oracle (privileged, not ranked)" in md and "worst single-sensor" in md
    assert (tmp_path / "leaderboard.png").stat().st_size > 1000
    assert rows["ssma"]["resistance"] == {"rgb": pytest.approx(0.5)} and rows["depth"]["resistance"] == {"rgb": 1.0}
    assert "| ssma | 0.50 |" in md and "| oracle (privileged) | 1.00 |" in md
    head = next(line for line in md.splitlines() if line.startswith("| rank"))
    assert head.startswith("| rank | front-end | clean (fog 0) | pooled OOD | clean | rgb | worst single-sensor")


def test_leaderboard_block_goes_into_a_readme(tmp_path):
    from uno_gym.readme import markers, replace_block

    proto = _tiny_30()
    out = {(c, fe): [1] * 30 for c in ("fog_0", "blackout") for fe in ("ssma", "rgb", "depth")}
    board = leaderboard.build_leaderboard(_results(out, proto), proto, perception_root=tmp_path)  # no perception
    readme = tmp_path / "README.md"
    start, end = markers("leaderboard:Drive-v0")
    readme.write_text(f"x\n{start}\n{end}\n")
    replace_block(readme, "leaderboard:Drive-v0", leaderboard.leaderboard_section(board))
    text = readme.read_text()
    assert "| 1 | " in text and "protocol tiny" in text


def test_leaderboard_command_writes_beside_the_results_and_into_the_readme(tmp_path):
    proto = _tiny_30()
    path = tmp_path / "p.md"
    protocol.write_protocol(copy.deepcopy(proto.data), path)
    out = {(c, fe): [1] * 30 for c in ("fog_0", "blackout") for fe in ("ssma", "rgb", "depth")}
    res = {**_results(out, proto), "protocol": endpoints.protocol_record(path, proto)}
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "results.json").write_text(json.dumps(res))
    from uno_gym.readme import markers

    start, end = markers("leaderboard:Drive-v0")
    (tmp_path / "README.md").write_text(f"{start}\n{end}\n")
    assert leaderboard._main([str(tmp_path / "run"), "--readme", str(tmp_path / "README.md")]) == 0
    text = (tmp_path / "README.md").read_text()
    assert "| 1 | " in text and "![Drive-v0 leaderboard](run/leaderboard.png)" in text
    assert "`python -m uno_gym.agents.benchmark.leaderboard run --readme README.md`" in text
    perception = tmp_path / "perception" / "drive"
    perception.mkdir(parents=True)
    shutil.copy(ROOT / "docs" / "results" / "perception" / "drive" / "results.json", perception)
    assert leaderboard._main([str(tmp_path / "run"), "--readme", str(tmp_path / "README.md"),
                              "--perception-root", str(tmp_path / "perception")]) == 0
    text = (tmp_path / "README.md").read_text()
    assert "--readme README.md --perception-root perception`" in text
    board = json.loads((tmp_path / "run" / "leaderboard.json").read_text())
    assert board["perception_source"] == str(perception / "results.json")  # outside docs/: recorded as given
    assert next(r for r in board["rows"] if r["front_end"] == "ssma")["perception"]["miou_ood"] > 0
    del res["protocol"]
    (tmp_path / "run" / "results.json").write_text(json.dumps(res))
    assert leaderboard._main([str(tmp_path / "run")]) == 2  # no protocol recorded, none given


# ---------------------------------------------------------------------- a run is evaluated only against its protocol
def test_evaluators_refuse_a_run_of_another_protocol_file_or_frozen_commit(tmp_path, capsys):
    from dataclasses import replace

    from uno_gym.provenance import sha256_file

    proto = _tiny_30()
    path = tmp_path / "p.md"
    protocol.write_protocol(copy.deepcopy(proto.data), path)
    out = {(c, fe): [1] * 30 for c in ("fog_0", "blackout") for fe in ("ssma", "rgb", "depth")}
    res = {**_results(out, proto), "protocol": endpoints.protocol_record(path, proto)}
    assert res["protocol"]["frozen_commit"] == proto.frozen_commit == "0000000"
    endpoints.check_protocol_record(res, proto, path)  # the run of this very file
    recorded = res["protocol"]["sha256"]
    edited = copy.deepcopy(proto.data)
    edited["multiplicity"]["alpha"] = 0.1
    protocol.write_protocol(edited, path)  # the file changed after its run
    for call in (lambda: endpoints.write_endpoints(res, tmp_path, path),
                 lambda: endpoints.evaluate_endpoints(res, proto, path),
                 lambda: leaderboard.write_leaderboard(res, proto, tmp_path, protocol_file=path)):
        with pytest.raises(ValueError, match=f"sha256: recorded '{recorded}', protocol tiny \\({path}\\) has "
                                             f"'{sha256_file(path)}'"):
            call()
    assert not (tmp_path / "endpoints.json").exists() and not (tmp_path / "leaderboard.json").exists()
    protocol.write_protocol(copy.deepcopy(proto.data), path)  # the file as it was, but another frozen commit
    other = copy.deepcopy(proto.data)
    other["frozen_commit"] = "abcdef1"
    other_path = tmp_path / "other.md"
    protocol.write_protocol(other, other_path)
    with pytest.raises(ValueError) as err:
        endpoints.write_endpoints(res, tmp_path, other_path)
    assert "sha256: recorded" in str(err.value) and "frozen_commit: recorded '0000000', protocol tiny" in str(err.value)
    assert "has 'abcdef1'" in str(err.value)
    with pytest.raises(ValueError, match="frozen_commit: recorded '0000000', protocol tiny has 'abcdef1'"):
        endpoints.evaluate_endpoints(res, replace(proto, frozen_commit="abcdef1"))  # no file: the commit still counts
    bare = {k: v for k, v in res.items() if k != "protocol"}
    with pytest.raises(ValueError, match="the results record no protocol, so they are not a run of protocol tiny"):
        endpoints.write_endpoints(bare, tmp_path, path)
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "results.json").write_text(json.dumps(bare))
    assert leaderboard._main([str(tmp_path / "run"), "--protocol", str(path)]) == 2
    assert "record no protocol" in capsys.readouterr().err
    (tmp_path / "run" / "results.json").write_text(json.dumps({**res, "protocol": {**res["protocol"],
                                                                                   "frozen_commit": "1111111"}}))
    assert leaderboard._main([str(tmp_path / "run")]) == 2  # the recorded file, another frozen commit
    assert "frozen_commit: recorded '1111111'" in capsys.readouterr().err
    assert not (tmp_path / "run" / "leaderboard.json").exists()


# ---------------------------------------------------------------------- README's headline from a protocol's runs
def test_headline_block_reads_what_each_run_wrote(tmp_path):
    from uno_gym.agents.benchmark import headline
    from uno_gym.readme import markers

    proto = _tiny_30()
    path = tmp_path / "p.md"
    protocol.write_protocol(copy.deepcopy(proto.data), path)
    out = {(c, fe): [1] * 30 for c in ("fog_0", "blackout") for fe in ("ssma", "rgb", "depth")}
    out[("blackout", "rgb")] = [0] * 30
    res = {**_results(out, proto), "protocol": endpoints.protocol_record(path, proto)}
    first = tmp_path / "runs" / "Drive-v0"
    first.mkdir(parents=True)
    endpoints.write_endpoints(res, first, path)
    leaderboard.write_leaderboard(res, proto, first, perception_root=tmp_path, protocol_file=path)
    second = tmp_path / "runs" / "Navigate-v0"  # the other environment's files, its P1 missed
    second.mkdir()
    for name in ("endpoints.json", "leaderboard.json"):
        data = json.loads((first / name).read_text())
        data["env_id"] = "uno_gym/Navigate-v0"
        for r in data.get("endpoints", []):
            if r["id"] == "P1":
                r.update(mean_a=0.5, ratio=None, p_holm=0.2, met=False)
        (second / name).write_text(json.dumps(data))
    runs = [first, second]
    start, end = markers("protocol:tiny")
    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n{start}\n{end}\ntail\n")
    assert headline._main([str(r) for r in runs] + ["--readme", str(readme)]) == 0
    text = readme.read_text()
    assert "| Drive-v0 | P1 | ssma > rgb | 1.00 / 0.00 |" in text and "| 0.2 | **missed** |" in text
    assert "| Navigate-v0 | P1 | ssma > rgb | 0.50 / 0.00 | n/a [" in text
    p1 = next(r for r in json.loads((first / "endpoints.json").read_text())["endpoints"] if r["id"] == "P1")
    assert p1["met"] and f"| {p1['p_holm']:.1e} | **met** |" in text  # 30/30 against 0/30
    assert "Drive-v0: 1. `ssma` 1.00, 2. `depth` 1.00, 3. `rgb` 0.00" in text  # the leaderboard's own order
    assert "secondary endpoints met" in text and "[Drive-v0](runs/Drive-v0/endpoints.md)" in text
    assert text.startswith("intro\n") and text.endswith("tail\n")
    assert "python -m uno_gym.agents.benchmark.headline runs/Drive-v0 runs/Navigate-v0 --readme README.md" in text
    (second / "leaderboard.json").unlink()
    assert headline._main([str(r) for r in runs] + ["--readme", str(readme)]) == 2  # names what is missing
