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


def test_spread_over_training_seeds_beside_the_shipped_figure(tmp_path):
    import json

    from uno_gym.cli import main
    from uno_gym.perception.spread import training_spread

    runs = []
    for seed, uno in ((0, 50.0), (1, 40.0), (2, 45.0)):
        res = _with_sensitivity(_results({"fog_0": {"uno++": uno + 10, "ssma": 30.0, "privileged-switch": 70.0},
                                          "snow": {"uno++": uno, "ssma": 20.0, "fusenet": 25.0, "privileged-switch": 60.0}}))
        res["weights"] = {"training_seed": seed}
        res["class_iou"] = {c: {m: [50.0, None] for m in res["miou"][c] if ":" not in m} for c in res["conditions"]}
        if seed:
            del res["miou"]["fog_0"]["uno++-gdc"], res["miou"]["snow"]["uno++-gdc"]  # calibrated for seed 0 only
        runs.append(res)
    runs[0]["intervals"] = {"ood_average": {"uno++": [44.0, 56.0]}, "average": {}, "in_dist_average": {},
                            "class_iou_ind": {}, "class_iou_ood": {}}
    runs[0]["miou_ci95"] = {c: {} for c in runs[0]["conditions"]}
    spread = training_spread(runs[0], runs[1:])
    ood = spread["miou"]["uno++"]["ood_average"]
    assert ood["shipped"] == 50.0 and ood["ci95"] == [44.0, 56.0]
    assert ood["seeds"] == {"0": 50.0, "1": 40.0, "2": 45.0}
    assert (ood["mean"], ood["min"], ood["max"]) == pytest.approx((45.0, 40.0, 50.0))
    assert spread["miou"]["uno++"]["in_dist_average"]["mean"] == pytest.approx(55.0)
    assert spread["miou"]["uno++-gdc"]["ood_average"]["seeds"] == {"0": 10.0}  # no spread where seeds lack it
    assert spread["headline_ratio"]["seeds"] == pytest.approx({"0": 2.0, "1": 1.6, "2": 1.8})  # over fusenet 25
    dirs = []
    for k, res in enumerate(runs):
        d = tmp_path / f"seed{k}"
        d.mkdir()
        (d / "results.json").write_text(json.dumps(res))
        dirs.append(d)
    assert main(["perception", "report", str(dirs[0]), "--seed-runs", f"{dirs[1]},{dirs[2]}"]) == 0
    md = (dirs[0] / "spread.md").read_text()
    assert ("| uno++ | 60.0; 55.0 (50.0-60.0), 3 seeds | 50.0 [44.0, 56.0]; 45.0 (40.0-50.0), 3 seeds | "
            "55.0; 50.0 (45.0-55.0), 3 seeds |") in md
    assert "uno++-gdc | 10.0; shipped seed only" in md and "privileged-switch (privileged)" in md
    assert "| uno++-gdc | 10.0 (seed 0 only) | 10.0 (seed 0 only) |" in md
    assert json.loads((dirs[0] / "spread.json").read_text())["training_seeds"] == [0, 1, 2]
    runs[2]["weights"]["training_seed"] = 1
    with pytest.raises(ValueError, match="share a training seed"):
        training_spread(runs[0], runs[1:])
