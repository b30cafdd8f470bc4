"""Fusion rules, calibrated probabilities and temperature scaling (uno_gym.fusion)."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from uno_gym.fusion import (
    FUSION_RULES,
    apply_temperature,
    calibrated_probs,
    fit_temperature,
    get_fusion_rule,
    noisy_or,
    soft_average,
    soft_mult,
    validate_experts,
)

FAST = settings(max_examples=50, deadline=None)


def _p(*values: float) -> torch.Tensor:
    """A single-pixel probability map (1, C, 1, 1)."""
    return torch.tensor(values, dtype=torch.float64).reshape(1, -1, 1, 1)


def _flat(x: torch.Tensor) -> list[float]:
    return x.reshape(-1).tolist()


def _random_experts(seed: int, n: int, classes: int, scale: float, size=(2, 3, 3)) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    b, h, w = size
    return {f"e{i}": torch.softmax(torch.randn(b, classes, h, w, generator=g) * scale, dim=1) for i in range(n)}


# ---------------------------------------------------------------- the paper's Figure 3 toy example


def test_figure3_noisy_or_vs_product():
    # Expert 1 is confident in class 1; expert 2 is uncertain but leans to class 2.
    e1, e2 = _p(0.7, 0.1, 0.1, 0.1), _p(0.05, 0.4, 0.3, 0.25)
    # Noisy-Or: I = 1 - (1-p1)(1-p2) = [1-.3*.95, 1-.9*.6, 1-.9*.7, 1-.9*.75] = [.715, .46, .37, .325],
    #   sum 1.87 -> [.38235, .24599, .19786, .17380]: class 1 wins.
    # Product: [.7*.05, .1*.4, .1*.3, .1*.25] = [.035, .04, .03, .025], sum .13
    #   -> [.26923, .30769, .23077, .19231]: class 2 wins.
    no = noisy_or({"e1": e1, "e2": e2})
    sm = soft_mult({"e1": e1, "e2": e2})
    assert _flat(no) == pytest.approx([0.715 / 1.87, 0.46 / 1.87, 0.37 / 1.87, 0.325 / 1.87], abs=1e-9)
    assert _flat(sm) == pytest.approx([0.035 / 0.13, 0.04 / 0.13, 0.03 / 0.13, 0.025 / 0.13], abs=1e-9)
    assert no.argmax(1).item() == 0 and sm.argmax(1).item() == 1
    # A third expert, confident in class 2: [.05, .85, .05, .05].
    # Noisy-Or: I = [1-.3*.95*.95, 1-.9*.6*.15, 1-.9*.7*.95, 1-.9*.75*.95] = [.72925, .919, .4015, .35875]
    # Product: [.00175, .034, .0015, .00125]. Both now pick class 2.
    e3 = _p(0.05, 0.85, 0.05, 0.05)
    no3 = noisy_or({"e1": e1, "e2": e2, "e3": e3})
    sm3 = soft_mult({"e1": e1, "e2": e2, "e3": e3})
    i3 = [0.72925, 0.919, 0.4015, 0.35875]
    assert _flat(no3) == pytest.approx([v / sum(i3) for v in i3], abs=1e-9)
    assert no3.argmax(1).item() == 1 and sm3.argmax(1).item() == 1


def test_leak_is_one_more_factor():
    e1, e2, leak = _p(0.7, 0.2, 0.1), _p(0.2, 0.5, 0.3), _p(0.1, 0.1, 0.8)
    assert torch.allclose(noisy_or({"e1": e1, "e2": e2}, leak=leak), noisy_or({"a": e1, "b": e2, "c": leak}))
    assert torch.allclose(noisy_or({}, leak=leak), leak)


def test_soft_average_and_single_expert():
    e1, e2 = _p(0.7, 0.2, 0.1), _p(0.1, 0.5, 0.4)
    assert _flat(soft_average({"a": e1, "b": e2})) == pytest.approx([0.4, 0.35, 0.25])
    for rule in FUSION_RULES.values():
        assert torch.allclose(rule({"a": e1}), e1)


def test_soft_mult_uniform_when_all_classes_vanish():
    out = soft_mult({"a": _p(1.0, 0.0, 0.0), "b": _p(0.0, 0.5, 0.5)})
    assert _flat(out) == pytest.approx([1 / 3] * 3)


def test_unvalidated_inputs_slightly_off_stay_finite():
    a, b = _p(1.0005, 0.0, -0.0005), _p(0.2, 0.3, 0.5)
    for rule in FUSION_RULES.values():
        out = rule({"a": a, "b": b}, validate=False)
        assert torch.isfinite(out).all()


def test_noisy_or_saturated_experts():
    out = noisy_or({"a": _p(1.0, 0.0), "b": _p(0.0, 1.0), "c": _p(1.0, 0.0)})
    assert torch.isfinite(out).all() and _flat(out) == pytest.approx([0.5, 0.5])


# ---------------------------------------------------------------- properties


@FAST
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(1, 6),
    classes=st.integers(2, 7),
    scale=st.sampled_from([0.1, 1.0, 5.0, 1e4]),
    rule=st.sampled_from(sorted(FUSION_RULES)),
)
def test_outputs_are_distributions(seed, n, classes, scale, rule):
    out = get_fusion_rule(rule)(_random_experts(seed, n, classes, scale))
    assert torch.isfinite(out).all() and (out >= 0).all()
    assert torch.allclose(out.sum(1), torch.ones(()), atol=1e-5)


@FAST
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(2, 6),
    classes=st.integers(2, 6),
    perm_seed=st.integers(0, 99),
)
def test_noisy_or_invariant_to_expert_order(seed, n, classes, perm_seed):
    experts = _random_experts(seed, n, classes, 2.0)
    names = list(experts)
    order = torch.randperm(n, generator=torch.Generator().manual_seed(perm_seed)).tolist()
    shuffled = {names[i]: experts[names[i]] for i in order}
    assert torch.allclose(noisy_or(experts), noisy_or(shuffled), atol=1e-6)


@FAST
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(1, 5),
    classes=st.integers(2, 6),
    scale=st.sampled_from([0.5, 3.0]),
)
def test_uniform_expert_keeps_noisy_or_argmax(seed, n, classes, scale):
    experts = _random_experts(seed, n, classes, scale)
    before = noisy_or(experts)
    uniform = torch.full_like(before, 1.0 / classes)
    after = noisy_or({**experts, "uniform": uniform})
    # I' = 1/C + (1 - 1/C) I is increasing in I: the winning class keeps the maximal score
    picked = before.gather(1, after.argmax(1, keepdim=True))
    assert (picked >= before.amax(1, keepdim=True) - 1e-6).all()


@FAST
@given(
    seed=st.integers(0, 2**31 - 1),
    rule=st.sampled_from(sorted(FUSION_RULES)),
    scale=st.sampled_from([1.0, 1e4]),
)
def test_fifty_experts_extreme_logits_stay_finite(seed, rule, scale):
    experts = _random_experts(seed, 50, 5, scale, size=(1, 4, 4))
    for dtype in (torch.float32, torch.float64):
        out = get_fusion_rule(rule)({k: v.to(dtype) for k, v in experts.items()})
        assert torch.isfinite(out).all() and torch.allclose(out.sum(1), torch.ones((), dtype=dtype), atol=1e-5)


def test_extreme_logits_through_calibration():
    z = torch.tensor([1e4, -1e4, 0.0, -1e4]).reshape(1, 4, 1, 1).expand(2, 4, 3, 3)
    for delta in (torch.tensor([1.0, 1e-3]), torch.full((2, 1, 3, 3), 0.5), 0.1):
        p = calibrated_probs(z, delta)
        assert torch.isfinite(p).all()
        assert torch.isfinite(noisy_or({"a": p, "b": calibrated_probs(-z, delta)})).all()


# ---------------------------------------------------------------- calibration helpers


def test_calibrated_probs_scales_logits():
    torch.manual_seed(0)
    z = torch.randn(3, 4, 2, 2)
    assert torch.allclose(calibrated_probs(z, torch.ones(3)), torch.softmax(z, 1))
    d = torch.tensor([1.0, 0.5, 0.01])
    p = calibrated_probs(z, d)
    assert torch.allclose(p[1], torch.softmax(z[1] * 0.5, 0))
    assert (p[2] - 0.25).abs().max() < 0.05  # tiny delta flattens towards uniform
    t_map = torch.rand(3, 1, 2, 2) + 0.5
    assert torch.allclose(calibrated_probs(z, t_map), torch.softmax(z * t_map, 1))
    with pytest.raises(ValueError, match="batch"):
        calibrated_probs(z, torch.ones(2))


def test_apply_temperature_divides():
    z = torch.tensor([2.0, 0.0]).reshape(1, 2, 1, 1)
    assert torch.allclose(apply_temperature(z, 2.0), torch.softmax(z / 2, 1))
    assert torch.allclose(apply_temperature(z, 2.0), calibrated_probs(z, 0.5))
    with pytest.raises(ValueError, match="positive"):
        apply_temperature(z, 0.0)


def test_fit_temperature_recovers_overconfidence():
    g = torch.Generator().manual_seed(0)
    true = torch.randn(8, 5, 16, 16, generator=g) * 2
    labels = torch.distributions.Categorical(logits=true.movedim(1, -1)).sample()
    labels[:, :2] = -1  # ignored pixels
    overconfident = true * 3.0
    overconfident[:, :, :2] = 1e3 * torch.randn(8, 5, 2, 16, generator=g)  # garbage where ignored
    t = fit_temperature(list(overconfident.split(3)), list(labels.split(3)), ignore_index=-1)
    assert t == pytest.approx(3.0, rel=0.1)


def test_fit_temperature_errors():
    z = torch.zeros(1, 3, 2, 2)
    with pytest.raises(ValueError, match="no labelled"):
        fit_temperature([z], [torch.full((1, 2, 2), 255)], ignore_index=255)
    with pytest.raises(ValueError, match=r"\[0, 3\)"):
        fit_temperature([z], [torch.full((1, 2, 2), 7)])
    with pytest.raises(ValueError, match="bounds"):
        fit_temperature([z], [torch.zeros(1, 2, 2)], bounds=(2.0, 1.0))
    # all-uniform logits carry no information: the NLL is flat in T, so the upper bound is returned exactly
    assert fit_temperature([z], [torch.zeros(1, 2, 2)]) == 20.0
    assert fit_temperature([z], [torch.zeros(1, 2, 2)], bounds=(0.5, 4.0)) == 4.0
    # logits that always pick the right class: sharper is always better, the lower bound is returned
    right = torch.zeros(1, 3, 2, 2)
    right[:, 0] = 1.0
    assert fit_temperature([right], [torch.zeros(1, 2, 2, dtype=torch.long)], bounds=(0.25, 8.0)) == 0.25


# ---------------------------------------------------------------- bad inputs


@pytest.mark.parametrize("rule", sorted(FUSION_RULES))
def test_empty_expert_set(rule):
    with pytest.raises(ValueError, match="at least one expert"):
        get_fusion_rule(rule)({})


def test_mismatched_shapes_and_classes():
    a = torch.full((1, 3, 4, 4), 1 / 3)
    with pytest.raises(ValueError, match=r"'b'.*shape"):
        noisy_or({"a": a, "b": torch.full((1, 3, 4, 5), 1 / 3)})
    with pytest.raises(ValueError, match=r"'b'.*class count"):
        soft_mult({"a": a, "b": torch.full((1, 4, 4, 4), 1 / 4)})
    with pytest.raises(ValueError, match="leak"):
        noisy_or({"a": a}, leak=torch.full((2, 3, 4, 4), 1 / 3))


def test_probabilities_must_be_distributions():
    a = torch.full((1, 3, 2, 2), 1 / 3)
    with pytest.raises(ValueError, match=r"'b'.*sum to one"):
        noisy_or({"a": a, "b": torch.full((1, 3, 2, 2), 0.5)})
    bad = a.clone()
    bad[0, 0, 0, 0], bad[0, 1, 0, 0] = -0.1, 0.1 + 2 / 3
    with pytest.raises(ValueError, match="non-negative"):
        soft_average({"a": a, "b": bad})
    with pytest.raises(ValueError, match="finite"):
        validate_experts({"a": torch.full((1, 3, 2, 2), float("nan"))})
    assert validate_experts({"a": a}) == a.shape


def test_unknown_rule():
    with pytest.raises(ValueError, match="noisy_or"):
        get_fusion_rule("max")
