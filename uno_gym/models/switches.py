"""SegNet's pooling switches as a continuous function: where max-unpooling puts each decoded feature.

SegNet's encoder remembers, per 2x2 window, where the maximum was, and the decoder puts its feature there.
With a plain argmax that place jumps when two values of a window are equal up to rounding, which clipped depth
(sky, far field) and flat colour make common: the decoded map then changed with batch size, backend and oneDNN
(``docs/results/determinism``). Here each position gets a weight instead of a yes/no:

- a value is *tied* with the window's maximum m when it lies within ``tol = abs + rel·|m|`` of it, fully so
  within ``(1 - band)·tol``, not at all beyond ``tol``, linearly in between (``t`` in [0, 1]);
- the decoded feature goes to the first tied position (row-major): ``w_k = t_k · Π_{j<k} (1 - t_j)``.

Where every value is clearly tied or clearly not (almost every window), ``w`` is one-hot and unpooling is
SegNet's, with ties broken by position; in the narrow band it blends, so the output is continuous in the input
and rounding moves it by a bounded amount instead of flipping it. The weights sum to one (the maximum itself is
always tied). Pure tensor ops: training, the eager modules and the ONNX export compute the same thing.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch
import torch.nn.functional as F
from torch import nn

TIE_TOLERANCE: tuple[float, float] = (1e-6, 1e-3)
"""The tolerance a network built today gets (``ModelConfig.tie_tolerance`` records it with the weights).
(absolute, relative) distance from a window's maximum within which a value counts as tied with it. Chosen by the
rule declared before the sweep (``docs/protocols/declarations.md``, retraining rule 1;
``uno_gym.perception.tie_rule``), on validation data only: among the candidates 0-5 % whose worst pair of arithmetic
paths agrees on >= 99.99 % of argmax pixels for every shipped network of both environments (all but 0 %), the best
mean validation-split mIoU of the experts, a tie within 0.1 point going to the smaller: 0.1 % (79.19, against 79.16
at the 1 % used before, which was first picked on the test split). Worst agreement at 0.1 %: 99.9990 % (Navigate's
depth expert). ``docs/results/determinism/tie_tolerance_sweep.json``; the page there renders the table."""
LEGACY_TIE_TOLERANCE: tuple[float, float] = (1e-6, 1e-2)
"""What a network saved before its tolerance was recorded with it runs with: the 1 % the shipped weights ran with
from the continuous switches' arrival up to and including protocol v1's run, so they still compute what those results
measured (the studies before the switches used the plain argmax, on their own frozen commits)."""
TIE_BAND = 0.5
"""Share of the tolerance over which a value passes from tied (gap <= (1 - band)·tol) to not tied (gap >= tol)."""


_OVERRIDE: tuple[float, float] | None = None
"""Set by ``tolerance_override`` only: a tolerance that wins over every network's own (for sweeps)."""


def check_tolerance(tolerance) -> tuple[float, float]:
    """``tolerance`` as an (absolute, relative) pair of non-negative floats, or ValueError saying what it got."""
    try:
        atol, rtol = (float(v) for v in tolerance)
    except (TypeError, ValueError):
        raise ValueError(f"a tie tolerance is a pair (absolute, relative) of floats >= 0, got {tolerance!r}") from None
    if not (atol >= 0 and rtol >= 0):
        raise ValueError(f"a tie tolerance is a pair (absolute, relative) of floats >= 0, got {tolerance!r}")
    return atol, rtol


@contextmanager
def tolerance_override(tolerance: tuple[float, float]) -> Iterator[None]:
    """Within the block every pooling uses ``tolerance``, whatever its network records (sweeps over tolerances);
    graphs exported inside the block keep it."""
    global _OVERRIDE
    before, _OVERRIDE = _OVERRIDE, check_tolerance(tolerance)
    try:
        yield
    finally:
        _OVERRIDE = before


def set_tie_tolerance(model: nn.Module, tolerance: tuple[float, float] | None) -> nn.Module:
    """Give every pooling layer of ``model`` (anything with a ``tie_tolerance`` attribute) ``tolerance``;
    ``None`` means ``TIE_TOLERANCE`` at call time. Returns ``model``."""
    value = None if tolerance is None else check_tolerance(tolerance)
    for m in model.modules():
        if hasattr(m, "tie_tolerance"):
            m.tie_tolerance = value
    return model


def pool_switches(x: torch.Tensor, tolerance: tuple[float, float] | None = None,
                  band: float | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """2x2 max-pooling of ``x`` (B, C, H, W) -> ``(pooled (B, C, H/2, W/2), switches (B, C, H, W))``.

    ``pooled`` is ``max_pool2d``'s (gradients as usual); ``switches`` are the unpooling weights described in the
    module docstring, without gradient (as SegNet's indices). ``tolerance`` (a network passes its own) and
    ``band`` default to ``TIE_TOLERANCE`` and ``TIE_BAND``, read at call time; inside ``tolerance_override`` its
    value wins; ``(0, 0)`` with any band is a plain first-maximum argmax (the rule before this one).
    """
    if _OVERRIDE is not None:
        tolerance = _OVERRIDE
    atol, rtol = TIE_TOLERANCE if tolerance is None else tolerance
    band = TIE_BAND if band is None else band
    pooled = F.max_pool2d(x, 2, 2)
    with torch.no_grad():
        top = pooled.detach()
        tol = atol + rtol * top.abs()
        # the window's four positions in row-major order, each (B, C, H/2, W/2) like ``pooled``
        corners = (x[..., 0::2, 0::2], x[..., 0::2, 1::2], x[..., 1::2, 0::2], x[..., 1::2, 1::2])
        if atol == 0 and rtol == 0:  # plain argmax: tied only with itself
            tied = [(v >= top).to(x.dtype) for v in corners]
        else:
            tied = [((tol - (top - v)) / (band * tol)).clamp(0.0, 1.0) for v in corners]
        weights, free = [], torch.ones_like(top)
        for t in tied:  # w_k = t_k · Π_{j<k} (1 - t_j)
            weights.append(t * free)
            free = free * (1 - t)
        n, c, h, w = pooled.shape
        switches = F.pixel_shuffle(torch.stack(weights, dim=2).reshape(n, c * 4, h, w), 2)
    return pooled, switches


def unpool_switches(x: torch.Tensor, switches: torch.Tensor) -> torch.Tensor:
    """2x2 max-unpooling of ``x`` (B, C, h, w) with ``pool_switches``' weights (B, C, 2h, 2w)."""
    return F.interpolate(x, scale_factor=2.0, mode="nearest") * switches
