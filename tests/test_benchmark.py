"""``uno-gym benchmark`` end to end on a tiny protocol: a reference run made here, its episodes reproduced, the
example plugin front-end run on the grid and paired with every reference row; a reference that does not reproduce
is refused, naming the cells and the environment that differ."""

from __future__ import annotations

import copy
import json
import sys
import time
from pathlib import Path

import pytest

from uno_gym.agents.study import benchmark as bench
from uno_gym.agents.study.protocol import load_protocol, read_block, write_protocol

ROOT = Path(__file__).resolve().parents[1]
ENV = "uno_gym/Drive-v0"


@pytest.fixture(autouse=True)
def _forget_plugins(monkeypatch):
    """Plugins a test loads (``--plugins`` or ``load_plugins``) are unregistered and forgotten afterwards, so later
    tests' studies neither list them nor import them in their workers."""
    from uno_gym import catalog, plugins

    monkeypatch.setattr(plugins, "_LOADED", [])
    before, modules = set(catalog.front_ends()), set(sys.modules)
    yield
    for name in set(catalog.front_ends()) - before:
        plugins.unregister(name)
    for name in set(sys.modules) - modules:  # imported again (registering anew) by the next test that loads them
        if str(getattr(sys.modules[name], "__file__", "") or "").startswith(str(ROOT / "examples")):
            del sys.modules[name]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The tiny protocol (2 conditions, 3 front-ends, 4 seeds, 30-step episodes) and its run, made once."""
    tmp = tmp_path_factory.mktemp("bench")
    data = read_block((ROOT / "tests" / "fixtures" / "tiny_protocol.md").read_text())
    data["reference_runs"] = {ENV: str(tmp / "reference")}
    write_protocol(data, tmp / "protocol.md")
    t0 = time.time()
    results = bench.make_reference(ENV, tmp / "protocol.md", workers=2, progress=False)
    return tmp, results, time.time() - t0


@pytest.mark.slow
def test_reference_run_records_its_protocol_and_endpoints(reference):
    tmp, results, _ = reference
    assert results["protocol"]["version"] == "tiny" and len(results["protocol"]["sha256"]) == 64
    ev = json.loads((tmp / "reference" / "endpoints.json").read_text())
    assert [r["id"] for r in ev["endpoints"]] == ["P1", "NI-blackout", "CLEAN-rgb"]
    assert (tmp / "reference" / "leaderboard.md").is_file() and (tmp / "reference" / "leaderboard.png").is_file()


@pytest.mark.slow
def test_benchmark_a_plugin_front_end_end_to_end(reference, tmp_path, capsys):
    from uno_gym.cli import main

    tmp, ref, _ = reference
    t0 = time.time()
    rc = main(["benchmark", ENV, "--plugins", "examples/max_confidence_fusion.py", "--front-ends", "maxconf",
               "--protocol", str(tmp / "protocol.md"), "--workers", "2", "--out", str(tmp_path / "out")])
    wall = time.time() - t0
    assert rc == 0
    printed = capsys.readouterr().out
    report = json.loads((tmp_path / "out" / "benchmark.json").read_text())
    rep = report["reproduction"]
    assert rep["reproduced"] and len(rep["episodes"]) >= 10 and len(rep["front_ends"]) >= 3
    assert all(not e["differs"] for e in rep["episodes"])
    assert [r["front_end"] for r in report["rows"]] == ["maxconf"]
    assert {r["front_end"] for r in report["leaderboard"]["rows"]} == {"maxconf", "rgb", "depth", "ssma"}
    assert {(c["b"], c["scope"]) for c in report["comparisons"]} >= {(b, "ood") for b in ("rgb", "depth", "ssma")}
    merged = json.loads((tmp_path / "out" / "merged_results.json").read_text())
    assert set(merged["config"]["front_ends"]) == {"rgb", "depth", "ssma", "maxconf"}
    assert {int(e["seed"]) for e in merged["pairs"]["blackout|maxconf"]["episodes"]} == {1000, 1001, 1002, 1003}
    assert "Reproduction check: reproduced exactly" in printed and "maxconf" in printed
    print(f"\nbenchmark wall time {wall:.1f} s (reference run {reference[2]:.1f} s)")


@pytest.mark.slow
def test_a_reference_that_does_not_reproduce_is_refused(reference, tmp_path):
    tmp, ref, _ = reference
    proto = load_protocol(tmp / "protocol.md")
    bad = copy.deepcopy(ref)
    first = bench.sample_cells(ref, proto)[0]
    key = f"{first['condition']}|{first['front_end']}"
    for ep in bad["pairs"][key]["episodes"]:
        if ep["seed"] == first["seed"]:
            ep["return"] += 1.0
    bad["environment"]["versions"]["torch"] = "0.0.0"
    (tmp_path / "ref").mkdir()
    (tmp_path / "ref" / "results.json").write_text(json.dumps(bad))
    with pytest.raises(ValueError) as err:
        bench.benchmark(ENV, ("rgb_only_plugin_never_built",), tmp_path / "out", tmp / "protocol.md",
                        reference=tmp_path / "ref", workers=2, progress=False)
    assert "unknown front-ends" in str(err.value)  # names are checked before anything runs
    from uno_gym.plugins import load_plugins

    load_plugins(str(ROOT / "examples" / "max_confidence_fusion.py"))
    with pytest.raises(ValueError) as err:
        bench.benchmark(ENV, ("maxconf",), tmp_path / "out", tmp / "protocol.md", reference=tmp_path / "ref",
                        workers=2, progress=False)
    text = str(err.value)
    assert "do not reproduce" in text and f"{key}|{first['seed']} (return" in text
    assert "versions.torch: '0.0.0'" in text
    assert not (tmp_path / "out" / "run").exists()  # nothing of the new front-end ran


def test_sample_is_spread_over_front_ends_and_fixed_by_the_protocol():
    data = read_block((ROOT / "tests" / "fixtures" / "tiny_protocol.md").read_text())
    from uno_gym.agents.study.protocol import parse_protocol

    proto = parse_protocol(data)
    pairs = {}
    for c in proto.conditions:
        for fe in proto.front_ends:
            eps = [{"condition": c, "front_end": fe, "seed": s, "success": True, "steps": 5, "return": 1.0}
                   for s in proto.seeds]
            pairs[f"{c}|{fe}"] = {"condition": c, "front_end": fe, "reused_from": None, "episodes": eps}
    ref = {"pairs": pairs}
    one, two = bench.sample_cells(ref, proto), bench.sample_cells(ref, proto)
    assert one == two and len(one) >= 10 and len({e["front_end"] for e in one}) >= 3
    assert len({(e["condition"], e["front_end"], e["seed"]) for e in one}) == len(one)
