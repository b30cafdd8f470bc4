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

from uno_gym.agents.benchmark import benchmark as bench
from uno_gym.agents.benchmark.protocol import load_protocol, read_block, write_protocol

ROOT = Path(__file__).resolve().parents[1]
ENV = "uno_gym/Drive-v0"


@pytest.fixture(autouse=True)
def _forget_plugins(monkeypatch):
    """Plugins a test loads (``--plugins`` or ``load_plugins``) are undone and their modules forgotten afterwards
    (``uno_gym.registry_scope``: the next test that loads them imports them anew), so later tests' studies neither
    list them nor import them in their workers."""
    import uno_gym
    from uno_gym import plugins

    monkeypatch.setattr(plugins, "_LOADED", [])
    with uno_gym.registry_scope():
        yield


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
    from uno_gym.provenance import git_state, sha256_file, source_root

    code = git_state(source_root(), exclude=(tmp / "reference",))
    assert results["git"]["commit"] == code["commit"] and results["git"]["clean"] == code["clean"]
    assert results["protocol"] == {"file": str(tmp / "protocol.md"), "version": "tiny",
                                   "sha256": sha256_file(tmp / "protocol.md"), "frozen_commit": "0000000",
                                   "head_commit": code["commit"], "clean": code["clean"]}  # a test protocol: unchecked
    run = json.loads((tmp / "reference" / "run.json").read_text())
    assert run["config"]["protocol"] == {"sha256": results["protocol"]["sha256"], "frozen_commit": "0000000"}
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
    entry = json.loads((tmp_path / "out" / "rows" / "maxconf.json").read_text())
    assert entry["format"] == "uno-gym leaderboard entry" and entry["row"] == report["rows"][0]
    assert entry["reproduction"]["reproduced"] and entry["reproduction"]["episodes"] >= 10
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
    from uno_gym.agents.benchmark.protocol import parse_protocol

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


@pytest.mark.slow
def test_an_edited_plugin_does_not_resume_into_its_old_episodes(reference, tmp_path):
    """The benchmark's resume config holds the plugin's source hash: the same --out after an edit is refused."""
    from uno_gym.plugins import load_plugins

    tmp, _, _ = reference
    plugin = tmp_path / "maxconf_edited_plugin.py"
    plugin.write_text((ROOT / "examples" / "max_confidence_fusion.py").read_text())
    load_plugins(str(plugin))
    bench.benchmark(ENV, ("maxconf",), tmp_path / "out", tmp / "protocol.md", workers=2, progress=False)
    plugin.write_text(plugin.read_text() + "\n# edited after the first run\n")
    with pytest.raises(ValueError, match=r"different config \(differs in \['plugins_sha256'\]\)"):
        bench.benchmark(ENV, ("maxconf",), tmp_path / "out", tmp / "protocol.md", workers=2, progress=False)
    sys.modules.pop("uno_gym_plugin_maxconf_edited_plugin", None)


# ---------------------------------------------------------------------- the protocol's run is on the frozen code
def _git(root, *args: str) -> str:
    import subprocess

    return subprocess.run(["git", "-C", str(root), *args], check=True, capture_output=True, text=True).stdout.strip()


@pytest.fixture
def frozen(tmp_path):
    """A checkout frozen as the protocol says: commit X (the code), then Y = X + the protocol file naming X."""
    from dataclasses import replace

    from uno_gym.agents.benchmark.protocol import parse_protocol

    repo = tmp_path / "repo"
    (repo / "docs").mkdir(parents=True)
    _git(repo, "init", "-q")
    for k, v in (("user.email", "t@example.com"), ("user.name", "t"), ("commit.gpgsign", "false")):
        _git(repo, "config", k, v)
    (repo / "code.py").write_text("x = 1\n")
    _git(repo, "add", "code.py")
    _git(repo, "commit", "-q", "-m", "X: the frozen code")
    x = _git(repo, "rev-parse", "HEAD")
    proto = replace(parse_protocol(read_block((ROOT / "tests" / "fixtures" / "tiny_protocol.md").read_text())),
                    status="frozen", frozen_commit=x)
    (repo / "docs" / "protocol.md").write_text(f"frozen_commit {x}\n")
    _git(repo, "add", "docs/protocol.md")
    _git(repo, "commit", "-q", "-m", "Y: the protocol")
    return repo, proto, x, _git(repo, "rev-parse", "HEAD")


def test_the_frozen_code_check_accepts_the_frozen_commit_and_the_protocol_commit(frozen):
    repo, proto, x, y = frozen
    file = repo / "docs" / "protocol.md"
    state = bench.check_frozen_code(proto, file, exclude=(repo / "out",), root=repo)
    assert state == {"commit": y, "clean": True, "dirty": []}
    (repo / "out").mkdir()
    (repo / "out" / "episodes.jsonl").write_text("{}\n")  # the run's own output
    bench.check_frozen_code(proto, file, exclude=(repo / "out",), root=repo)
    _git(repo, "checkout", "-q", x)  # HEAD = the frozen commit itself
    bench.check_frozen_code(proto, repo / "elsewhere.md", exclude=(repo / "out",), root=repo)


def test_the_frozen_code_check_names_commits_changed_and_dirty_paths(frozen, tmp_path):
    from dataclasses import replace

    repo, proto, x, y = frozen
    file = repo / "docs" / "protocol.md"
    (repo / "notes.txt").write_text("")  # untracked
    (repo / "code.py").write_text("x = 2\n")  # modified
    with pytest.raises(ValueError) as err:
        bench.check_frozen_code(proto, file, exclude=(repo / "out",), root=repo)
    assert "uncommitted changes" in str(err.value) and "'code.py'" in str(err.value) and "notes.txt" in str(err.value)
    _git(repo, "commit", "-q", "-am", "Z: a change to the code after the freeze")
    (repo / "notes.txt").unlink()
    z = _git(repo, "rev-parse", "HEAD")
    with pytest.raises(ValueError) as err:
        bench.check_frozen_code(proto, file, root=repo)
    text = str(err.value)
    assert f"HEAD {z} differs from the frozen commit {x} in 1 path(s)" in text and "['code.py']" in text
    assert "uncommitted" not in text
    _git(repo, "checkout", "-q", "--orphan", "other")  # a history that does not contain X
    _git(repo, "commit", "-q", "-m", "unrelated")
    w = _git(repo, "rev-parse", "HEAD")
    with pytest.raises(ValueError, match=f"HEAD {w} is neither the frozen commit {x} nor a descendant of it"):
        bench.check_frozen_code(proto, file, root=repo)
    with pytest.raises(ValueError, match="the frozen commit 1234abc is not a commit of the checkout"):
        bench.check_frozen_code(replace(proto, frozen_commit="1234abc"), file, root=repo)
    with pytest.raises(ValueError, match="is not a git checkout"):
        bench.check_frozen_code(proto, file, root=tmp_path / "nothing")


def test_make_reference_refuses_a_frozen_protocol_on_other_code_before_any_episode(tmp_path):
    """A protocol that is not of status ``test`` runs only on its frozen code (here: a commit that does not exist)."""
    data = read_block((ROOT / "tests" / "fixtures" / "tiny_protocol.md").read_text())
    data.update(status="frozen", frozen_commit="f" * 40, episodes_per_pair=30,
                seeds={"block": "confirmatory_study", "start": 500_000},
                reference_runs={ENV: str(tmp_path / "reference")})
    write_protocol(data, tmp_path / "protocol.md")
    with pytest.raises(ValueError, match=f"frozen_commit {'f' * 40}.*the code is not the frozen code: the frozen "
                                         f"commit {'f' * 40} is not a commit"):
        bench.make_reference(ENV, tmp_path / "protocol.md", workers=1, progress=False)
    assert not (tmp_path / "reference").exists()
