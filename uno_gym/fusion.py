"""Late-fusion rules over any number of experts' class probabilities, and temperature calibration.

Experts are a mapping ``name -> probabilities (B, C, H, W)`` (class dimension 1); a missing expert is
simply absent from the mapping. Rules: Noisy-Or (paper eq. 7-8, with an optional leak expert),
normalised product (SoftMult) and average. All are computed so that many experts or extreme
probabilities give neither NaN nor Inf.

Two temperature conventions live here, kept explicit:

* the paper's TempNet / deviation ratio **multiplies** logits: ``softmax(logits · δ)`` — factors below
  one soften (``calibrated_probs``);
* classic temperature scaling (Guo et al. 2017) **divides**: ``softmax(logits / T)`` — T above one
  softens (``fit_temperature`` / ``apply_temperature``). The two are related by ``δ = 1 / T``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass

import torch

PROB_TOLERANCE = 1e-3
"""How far an expert's class probabilities may sum away from one before ``ValueError``."""


def calibrated_probs(logits: torch.Tensor, delta: torch.Tensor | float) -> torch.Tensor:
    """``softmax(logits · δ)`` over classes: δ per image ``(B,)``, a map ``(B,1,H,W)``, or a scalar."""
    d = torch.as_tensor(delta, dtype=logits.dtype, device=logits.device)
    if d.ndim == 1:
        if d.shape[0] != logits.shape[0]:
            raise ValueError(f"delta has {d.shape[0]} entries for a batch of {logits.shape[0]}")
        d = d.reshape(-1, *([1] * (logits.ndim - 1)))
    return torch.softmax(logits * d, dim=1)


def apply_temperature(logits: torch.Tensor, temperature: float | torch.Tensor) -> torch.Tensor:
    """Classic temperature scaling: ``softmax(logits / T)`` over classes (T > 0)."""
    t = torch.as_tensor(temperature, dtype=logits.dtype, device=logits.device)
    if bool((t <= 0).any()):
        raise ValueError(f"temperature must be positive, got {temperature}")
    return torch.softmax(logits / t, dim=1)


def _check_shapes(names: list[str], ps: list[torch.Tensor]) -> torch.Size:
    if not ps:
        raise ValueError("fusion needs at least one expert; got an empty mapping")
    first_name, first = names[0], ps[0]
    shape = first.shape
    if first.ndim < 2:
        raise ValueError(f"expert {first_name!r}: expected (B, C, ...) probabilities, got {tuple(shape)}")
    for name, p in zip(names, ps):
        if p.shape != shape:
            what = "class count" if p.ndim == len(shape) and p.shape[1] != shape[1] else "shape"
            raise ValueError(
                f"expert {name!r} has {what} mismatch: shape {tuple(p.shape)} vs {tuple(shape)} of expert {first_name!r}"
            )
    return shape


def _check_values(names: list[str], stacked: torch.Tensor) -> None:
    """Vectorised check of stacked ``(N, B, C, ...)`` probabilities; names the first bad expert."""
    flat = stacked.reshape(stacked.shape[0], -1)
    bad_value = ~torch.isfinite(flat).all(dim=1) | (flat < 0).any(dim=1)
    err = (stacked.sum(dim=2) - 1.0).abs().reshape(stacked.shape[0], -1).amax(dim=1)
    bad_sum = ~(err <= PROB_TOLERANCE)
    if bool((bad_value | bad_sum).any()):
        i = int((bad_value | bad_sum).nonzero()[0])
        if bool(bad_value[i]):
            raise ValueError(f"expert {names[i]!r}: probabilities must be finite and non-negative")
        raise ValueError(f"expert {names[i]!r}: probabilities must sum to one along dim 1 (max error {float(err[i]):.3g})")


def validate_experts(experts: Mapping[str, torch.Tensor], leak: torch.Tensor | None = None) -> torch.Size:
    """Check the experts (and leak) are same-shaped probability maps; return the common shape.

    ValueError for: no experts, differing shapes (naming the expert), fewer than two dimensions,
    negative or non-finite entries, or class probabilities not summing to one (± ``PROB_TOLERANCE``).
    """
    return _inputs(experts, leak, validate=True)[0].shape


def _inputs(experts: Mapping[str, torch.Tensor], leak: torch.Tensor | None, validate: bool) -> list[torch.Tensor]:
    """The experts' (then the leak's) probability tensors, checked if ``validate``."""
    names, ps = list(experts), list(experts.values())
    if leak is not None:
        names.append("leak (leak expert)")
        ps.append(leak)
    if validate:
        _check_shapes(names, ps)
        _check_values(names, torch.stack(ps, dim=0))
    elif not ps:
        raise ValueError("fusion needs at least one expert; got an empty mapping")
    return ps


def _normalise_or_uniform(score: torch.Tensor) -> torch.Tensor:
    """``score / Σ_c score`` along dim 1 (in place), uniform where the sum is zero or not finite."""
    total = score.sum(dim=1, keepdim=True)
    ok = (total > 0) & torch.isfinite(total)
    if bool(ok.all()):
        return score.div_(total)
    uniform = torch.full_like(score, 1.0 / score.shape[1])
    return torch.where(ok, score / torch.where(ok, total, torch.ones_like(total)), uniform)


LINEAR_NOISY_OR_MAX = 5
"""Up to this many Noisy-Or factors (each >= float32 eps) the product is taken directly: eps**5 > 1e-35."""


def combine_noisy_or(ps: Sequence[torch.Tensor], safe: bool = True) -> torch.Tensor:
    """Noisy-Or of per-expert probabilities ``(B, C, ...)``: ``I = 1 − Π(1 − p)``, normalised over dim 1.

    The one implementation of the rule (``noisy_or`` and UNO's ``uno_fuse`` both call it). Each factor
    ``1 − p`` is clamped into ``[eps, 1]``: with at most ``LINEAR_NOISY_OR_MAX`` factors the product cannot
    underflow and is taken directly; with more it is ``−expm1(Σ log1p(−p))``. ``safe``: an all-zero or
    non-finite ``Σ_c I`` gives uniform (one host sync); softmax inputs never need it (``Σ_c I ≥ 1``).
    Inputs are not modified.
    """
    if not ps:
        raise ValueError("fusion needs at least one expert; got none")
    eps = torch.finfo(ps[0].dtype).eps
    if len(ps) <= LINEAR_NOISY_OR_MAX:
        prod = None
        for p in ps:
            q = torch.rsub(p, 1.0).clamp_(eps, 1.0)
            prod = q if prod is None else prod.mul_(q)
        score = prod.neg_().add_(1.0)
    else:
        log_not = None
        for p in ps:
            term = p.clamp(0.0, 1.0 - eps).neg_().log1p_()
            log_not = term if log_not is None else log_not.add_(term)
        score = log_not.expm1_().neg_()
    if safe:
        return _normalise_or_uniform(score)
    return score.div_(score.sum(dim=1, keepdim=True))


def combine_soft_mult(log_ps: Sequence[torch.Tensor]) -> torch.Tensor:
    """Normalised product from per-expert log-probabilities ``(B, C, ...)``: ``softmax(Σ_i log p_i)`` over dim 1."""
    if not log_ps:
        raise ValueError("fusion needs at least one expert; got none")
    log_prod = None
    for lp in log_ps:
        log_prod = lp.clone() if log_prod is None else log_prod.add_(lp)
    return torch.softmax(log_prod, dim=1)


def combine_average(ps: Sequence[torch.Tensor]) -> torch.Tensor:
    """Average of per-expert probabilities ``(B, C, ...)``."""
    if not ps:
        raise ValueError("fusion needs at least one expert; got none")
    total = None
    for p in ps:
        total = p.clone() if total is None else total.add_(p)
    return total.div_(len(ps))


def first_max(score: torch.Tensor, margin: float = 0.0) -> torch.Tensor:
    """Bool mask along dim 0 of the first maximum of ``score`` (ties, within ``margin`` of the maximum, go to the
    first entry); no host sync."""
    top = score >= score.amax(dim=0, keepdim=True) - margin if margin else score == score.amax(dim=0, keepdim=True)
    return top & (top.to(torch.int32).cumsum(dim=0) == 1)


def combine_max_confidence(ps: Sequence[torch.Tensor]) -> torch.Tensor:
    """Per pixel, the distribution of the expert whose top class is most probable (ties: the first expert)."""
    if not ps:
        raise ValueError("fusion needs at least one expert; got none")
    stacked = torch.stack(list(ps))
    return (stacked * first_max(stacked.amax(dim=2, keepdim=True))).sum(dim=0)


def combine_delta_switch(ps: Sequence[torch.Tensor], delta: torch.Tensor, margin: float = 0.0) -> torch.Tensor:
    """The distribution of the expert with the highest deviation ratio ``delta`` (ties, within ``margin``: the first
    expert), alone: per image for ``delta`` ``(E, B)``, per pixel for a δ map ``(E, B, H, W)`` (the region switch)."""
    if not ps:
        raise ValueError("fusion needs at least one expert; got none")
    stacked = torch.stack(list(ps))
    pick = first_max(delta.to(stacked.dtype), margin)
    if pick.ndim == 2:
        return (stacked * pick.reshape(*pick.shape, *([1] * (stacked.ndim - 2)))).sum(dim=0)
    if pick.ndim == stacked.ndim - 1:
        return (stacked * pick.unsqueeze(2)).sum(dim=0)
    raise ValueError(f"delta must be (E, B) or (E, B, H, W) for experts {tuple(stacked.shape)}, got {tuple(delta.shape)}")


def max_confidence(experts: Mapping[str, torch.Tensor], leak: torch.Tensor | None = None,
                   validate: bool = True) -> torch.Tensor:
    """Per-pixel maximum confidence: each pixel takes the distribution of the expert (or leak) whose top class is
    most probable there (``combine_max_confidence``)."""
    return combine_max_confidence(_inputs(experts, leak, validate))


def delta_switch(experts: Mapping[str, torch.Tensor], leak: torch.Tensor | None = None, validate: bool = True,
                 deltas: Mapping[str, torch.Tensor] | None = None) -> torch.Tensor:
    """Switch by deviation ratio: per image, the expert with the highest δ (``deltas``: name -> ``(B,)``), alone."""
    if deltas is None:
        raise ValueError("delta_switch chooses an expert by deviation ratio: pass deltas (expert name -> (B,))")
    if leak is not None:
        raise ValueError("delta_switch chooses among the modality experts; it takes no leak expert")
    ps = _inputs(experts, None, validate)
    missing = [n for n in experts if n not in deltas]
    if missing:
        raise ValueError(f"no deviation ratio for expert(s) {missing}")
    return combine_delta_switch(ps, torch.stack([torch.as_tensor(deltas[n]) for n in experts]))


def noisy_or(experts: Mapping[str, torch.Tensor], leak: torch.Tensor | None = None, validate: bool = True) -> torch.Tensor:
    """Noisy-Or fusion: ``I_c = 1 − Π_i (1 − p_i,c)`` (leak = one more factor), ``p_c = I_c / Σ_j I_j``.

    ``combine_noisy_or`` on the experts' (then the leak's) probabilities: with ``1 − p`` clamped to
    ``[eps, 1]`` neither many experts nor saturated probabilities underflow or give 0/0; an all-zero ``I``
    gives uniform. ``validate=False`` skips the input checks (for callers that produced the softmax themselves).
    """
    return combine_noisy_or(_inputs(experts, leak, validate), safe=True)


def soft_mult(experts: Mapping[str, torch.Tensor], leak: torch.Tensor | None = None, validate: bool = True) -> torch.Tensor:
    """Normalised product ``Π_i p_i,c / Σ_j Π_i p_i,j``, in log space (``combine_soft_mult``); uniform where
    every class is 0."""
    out = combine_soft_mult([p.clamp_min(0.0).log_() for p in _inputs(experts, leak, validate)])
    if bool(torch.isfinite(out).all()):
        return out
    return torch.where(torch.isfinite(out), out, torch.full_like(out, 1.0 / out.shape[1]))


def soft_average(
    experts: Mapping[str, torch.Tensor], leak: torch.Tensor | None = None, validate: bool = True
) -> torch.Tensor:
    """Average of the experts' (and leak's) probabilities (``combine_average``)."""
    return combine_average(_inputs(experts, leak, validate))


def _combine_noisy_or_softmax(ps: Sequence[torch.Tensor]) -> torch.Tensor:
    """``combine_noisy_or`` on softmax outputs (``Σ_c I ≥ 1``: no uniform fallback, no host sync)."""
    return combine_noisy_or(ps, safe=False)


@dataclass(frozen=True)
class FusionRule:
    """A late-fusion rule: the one table (``FUSION_RULES``) both the probability-map API and UNO's ``uno_fuse`` look
    up, so a rule added there reaches every front-end built on it.

    Called as ``rule(experts, leak=None, validate=True) -> (B, C, ...)`` on probability maps (``apply``).
    """

    name: str
    apply: Callable[..., torch.Tensor]
    """``apply(experts, leak=None, validate=True)``: the rule on a mapping of probability maps, checked and safe."""
    combine: Callable[[Sequence[torch.Tensor]], torch.Tensor]
    """UNO's path: the per-expert (then the leak's) inputs ``(B, C, H, W)`` -> fused probabilities; traced into the
    fast path, so no data-dependent branches and no host syncs."""
    log_space: bool = False
    """``combine`` takes log-probabilities (``log_softmax``, for stability) instead of probabilities."""
    links: bool = False
    """Each expert's Noisy-Or link probability (``uno_fuse``'s ``link_power``) weights its probabilities before
    ``combine``; a link on a rule without links is refused."""
    by_delta: bool = False
    """A choice among the experts by deviation ratio rather than a rule over their probabilities: ``combine(inputs,
    delta)`` gets each expert's own softmax (not scaled by δ) and δ ``(E, B)``; ``apply`` needs ``deltas=``. Such
    rules live in ``SELECTION_RULES`` (the probability-map rules' properties do not hold for them)."""

    def __call__(self, experts: Mapping[str, torch.Tensor], leak: torch.Tensor | None = None,
                 validate: bool = True) -> torch.Tensor:
        return self.apply(experts, leak, validate)


FUSION_RULES: dict[str, FusionRule] = {r.name: r for r in (
    FusionRule("noisy_or", noisy_or, _combine_noisy_or_softmax, links=True),
    FusionRule("soft_mult", soft_mult, combine_soft_mult, log_space=True),
    FusionRule("soft_average", soft_average, combine_average),
)}
"""Fusion rules by name (``FusionRule``: ``rule(experts, leak=None, validate=True) -> (B, C, ...)``, and UNO's
``combine``). Add a ``FusionRule`` here (``register_fusion_rule``) and ``UNOFusion(fusion=name)`` uses it."""
SELECTION_RULES: dict[str, FusionRule] = {r.name: r for r in (
    FusionRule("delta_switch", delta_switch, combine_delta_switch, by_delta=True),
    FusionRule("max_confidence", max_confidence, combine_max_confidence),
)}
"""Switches: rules that select one expert's distribution instead of combining them, per image by deviation ratio
(``delta_switch``, ``FusionRule.by_delta``) or per pixel by confidence (``max_confidence``). Looked up by the same
``get_fusion_rule``, so ``UNOFusion(fusion=name)`` and the catalogue's specs use them like the rules above."""
_BUILTIN_RULES: tuple[str, ...] = (*FUSION_RULES, *SELECTION_RULES)


def register_fusion_rule(rule: FusionRule) -> None:
    """Add ``rule`` to ``FUSION_RULES`` (``SELECTION_RULES`` for a ``by_delta`` rule; a built-in name is refused:
    ValueError)."""
    if not isinstance(rule, FusionRule):
        raise ValueError(f"register_fusion_rule takes a FusionRule, got {type(rule).__name__}")
    if rule.name in _BUILTIN_RULES:
        raise ValueError(f"fusion rule {rule.name!r} is a built-in; choose another name")
    (SELECTION_RULES if rule.by_delta else FUSION_RULES)[rule.name] = rule


def get_fusion_rule(name: str) -> FusionRule:
    """The fusion rule called ``name`` (ValueError listing the known ones)."""
    if name in SELECTION_RULES:
        return SELECTION_RULES[name]
    if name not in FUSION_RULES:
        raise ValueError(f"unknown fusion rule {name!r}; known: {sorted(FUSION_RULES)}, switches "
                         f"{sorted(SELECTION_RULES)}")
    return FUSION_RULES[name]


def _valid_pixels(
    logits_batches: Iterable[torch.Tensor], labels_batches: Iterable[torch.Tensor], ignore_index: int | None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Flatten logits to ``(N, C)`` and labels to ``(N,)``, dropping ``ignore_index`` pixels."""
    zs, ys = [], []
    for logits, labels in zip(logits_batches, labels_batches, strict=True):
        logits = logits.detach()
        c = logits.shape[1]
        z = logits.movedim(1, -1).reshape(-1, c)
        y = labels.detach().reshape(-1).long()
        if y.shape[0] != z.shape[0]:
            raise ValueError(f"labels {tuple(labels.shape)} do not match logits {tuple(logits.shape)}")
        if ignore_index is not None:
            keep = y != ignore_index
            z, y = z[keep], y[keep]
        if y.numel() and (int(y.min()) < 0 or int(y.max()) >= c):
            raise ValueError(f"labels must lie in [0, {c}) (or equal ignore_index={ignore_index})")
        zs.append(z.to(torch.float64))
        ys.append(y)
    if not zs or sum(int(y.numel()) for y in ys) == 0:
        raise ValueError("fit_temperature got no labelled pixels")
    return torch.cat(zs), torch.cat(ys)


def _nll_derivatives(z: torch.Tensor, y: torch.Tensor, beta: float) -> tuple[float, float]:
    """d/dβ and d²/dβ² of ``mean NLL(softmax(β z), y)``: ``mean(E_p[z] − z_y)``, ``mean(Var_p[z])``."""
    p = torch.softmax(z * beta, dim=1)
    ez = (p * z).sum(dim=1)
    grad = (ez - z.gather(1, y[:, None]).squeeze(1)).mean()
    hess = ((p * z * z).sum(dim=1) - ez * ez).mean()
    return float(grad), float(hess)


def fit_temperature(
    logits_batches: Iterable[torch.Tensor],
    labels_batches: Iterable[torch.Tensor],
    ignore_index: int | None = -1,
    max_iter: int = 100,
    bounds: tuple[float, float] = (0.05, 20.0),
) -> float:
    """Fit one scalar temperature T minimising the NLL of ``softmax(logits / T)`` on validation data.

    Classic temperature scaling (Guo et al. 2017): apply with ``apply_temperature`` (divides).
    The NLL is convex in β = 1/T, so a safeguarded Newton method on β (bisection fallback) finds
    the optimum within ``bounds`` on T exactly and deterministically. ``ignore_index`` pixels skipped.
    """
    if not 0 < bounds[0] < bounds[1]:
        raise ValueError(f"bounds must satisfy 0 < low < high, got {bounds}")
    z, y = _valid_pixels(logits_batches, labels_batches, ignore_index)
    lo, hi = 1.0 / bounds[1], 1.0 / bounds[0]
    if _nll_derivatives(z, y, lo)[0] >= 0:
        return bounds[1]
    if _nll_derivatives(z, y, hi)[0] <= 0:
        return bounds[0]
    beta = min(max(1.0, lo), hi)
    for _ in range(max_iter):
        grad, hess = _nll_derivatives(z, y, beta)
        if grad > 0:
            hi = beta
        else:
            lo = beta
        step = beta - grad / hess if hess > 0 else float("nan")
        new = step if lo < step < hi else 0.5 * (lo + hi)
        if abs(new - beta) <= 1e-10 * max(1.0, beta):
            beta = new
            break
        beta = new
    return 1.0 / beta
