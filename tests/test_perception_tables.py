"""The perception tables compare UNO++ with the best learned fusion per condition and on the OOD mean."""

import pytest

from uno_gym.perception.evaluate import ABLATION, COMPARISON, best_learned, table_rows

METHODS = (*COMPARISON, *(f"ablation:{n}" for n in ABLATION))


def _results(miou: dict[str, dict[str, float]]) -> dict:
    conds = list(miou)
    full = {c: dict.fromkeys(METHODS, 10.0) | miou[c] for c in conds}
    return {"conditions": conds, "miou": full, "sensitivity": {c: {} for c in conds}, "env_id": "test",
            "class_names": ["a", "b"],
            "class_iou": {c: {m: [50.0, None] for m in COMPARISON} for c in conds}}


def test_versus_best_picks_the_stronger_learned_fusion_per_condition_and_on_the_ood_mean():
    res = _results({
        "fog_0": {"fusenet": 60.0, "ssma": 50.0, "uno++": 59.0},
        "snow": {"fusenet": 20.0, "ssma": 30.0, "uno++": 45.0},
        "depth_shot_noise": {"fusenet": 10.0, "ssma": 5.0, "uno++": 40.0},
    })
    assert best_learned(res, ["snow", "depth_shot_noise"]) == "ssma"  # OOD means: fusenet 15, ssma 17.5
    tables = table_rows(_with_sensitivity(res))
    rows = {r[0]: r[1:] for r in tables["versus_best"]}
    assert rows["best learned fusion"] == ["fusenet", "ssma", "fusenet", "ssma"]
    assert rows["uno++ / best learned"][:3] == pytest.approx([59 / 60, 45 / 30, 40 / 10])
    assert rows["uno++ / best learned"][3] == pytest.approx(((45 + 40) / 2) / ((30 + 5) / 2))
    assert rows["uno++ - best model (points)"][0] == pytest.approx(-1.0)


def test_class_iou_tables_skip_absent_classes():
    tables = table_rows(_with_sensitivity(_results({"fog_0": {}, "snow": {}})))
    ind = {r[0]: r[1:] for r in tables["class_iou_ind"]}
    assert ind["a"][0] == pytest.approx(50.0)
    assert ind["b"][0] != ind["b"][0]  # NaN: the class never occurred


def _with_sensitivity(res: dict) -> dict:
    metrics = ("temperature", "entropy", "predictive_entropy", "mutual_information")
    res["sensitivity"] = {c: {f"{m}/{e}": 1.0 for m in metrics for e in ("rgb", "depth")} for c in res["conditions"]}
    return res


def test_readme_block_is_generated_from_results_and_only_between_its_markers(tmp_path):
    import json

    from uno_gym.cli import main

    res = _with_sensitivity(_results({
        "fog_0": {"fusenet": 60.0, "ssma": 50.0, "uno++": 59.0},
        "snow": {"fusenet": 20.0, "ssma": 30.0, "uno++": 45.0},
    }))
    res["env_id"] = "uno_gym/Drive-v0"
    res["cost"] = {m: {"params": 1000, "ms_per_frame": 1.5} for m in COMPARISON}
    out = tmp_path / "perception"
    out.mkdir()
    (out / "results.json").write_text(json.dumps(res))
    readme = tmp_path / "README.md"
    readme.write_text("intro\n<!-- perception:Drive-v0:start -->\nstale\n<!-- perception:Drive-v0:end -->\noutro\n")
    assert main(["perception", "report", str(out), "--readme", str(readme)]) == 0
    text = readme.read_text()
    assert "stale" not in text and text.startswith("intro\n") and text.endswith("outro\n")
    assert "| uno++ | 59.0 | **45.0** | **45.0** |" in text  # snow and the OOD average are UNO++'s
    assert "**1.50x**" in text  # 45 / ssma's 30 on the OOD mean
    assert (out / "tables.md").is_file()
    readme.write_text("no markers here\n")
    assert main(["perception", "report", str(out), "--readme", str(readme)]) == 2  # names the missing markers
    assert main(["perception", "report", str(tmp_path / "nowhere")]) == 2
