"""Binomial confidence intervals (pure math, shared by the study and policy validation)."""

from __future__ import annotations

import math


def wilson_interval(successes: float, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95% (by default) Wilson score interval, clamped to [0, 1] and always containing ``successes / n``.

    ``successes`` may be fractional (a rate times an effective sample size); ``(0, 1)`` when ``n == 0``.
    """
    if isinstance(successes, bool) or isinstance(n, bool):
        raise ValueError(f"successes and n must be numbers, got successes={successes!r}, n={n!r}")
    successes, n = float(successes), float(n)
    if not (math.isfinite(successes) and math.isfinite(n)) or n < 0 or not 0 <= successes <= n:
        raise ValueError(f"need 0 <= successes <= n (finite), got successes={successes}, n={n}")
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    lo, hi = max(0.0, centre - half), min(1.0, centre + half)
    if successes == n:  # rounding gives 0.9999999999999999 for k == n; the bound is exactly 1
        hi = 1.0
    if successes == 0:
        lo = 0.0
    return min(lo, p), max(hi, p)
