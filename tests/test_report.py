"""Study reports: files written, strict JSON with comparisons, failures contained, README block regenerated."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest
from test_stats import make_results  # tests/ is on sys.path (no package)

from uno_gym import cli, plots
from uno_gym.agents.study import report

OUTCOMES = {
    ("fog_0", "oracle"): [1, 1, 1, 1], ("fog_0", "uno++"): [1, 1, 1, 0], ("fog_0", "ssma"): [1, 1, 0, 0],
    ("snow", "oracle"): [1, 1, 1, 1], ("snow", "uno++"): [1, 1, 0, 0], ("snow", "ssma"): [0, 0, 0, 0],
    ("fog_rolling_in", "oracle"): [1, 1, 1, 1], ("fog_rolling_in", "uno++"): [1, 0, 0, 0],
    ("fog_rolling_in", "ssma"): [1, 0, 0, 0],
}
REUSED = {("snow", "oracle"): "fog_0", ("fog_rolling_in", "oracle"): "fog_0"}
FILES = ("results.json", "results.csv", "comparisons.csv", "results.md", "success_heatmap.png", "forest.png")


def _strict(text: str) -> dict:
    def bad(name: str):
        raise AssertionError(f"non-standard JSON constant {name}")

    return json.loads(text, parse_constant=bad)


def test_write_report_files_and_contents(tmp_path):
    res = make_results(OUTCOMES, reused=REUSED)
    report.write_report(res, tmp_path, n_boot=200)
    for name in FILES:
        assert (tmp_path / name).stat().st_size > 0, name
    data = _strict((tmp_path / "results.json").read_text())
    assert "comparisons" not in res  # the caller's dict is left alone
    comps = {(c["b"], c["scope"]): c for c in data["comparisons"]}
    assert set(data["comparisons"][0]) == {"a", "b", "scope", "ratio", "ratio_ci95", "diff", "diff_ci95", "mcnemar_p", "n"}
    # ssma has 0 OOD successes on snow: ratio infinite -> null in strict JSON; pooled OOD: uno++ 3/8 vs ssma 1/8
    assert comps[("ssma", "snow")]["ratio"] is None
    assert comps[("ssma", "ood")]["diff"] == pytest.approx(0.25) and comps[("ssma", "ood")]["ratio"] == pytest.approx(3)
    assert comps[("best_learned", "ood")]["diff"] == comps[("ssma", "ood")]["diff"] and data["best_learned"] == "ssma"
    # the oracle's 4/4 gives an upper bound of exactly 1 and its reused OOD pairs count once
    assert data["pooled"]["ood"]["oracle"]["n"] == 4 and data["pooled"]["ood"]["oracle"]["success_ci95"][1] == 1.0
    md = (tmp_path / "results.md").read_text()
    assert "1.00 [0.51, 1.00]†" in md and "by their episode seed" in md
    assert "| uno++ | best_learned (ssma) | ood | 8 | 0.25 " in md
    csv_rows = (tmp_path / "results.csv").read_text().splitlines()
    assert len(csv_rows) == 1 + len(OUTCOMES) and "snow,oracle,ood,4,4,1.0,0.51" in csv_rows[4]


def test_failing_plot_does_not_fail_the_report(tmp_path, monkeypatch, caplog):
    def boom(*args, **kwargs):
        raise RuntimeError("plotting broke")

    monkeypatch.setattr(plots, "heatmap", boom)
    with caplog.at_level(logging.WARNING, logger="uno_gym.agents.study.report"):
        report.write_report(make_results(OUTCOMES), tmp_path, n_boot=50)
    assert not (tmp_path / "success_heatmap.png").exists()
    for name in ("results.json", "results.csv", "results.md", "forest.png"):
        assert (tmp_path / name).exists(), name
    assert any("success heatmap failed" in r.getMessage() for r in caplog.records)


def test_failing_statistics_still_write_tables(tmp_path, monkeypatch):
    monkeypatch.setattr(report.stats, "comparisons", lambda *a, **k: 1 / 0)
    report.write_report(make_results(OUTCOMES), tmp_path, n_boot=50)
    data = _strict((tmp_path / "results.json").read_text())
    assert data["comparisons"] == [] and len(data["rows"]) == len(OUTCOMES)
    assert (tmp_path / "results.md").exists() and (tmp_path / "success_heatmap.png").exists()


def test_error_bars_never_negative():
    # the crash of issue 11: a Wilson bound of 0.9999999999999999 around a rate of 1.0
    err = plots.error_bars([1.0, 0.5, np.nan], [0.51, 0.2, np.nan], [0.9999999999999999, 0.8, np.nan])
    assert (err >= 0).all() and err[1, 0] == 0.0 and err[:, 1] == pytest.approx([0.3, 0.3])


def test_old_results_without_seeds_pair_by_index(tmp_path):
    res = make_results(OUTCOMES)
    for p in res["pairs"].values():  # evaluate.py's schema today: counts in "episodes", records in "per_episode"
        p["per_episode"] = [{k: v for k, v in e.items() if k != "seed"} for e in p.pop("episodes")]
        p["episodes"] = len(p["per_episode"])
    report.write_report(res, tmp_path, n_boot=50)
    assert "by episode index" in (tmp_path / "results.md").read_text()
    assert _strict((tmp_path / "results.json").read_text())["pairing"] == "index"


def test_cli_report_rewrites_readme_block(tmp_path):
    d = tmp_path / "docs" / "study"
    d.mkdir(parents=True)
    (d / "results.json").write_text(json.dumps(make_results(OUTCOMES, reused=REUSED)))
    readme = tmp_path / "README.md"
    start, end = report.readme_markers("Drive-v0")
    readme.write_text(f"# title\n\nbefore\n\n{start}\nstale hand-typed table\n{end}\n\nafter\n")
    assert cli.main(["report", str(d), "--readme", str(readme), "--n-boot", "100"]) == 0
    text = readme.read_text()
    assert "stale" not in text and text.startswith("# title\n\nbefore\n\n") and text.endswith("\n\nafter\n")
    assert "[docs/study/results.md](docs/study/results.md)" in text and "best_learned (ssma)" in text
    assert "![success per condition and front-end](docs/study/success_heatmap.png)" in text
    assert cli.main(["report", str(d), "--readme", str(readme), "--n-boot", "100"]) == 0
    assert readme.read_text() == text  # regenerated from the files: idempotent


def test_cli_report_bad_input_exits_2(tmp_path, capsys):
    assert cli.main(["report", str(tmp_path)]) == 2
    assert "no results.json" in capsys.readouterr().err
    (tmp_path / "results.json").write_text(json.dumps(make_results(OUTCOMES)))
    assert cli.main(["report", str(tmp_path), "--a", "nope"]) == 2
    assert "valid: ['oracle', 'uno++', 'ssma']" in capsys.readouterr().err
    readme = tmp_path / "README.md"
    readme.write_text("no markers here\n")
    assert cli.main(["report", str(tmp_path), "--readme", str(readme), "--n-boot", "10"]) == 2
    assert "<!-- study:Drive-v0:start -->" in capsys.readouterr().err
