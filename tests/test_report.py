"""Study reports: files written, strict JSON with comparisons, failures contained, README block regenerated."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest
from test_stats import make_results  # tests/ is on sys.path (no package)

from uno_gym import cli, plots
from uno_gym.agents.report import report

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
    assert set(data["comparisons"][0]) == {"a", "b", "scope", "ratio", "ratio_ci95", "diff", "diff_ci95", "p", "test", "n",
                                           "n_conditions"}
    # ssma has 0 OOD successes on snow: ratio infinite -> null in strict JSON; pooled OOD: uno++ 3/8 vs ssma 1/8
    assert comps[("ssma", "snow")]["ratio"] is None
    assert comps[("ssma", "ood")]["diff"] == pytest.approx(0.25) and comps[("ssma", "ood")]["ratio"] == pytest.approx(3)
    assert comps[("best_learned", "ood")]["diff"] == comps[("ssma", "ood")]["diff"] and data["best_learned"] == "ssma"
    # OOD per seed (snow + fog_rolling_in): uno++ - ssma = [1, 1, 0, 0] -> 2 nonzero seeds, sign-flip p = 2/4
    assert comps[("ssma", "ood")]["n"] == 4 and comps[("ssma", "ood")]["n_conditions"] == 2
    assert comps[("ssma", "ood")]["p"] == pytest.approx(0.5)
    assert comps[("ssma", "ood")]["test"] == "exact seed sign-flip permutation"
    assert comps[("ssma", "snow")]["test"] == "exact McNemar" and comps[("ssma", "snow")]["p"] == pytest.approx(0.5)
    # the oracle's 4/4 gives an upper bound of exactly 1 and its reused OOD pairs are one measurement per seed
    oracle = data["pooled"]["ood"]["oracle"]
    assert oracle["n_eff"] == pytest.approx(4) and oracle["measurements"] == 4 and oracle["success_ci95"][1] == 1.0
    md = (tmp_path / "results.md").read_text()
    assert "1.00 [0.51, 1.00]†" in md and "by their episode seed" in md
    assert ("| uno++ | best_learned (ssma) | ood | 4 x 2 | 0.25 [0.00, 0.75] | 3.00 [1.00, inf] | 0.500 | "
            "exact seed sign-flip permutation |") in md
    assert "| uno++ | ssma | snow | 4 x 1 | 0.50 " in md and md.count("| exact McNemar |") >= 6
    # uno++ pooled OOD: per-seed means [1, 1/2, 0, 0], p = 3/8 -> n_eff = (15/64) / (176/4096) = 60/11, not 8 cells
    assert data["pooled"]["ood"]["uno++"]["n_eff"] == pytest.approx(60 / 11)
    assert "| **pooled OOD** | 2 conditions | **1.00** [0.51, 1.00] (n_eff=4) | **0.38** [0.11, 0.74] (n_eff=5) |" in md
    # the footnotes: unit, seeds, how reused arms enter
    assert "**What is counted.** The unit is the episode seed" in md
    assert "*pooled OOD* (2 conditions: snow, fog_rolling_in): n = 4 seeds, not 4 x 2 cells" in md
    assert "oracle: 1 distinct measurement per seed (fog_0 repeated in 2 of the 2 conditions)" in md
    assert "*One condition* (per-condition rows, and a pooled scope holding one condition): n = 4 seeds" in md
    assert "seed-clustered effective sample size n_eff" in md and "McNemar p on the discordant pairs" not in md
    comp_csv = (tmp_path / "comparisons.csv").read_text().splitlines()
    assert comp_csv[0] == ("a,b,scope,n_seeds,n_conditions,diff,diff_ci95_low,diff_ci95_high,ratio,ratio_ci95_low,"
                           "ratio_ci95_high,p,test")
    assert any(r.startswith("uno++,ssma,ood,4,2,0.25,") and r.endswith(",0.5,exact seed sign-flip permutation")
               for r in comp_csv)
    csv_rows = (tmp_path / "results.csv").read_text().splitlines()
    assert len(csv_rows) == 1 + len(OUTCOMES) and "snow,oracle,ood,4,4,1.0,0.51" in csv_rows[4]


def test_failing_plot_does_not_fail_the_report(tmp_path, monkeypatch, caplog):
    def boom(*args, **kwargs):
        raise RuntimeError("plotting broke")

    monkeypatch.setattr(plots, "heatmap", boom)
    with caplog.at_level(logging.WARNING, logger="uno_gym.agents.report.report"):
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


def test_results_without_seeds_are_not_paired(tmp_path, capsys, caplog):
    res = make_results(OUTCOMES)
    for p in res["pairs"].values():  # an old schema: counts in "episodes", seedless records in "per_episode"
        p["per_episode"] = [{k: v for k, v in e.items() if k != "seed"} for e in p.pop("episodes")]
        p["episodes"] = len(p["per_episode"])
    with caplog.at_level(logging.WARNING, logger="uno_gym.agents.report.report"):
        report.write_report(res, tmp_path, n_boot=50)  # tables still written, no comparisons by index
    data = _strict((tmp_path / "results.json").read_text())
    assert data["comparisons"] == [] and "pairing" not in data and len(data["rows"]) == len(OUTCOMES)
    assert any("paired comparisons failed" in r.getMessage() for r in caplog.records)
    assert "by episode index" not in (tmp_path / "results.md").read_text()
    assert cli.main(["study", "report", str(tmp_path)]) == 2  # the CLI refuses outright
    assert "no 'seed'" in capsys.readouterr().err


def test_cli_report_rewrites_readme_block(tmp_path):
    d = tmp_path / "docs" / "study"
    d.mkdir(parents=True)
    (d / "results.json").write_text(json.dumps(make_results(OUTCOMES, reused=REUSED)))
    readme = tmp_path / "README.md"
    start, end = report.readme_markers("Drive-v0")
    readme.write_text(f"# title\n\nbefore\n\n{start}\nstale hand-typed table\n{end}\n\nafter\n")
    assert cli.main(["study", "report", str(d), "--readme", str(readme), "--n-boot", "100"]) == 0
    text = readme.read_text()
    assert "stale" not in text and text.startswith("# title\n\nbefore\n\n") and text.endswith("\n\nafter\n")
    assert "[docs/study/results.md](docs/study/results.md)" in text and "best_learned (ssma)" in text
    assert "| p | test |" in text and "**What is counted.**" in text and "n_eff" in text
    assert "![success per condition and front-end](docs/study/success_heatmap.png)" in text
    assert cli.main(["study", "report", str(d), "--readme", str(readme), "--n-boot", "100"]) == 0
    assert readme.read_text() == text  # regenerated from the files: idempotent


def test_cli_report_bad_input_exits_2(tmp_path, capsys):
    assert cli.main(["study", "report", str(tmp_path)]) == 2
    assert "no results.json" in capsys.readouterr().err
    (tmp_path / "results.json").write_text(json.dumps(make_results(OUTCOMES)))
    assert cli.main(["study", "report", str(tmp_path), "--a", "nope"]) == 2
    assert "valid: ['oracle', 'uno++', 'ssma']" in capsys.readouterr().err
    readme = tmp_path / "README.md"
    readme.write_text("no markers here\n")
    assert cli.main(["study", "report", str(tmp_path), "--readme", str(readme), "--n-boot", "10"]) == 2
    assert "<!-- study:Drive-v0:start -->" in capsys.readouterr().err


def test_single_condition_study_footnotes_name_mcnemar_only(tmp_path):
    clean = {k: v for k, v in OUTCOMES.items() if k[0] == "fog_0"}
    report.write_report(make_results(clean), tmp_path, n_boot=50)
    md = (tmp_path / "results.md").read_text()
    assert "| uno++ | ssma | clean | 4 x 1 | 0.25 " in md and "| exact McNemar |" in md
    assert "sign-flip" not in md and "p treats the scope's conditions as fixed" not in md
    assert "*One condition* (per-condition rows, and a pooled scope holding one condition): n = 4 seeds" in md


def test_degradation_table_compares_the_subject_with_the_healthy_sensor(tmp_path):
    outcomes = {
        ("fog_0", "rgb"): [1, 1, 1, 1], ("fog_0", "depth"): [1, 1, 1, 1],
        ("fog_0", "uno++"): [1, 1, 1, 1], ("fog_0", "new"): [1, 1, 1, 1],
        ("blackout", "rgb"): [0, 0, 0, 0], ("blackout", "depth"): [1, 1, 1, 1],  # RGB dead, depth healthy
        ("blackout", "uno++"): [1, 0, 0, 0], ("blackout", "new"): [1, 1, 1, 1],
        ("depth_shot_noise", "rgb"): [1, 1, 1, 1], ("depth_shot_noise", "depth"): [0, 0, 0, 0],
        ("depth_shot_noise", "uno++"): [1, 1, 1, 1], ("depth_shot_noise", "new"): [1, 1, 1, 0],
        ("fog_rolling_in", "rgb"): [0, 0, 0, 0], ("fog_rolling_in", "depth"): [1, 1, 1, 1],
        ("fog_rolling_in", "uno++"): [1, 1, 0, 0], ("fog_rolling_in", "new"): [1, 0, 0, 0],
    }
    rep = report.build_report(make_results(outcomes), a="new", n_boot=50)
    rows = {r["condition"]: r for r in report.degradation_rows(rep, "new")}
    assert set(rows) == {"blackout", "depth_shot_noise", "fog_rolling_in"}  # fog_0 degrades nothing
    assert rows["blackout"]["sensor"] == "rgb" and rows["depth_shot_noise"]["sensor"] == "depth"
    assert rows["blackout"]["meets_share"] and rows["blackout"]["meets_reference"]
    assert rows["depth_shot_noise"]["share_of_best_single"] == pytest.approx(0.75)
    assert not rows["depth_shot_noise"]["meets_share"] and not rows["depth_shot_noise"]["meets_reference"]
    assert not rows["fog_rolling_in"]["meets_reference"]
    md = "\n".join(report.degradation_table(rep, "new"))
    assert "under 1 of 3 one-sensor conditions and uno++'s success under 1 of 3" in md
    assert report.degradation_rows(rep, "uno++") == []  # the paper's method is the reference, not a subject
    report.write_report(make_results(outcomes), tmp_path, a="new", n_boot=50)
    assert "## Graceful degradation: new" in (tmp_path / "results.md").read_text()


def test_evaluate_prints_a_summary_of_at_most_40_lines(tmp_path, capsys):
    """The main job's terminal output: the success table and where the report is, never the whole report; a grid
    larger than the line budget is cut with a pointer to the report."""
    from uno_gym.agents.engine.run import print_summary

    report.write_report(make_results(OUTCOMES, reused=REUSED), tmp_path, n_boot=50)
    print_summary(tmp_path)
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) <= report.SUMMARY_LINES
    assert lines[2].split() == ["condition", "kind", "oracle", "uno++", "ssma"]
    assert any(line.split()[:3] == ["snow", "ood", "1.00†"] for line in lines)
    assert any(line.startswith("pooled OOD") for line in lines)
    assert lines[-1].startswith(f"Full report: {tmp_path / 'results.md'}") and "results.csv" in lines[-1]
    many = {(f"fog_{k}", fe): [1, 0] for k in range(0, 100, 2) for fe in ("oracle", "uno++")}
    big = report.build_report(make_results(many), n_boot=20)
    lines = report.summary_lines(big, tmp_path)
    assert len(lines) == report.SUMMARY_LINES and any("more conditions: see the report" in line for line in lines)
    assert lines[-1].startswith("Full report:")
