"""The -cl front-ends: δ^k as the Noisy-Or link probability, loop statistics, and choosing k on validation degradations."""

from __future__ import annotations

import json

import pytest
import torch

from uno_gym import catalog, conditions
from uno_gym.fusion import noisy_or
from uno_gym.uno import uno_fuse


def _logits():
    g = torch.Generator().manual_seed(0)
    return torch.randn(2, 1, 4, 3, 3, generator=g) * 3  # (E=2 experts, B=1, C=4, 3x3)


def test_link_power_zero_is_the_papers_rule(fixed_delta):
    z = _logits()
    paper, _ = uno_fuse(z, {}, fixed_delta([[0.3], [1.0]]))
    same, _ = uno_fuse(z, {}, fixed_delta([[0.3], [1.0]]), link_power=0.0)
    torch.testing.assert_close(paper, same)


def test_a_dead_expert_drops_out_instead_of_adding_uniform_evidence(fixed_delta):
    z = _logits()
    depth_only = torch.softmax(z[1], dim=1)
    # the paper's rule: δ -> 0 makes the RGB expert uniform, which Noisy-Or still adds to every class
    paper, _ = uno_fuse(z, {}, fixed_delta([[1e-4], [1.0]]))
    uniform = torch.full_like(depth_only, 0.25)
    torch.testing.assert_close(paper, noisy_or({"rgb": uniform, "depth": depth_only}), atol=1e-3, rtol=0)
    assert float((paper - depth_only).abs().max()) > 0.05
    # with links, its weight δ^k -> 0: the fused map is the healthy expert's
    linked, _ = uno_fuse(z, {}, fixed_delta([[1e-4], [1.0]]), link_power=2.0)
    torch.testing.assert_close(linked, depth_only, atol=1e-4, rtol=0)
    torch.testing.assert_close(linked.sum(1), torch.ones(1, 3, 3))


def test_healthy_experts_are_untouched_by_links(fixed_delta):
    z = _logits()
    torch.testing.assert_close(uno_fuse(z, {}, fixed_delta([[1.0], [1.0]]), link_power=3.0)[0],
                               uno_fuse(z, {}, fixed_delta([[1.0], [1.0]]))[0])


def test_validation_degradations_are_disjoint_from_every_study_condition():
    study = set(conditions.names()) | {c.name for s in conditions.SCHEDULES for _, c in conditions.resolve_schedule(s)}
    validation = (*catalog.VALIDATION_DEGRADATIONS, *catalog.VALIDATION_SENSOR_FAILURES)
    assert not study & set(validation)
    corruptions = {(c.modality, c.corruption) for c in map(conditions.resolve, study) if c.corruption}
    for name in validation:
        cond = conditions.resolve(name)
        assert cond.corruption is not None and (cond.modality, cond.corruption) not in corruptions


def test_relative_link_leaves_agreeing_experts_as_the_paper_fuses_them(fixed_delta):
    z = _logits()
    for d in (1.0, 0.5, 0.2):  # equal δ: every relative link is 1, whatever k
        paper, _ = uno_fuse(z, {}, fixed_delta([[d], [d]]))
        rel, _ = uno_fuse(z, {}, fixed_delta([[d], [d]]), link_power=20.0, link="relative")
        torch.testing.assert_close(rel, paper)
    # the absolute link δ^k would fade both experts alike and move the result away from the paper's
    absolute, _ = uno_fuse(z, {}, fixed_delta([[0.5], [0.5]]), link_power=4.0)
    assert float((absolute - uno_fuse(z, {}, fixed_delta([[0.5], [0.5]]))[0]).abs().max()) > 1e-3


def test_relative_link_hands_the_map_to_the_trusted_expert(fixed_delta):
    z = _logits()
    depth = torch.softmax(z[1] * 0.9, dim=1)  # the trusted expert, calibrated by its own δ
    rel, delta = uno_fuse(z, {}, fixed_delta([[0.3], [0.9]]), link_power=20.0, link="relative")
    torch.testing.assert_close(rel, depth, atol=1e-6, rtol=0)
    torch.testing.assert_close(delta, torch.tensor([[0.3], [0.9]]))  # δ itself is reported unchanged
    mild, _ = uno_fuse(z, {}, fixed_delta([[0.3], [0.9]]), link_power=2.0, link="relative")
    paper, _ = uno_fuse(z, {}, fixed_delta([[0.3], [0.9]]))
    assert float((mild - depth).abs().max()) < float((paper - depth).abs().max())  # k moves it monotonically


def test_relative_link_mutes_the_leak_with_the_failing_expert(fixed_delta):
    z = _logits()
    leak = torch.randn(1, 4, 3, 3, generator=torch.Generator().manual_seed(3)) * 3
    rel, delta = uno_fuse(z, {}, fixed_delta([[0.3], [0.9]]), leak_logits=leak, link_power=20.0, link="relative")
    assert torch.allclose(delta[2], torch.tensor([0.3]))  # the leak's δ is the experts' min
    torch.testing.assert_close(rel, torch.softmax(z[1] * 0.9, dim=1), atol=1e-6, rtol=0)


@pytest.mark.slow
def test_gd_front_ends_need_the_chosen_relative_link(tiny_study, tmp_path):
    import shutil

    from uno_gym.perception import load_front_end, loop_calibration

    root, _, _ = tiny_study
    weights = tmp_path / "w"
    shutil.copytree(root / "weights", weights)
    fe = load_front_end("uno++-gd", env="Navigate", weights=weights)
    assert fe.module.link_power == 6.0 and fe.module.link == "relative" and fe.module.leak is not None
    assert load_front_end("uno-gd", env="Navigate", weights=weights, link_power=2.0).module.link_power == 2.0
    loop_calibration.update(weights, {}, drop=["relative_link_power"])
    with pytest.raises(ValueError, match="calibrate link|choose-link"):
        load_front_end("uno++-gd", env="Navigate", weights=weights)
    assert load_front_end("uno++-cl", env="Navigate", weights=weights).module.link_power == 2.0


def test_relative_link_choice_rule():
    from uno_gym.agents.calibrate.choose_link import candidate_name, choose

    ind, val = ("fog_0", "fog_50"), ("contrast", "signal_loss")
    table = {candidate_name(0): {"fog_0": 1.0, "fog_50": 1.0, "contrast": 0.5, "signal_loss": 0.2},
             candidate_name(2): {"fog_0": 1.0, "fog_50": 0.9, "contrast": 0.6, "signal_loss": 0.8},
             candidate_name(6): {"fog_0": 0.5, "fog_50": 0.5, "contrast": 1.0, "signal_loss": 1.0},  # hurts in dist.
             candidate_name(20): {"fog_0": 1.0, "fog_50": 0.95, "contrast": 0.6, "signal_loss": 0.8}}  # ties k = 2
    k, summary = choose(table, (0.0, 2.0, 6.0, 20.0), ind, val)
    assert k == 2.0 and summary["6"]["validation"] == 1.0 and summary["0"]["in_distribution"] == 1.0


@pytest.mark.slow
def test_cl_front_ends_need_the_loop_file(tiny_study, tmp_path):
    import shutil

    from uno_gym.perception import load_front_end

    root, _, _ = tiny_study
    weights = tmp_path / "w"
    shutil.copytree(root / "weights", weights)
    fe = load_front_end("uno++-cl", env="Navigate", weights=weights)
    assert fe.module.link_power == 2.0 and fe.module.stats is not None
    (weights / "calibration_loop.json").unlink()
    manifest = json.loads((weights / "manifest.json").read_text())
    manifest["sha256"].pop("calibration_loop.json")
    (weights / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match="calibrate loop|calibrate-loop"):
        load_front_end("uno-cl", env="Navigate", weights=weights)
    load_front_end("uno", env="Navigate", weights=weights)  # the paper's front-ends do not need it


@pytest.mark.slow
def test_link_power_is_chosen_on_validation_degradations(tiny_study):
    from uno_gym.agents.calibrate.loop import choose_link_power
    from uno_gym.uncertainty import CalibrationStats

    root, _, _ = tiny_study
    stats = CalibrationStats.load(root / "weights" / "calibration.json")
    k, table = choose_link_power(root / "weights", root / "data", stats, (0.0, 2.0), progress=False)
    assert k in (0.0, 2.0) and table["chosen"] == k
    assert set(table["miou"]["2.0"]["uno++-cl"]) == {"fog_0", "fog_50", *catalog.VALIDATION_DEGRADATIONS}
    s = table["summary"]
    best = max((0.0, 2.0), key=lambda c: (s[str(c)]["validation_degradations"], -c))
    if s[str(best)]["in_distribution"] >= s["0.0"]["in_distribution"] - 1.0:
        assert k == best
    else:
        assert k == 0.0


def test_link_choice_runs_on_validation_conditions_only():
    from uno_gym.agents.calibrate.choose_link import success_table, validation_conditions

    train, validation = validation_conditions()
    assert train == ("fog_0", "fog_50")
    assert set(validation) == {*catalog.VALIDATION_DEGRADATIONS, *catalog.VALIDATION_SENSOR_FAILURES}
    study = set(conditions.names()) | set(conditions.SCHEDULES)
    assert not study & set(validation)
    eps = [{"front_end": "a", "condition": "fog_0", "success": s} for s in (True, False, True, True)]
    assert success_table({"pairs": {"x": {"episodes": eps}}}) == {"a": {"fog_0": 0.75}}


def test_link_candidates_plugin_registers_every_candidate():
    import uno_gym
    from uno_gym.agents.calibrate import choose_link

    with uno_gym.registry_scope():  # the candidates are gone afterwards
        import uno_gym.agents.calibrate.link_candidates as cand  # registers on import

        for k in choose_link.CANDIDATES:
            entry = catalog.front_end(choose_link.candidate_name(k))
            assert entry.kind == "plugin" and entry.factory == f"{cand.__name__}:candidate_{k:g}"
            assert getattr(cand, f"candidate_{k:g}").k == k
        with pytest.raises(AttributeError):
            cand.something_else  # noqa: B018
        for k in choose_link.CANDIDATES:  # the -gdc front-end's candidates, from their own factories
            entry = catalog.front_end(choose_link.candidate_name(k, "uno++-gdc"))
            assert entry.factory == f"{cand.__name__}:consistency_candidate_{k:g}"
            built = getattr(cand, f"consistency_candidate_{k:g}")
            assert (built.front_end, built.k) == ("uno++-gdc", k)
