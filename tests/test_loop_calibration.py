"""The -cl front-ends: δ^k as the Noisy-Or link probability, loop statistics, and choosing k on validation degradations."""

from __future__ import annotations

import json

import pytest
import torch

from uno_gym import catalog, conditions
from uno_gym.fusion import noisy_or
from uno_gym.uno import uno_fuse


class _FixedDelta(torch.nn.Module):
    """A calibrator stand-in returning given δ (E, B), whatever the metrics."""

    metrics = ("entropy",)

    def __init__(self, delta):
        super().__init__()
        self.delta = torch.as_tensor(delta, dtype=torch.float32)

    def forward(self, values):
        return self.delta


def _logits():
    g = torch.Generator().manual_seed(0)
    return torch.randn(2, 1, 4, 3, 3, generator=g) * 3  # (E=2 experts, B=1, C=4, 3x3)


def test_link_power_zero_is_the_papers_rule():
    z = _logits()
    paper, _ = uno_fuse(z, {}, _FixedDelta([[0.3], [1.0]]))
    same, _ = uno_fuse(z, {}, _FixedDelta([[0.3], [1.0]]), link_power=0.0)
    torch.testing.assert_close(paper, same)


def test_a_dead_expert_drops_out_instead_of_adding_uniform_evidence():
    z = _logits()
    depth_only = torch.softmax(z[1], dim=1)
    # the paper's rule: δ -> 0 makes the RGB expert uniform, which Noisy-Or still adds to every class
    paper, _ = uno_fuse(z, {}, _FixedDelta([[1e-4], [1.0]]))
    uniform = torch.full_like(depth_only, 0.25)
    torch.testing.assert_close(paper, noisy_or({"rgb": uniform, "depth": depth_only}), atol=1e-3, rtol=0)
    assert float((paper - depth_only).abs().max()) > 0.05
    # with links, its weight δ^k -> 0: the fused map is the healthy expert's
    linked, _ = uno_fuse(z, {}, _FixedDelta([[1e-4], [1.0]]), link_power=2.0)
    torch.testing.assert_close(linked, depth_only, atol=1e-4, rtol=0)
    torch.testing.assert_close(linked.sum(1), torch.ones(1, 3, 3))


def test_healthy_experts_are_untouched_by_links():
    z = _logits()
    torch.testing.assert_close(uno_fuse(z, {}, _FixedDelta([[1.0], [1.0]]), link_power=3.0)[0],
                               uno_fuse(z, {}, _FixedDelta([[1.0], [1.0]]))[0])


def test_validation_degradations_are_disjoint_from_every_study_condition():
    study = set(conditions.names()) | {c.name for s in conditions.SCHEDULES for _, c in conditions.resolve_schedule(s)}
    assert not study & set(catalog.VALIDATION_DEGRADATIONS)
    for name in catalog.VALIDATION_DEGRADATIONS:
        assert conditions.resolve(name).corruption is not None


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
    with pytest.raises(ValueError, match="calibrate-loop"):
        load_front_end("uno-cl", env="Navigate", weights=weights)
    load_front_end("uno", env="Navigate", weights=weights)  # the paper's front-ends do not need it


@pytest.mark.slow
def test_link_power_is_chosen_on_validation_degradations(tiny_study):
    from uno_gym.agents.study.calibrate_loop import choose_link_power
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
