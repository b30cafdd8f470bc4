"""Procedural road routes: a centreline of straight and circular-arc segments, sampled every metre.

Pure geometry (no MuJoCo): generation, projection of a point onto the route (arc length s and
signed lateral offset d, left positive) and lookups by arc length.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Route:
    """Centreline samples: ``xy`` (N, 2), ``heading`` (N,) radians and arc length ``s`` (N,) metres."""

    xy: np.ndarray
    heading: np.ndarray
    s: np.ndarray

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def at(self, s: float) -> tuple[np.ndarray, float]:
        """Centreline point and heading at arc length ``s`` (clamped to the route)."""
        i = min(int(self.s.searchsorted(s)), len(self.s) - 1)  # = clip(searchsorted, 0, N-1), without np.clip's cost
        return self.xy[i], float(self.heading[i])

    def offset_point(self, s: float, d: float) -> np.ndarray:
        """The point at arc length ``s`` and lateral offset ``d`` (left positive)."""
        p, h = self.at(s)
        return p + d * np.array([-np.sin(h), np.cos(h)])

    def project(self, p: np.ndarray, hint: int = 0, window: int = 40) -> tuple[float, float, int]:
        """(s, d, index) of point ``p``: nearest sample searched around ``hint``, refined on the tangent."""
        lo, hi = max(0, hint - window), min(len(self.s), hint + window)
        seg = self.xy[lo:hi]
        i = lo + int(np.argmin(((seg - p) ** 2).sum(1)))
        h = self.heading[i]
        t = np.array([np.cos(h), np.sin(h)])
        n = np.array([-np.sin(h), np.cos(h)])
        v = p - self.xy[i]
        return float(self.s[i] + v @ t), float(v @ n), i

    def heading_change(self, s: float, ahead: float) -> float:
        """Signed heading change (rad) of the centreline from ``s`` to ``s + ahead`` (curvature cue)."""
        _, h0 = self.at(s)
        _, h1 = self.at(s + ahead)
        return float(np.angle(np.exp(1j * (h1 - h0))))


def generate_route(rng: np.random.Generator, length: float, start_straight: float = 25.0) -> Route:
    """A random route of about ``length`` metres: a straight start then random straights and arcs."""
    pieces: list[tuple[float, float]] = [(start_straight, 0.0)]  # (length, curvature)
    total = start_straight
    while total < length:
        if rng.random() < 0.4:
            seg_len = float(rng.uniform(15, 30))
            pieces.append((seg_len, 0.0))
        else:
            radius = float(rng.uniform(30, 70))
            angle = float(rng.uniform(np.radians(20), np.radians(60)))
            seg_len = radius * angle
            pieces.append((seg_len, float(rng.choice([-1.0, 1.0])) / radius))
        total += seg_len
    xy, hs = [np.zeros(2)], [0.0]
    for seg_len, kappa in pieces:
        for _ in range(int(round(seg_len))):
            h = hs[-1] + kappa
            mid = hs[-1] + 0.5 * kappa
            xy.append(xy[-1] + np.array([np.cos(mid), np.sin(mid)]))
            hs.append(h)
    xy_arr = np.asarray(xy)
    s = np.arange(len(xy_arr), dtype=float)
    keep = s <= length
    return Route(xy=xy_arr[keep], heading=np.asarray(hs)[keep], s=s[keep])


def tiles(route: Route, max_len: float = 15.0, max_turn: float = np.radians(8)) -> list[tuple[float, float]]:
    """Split the route into (s_start, s_end) chunks short and straight enough to draw as boxes."""
    out, start = [], 0
    for i in range(1, len(route.s)):
        turn = abs(np.angle(np.exp(1j * (route.heading[i] - route.heading[start]))))
        if route.s[i] - route.s[start] >= max_len or turn >= max_turn or i == len(route.s) - 1:
            out.append((float(route.s[start]), float(route.s[i])))
            start = i
    return out
