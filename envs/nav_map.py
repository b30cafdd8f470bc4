"""Navigate's mapping stack: the robot's occupancy map built from a (perceived) semantic map, and the route on it.

Pure NumPy, no simulator: ``ground_points`` projects the pixels of a semantic map onto the floor (flat-ground
inverse perspective mapping, from the camera's pose only; no depth is read, so the map's quality is exactly
the segmentation's), ``scan_cells`` turns one semantic map into free and occupied floor cells (per image
column, the floor up to the first obstacle pixel, whose floor contact is the obstacle's near face),
``OccupancyMap`` accumulates them in log-odds over an episode, and ``route_field`` plans a shortest path
(8-connected, costlier near obstacles) to the goal over the floor plan's walls plus the mapped obstacles.
Why: a camera with an 80 degree view cannot see the furniture beside the robot; a map remembers it.
"""

from __future__ import annotations

import numpy as np

FREE_CLASSES = ("floor", "goal")
OBSTACLE_CLASSES = ("wall", "furniture", "clutter")
MAX_RANGE = 5.0
"""Pixels whose floor point lies farther than this (m) are not mapped (a 32-row map is too coarse there)."""
LOG_ODDS_HIT, LOG_ODDS_FREE, LOG_ODDS_MIN, LOG_ODDS_MAX = 1.0, -0.4, -2.0, 4.0
"""Log-odds added per occupied / free observation of a cell, and its clamp (a cell is occupied above 0)."""

_STEPS = ((-1, 0, 1.0), (1, 0, 1.0), (0, -1, 1.0), (0, 1, 1.0),
          (-1, -1, 2**0.5), (-1, 1, 2**0.5), (1, -1, 2**0.5), (1, 1, 2**0.5))


def camera_rays(size: tuple[int, int], fovy_deg: float) -> np.ndarray:
    """(h, w, 3) ray directions in the camera frame (MuJoCo: x right, y up, looking along -z) through the
    centres of an h x w grid over a frame of aspect w/h; row 0 is the top of the image."""
    h, w = size
    t = np.tan(np.radians(fovy_deg) / 2)
    v = (1.0 - (np.arange(h) + 0.5) / h * 2.0) * t
    u = ((np.arange(w) + 0.5) / w * 2.0 - 1.0) * t * (w / h)
    uu, vv = np.meshgrid(u, v)
    return np.stack([uu, vv, -np.ones_like(uu)], axis=-1)


def ground_points(rays: np.ndarray, cam_pos: np.ndarray, cam_rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where each camera ray meets the floor z = 0: (h, w, 2) world x/y and an (h, w) mask of the rays that
    point down (the others never reach the floor). ``cam_rot`` has the camera axes as columns."""
    world = rays @ np.asarray(cam_rot).T
    down = world[..., 2] < -1e-6
    t = np.where(down, -cam_pos[2] / np.where(down, world[..., 2], -1.0), 0.0)
    pts = cam_pos[:2] + t[..., None] * world[..., :2]
    return pts, down


def scan_cells(semantic: np.ndarray, free_ids: list[int], obstacle_ids: list[int], points: np.ndarray,
               down: np.ndarray, origin: np.ndarray, max_range: float = MAX_RANGE) -> tuple[np.ndarray, np.ndarray]:
    """Floor points seen free and seen occupied in one (C, h, w) semantic map: per column, from the bottom
    row up, pixels most likely floor/goal are free until the first one most likely an obstacle, which is
    occupied (its floor point is the obstacle's near face); a pixel of neither kind, above the horizon or
    beyond ``max_range`` of ``origin`` ends the column. Returns (n_free, 2) and (n_occupied, 2) points."""
    p_free = semantic[free_ids].sum(0)
    p_obst = semantic[obstacle_ids].sum(0)
    in_range = down & (np.hypot(*(points - origin).transpose(2, 0, 1)) <= max_range)
    free = (p_free >= p_obst) & (p_free > 0.5) & in_range
    obst = (p_obst > p_free) & (p_obst > 0.5) & in_range
    # walk each column bottom-up: a pixel counts only while every pixel below it was free
    free_run = np.cumprod(free[::-1], axis=0)[::-1].astype(bool)
    below_free = np.ones_like(free_run)
    below_free[:-1] = free_run[1:]
    hit = obst & below_free
    return points[free_run], points[hit]


class OccupancyMap:
    """A log-odds occupancy grid over the arena (square, side ``arena_size`` m, cells of ``cell`` m)."""

    def __init__(self, arena_size: float, cell: float) -> None:
        self.arena_size, self.cell = float(arena_size), float(cell)
        self.n = int(np.ceil(arena_size / cell))
        self.log_odds = np.zeros((self.n, self.n), np.float32)
        self.plan_key: bytes | None = None
        """The obstacle grid the cached ``plan`` (a route field on this map) was computed for."""
        self.plan: np.ndarray | None = None

    def reset(self) -> None:
        """Forget everything (a new episode)."""
        self.log_odds[:] = 0.0
        self.plan_key = self.plan = None

    def cells(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Grid indices (i along x, j along y) of world points, clipped to the grid."""
        idx = np.floor((np.asarray(points, np.float64) + self.arena_size / 2) / self.cell).astype(int)
        idx = np.clip(idx, 0, self.n - 1)
        return idx[..., 0], idx[..., 1]

    def update(self, free_points: np.ndarray, occupied_points: np.ndarray) -> None:
        """Add one scan: every cell with a free point gets LOG_ODDS_FREE once, every cell with an occupied
        point LOG_ODDS_HIT once (a cell with both counts as occupied: obstacles win ties)."""
        if len(free_points):
            fi, fj = self.cells(free_points)
            free = np.zeros_like(self.log_odds, bool)
            free[fi, fj] = True
        else:
            free = np.zeros_like(self.log_odds, bool)
        hit = np.zeros_like(free)
        if len(occupied_points):
            hi, hj = self.cells(occupied_points)
            hit[hi, hj] = True
        self.log_odds += np.where(hit, LOG_ODDS_HIT, np.where(free, LOG_ODDS_FREE, 0.0)).astype(np.float32)
        np.clip(self.log_odds, LOG_ODDS_MIN, LOG_ODDS_MAX, out=self.log_odds)

    def occupied(self) -> np.ndarray:
        """(n, n) bool: cells whose evidence says occupied."""
        return self.log_odds > 0.0


def dilate(mask: np.ndarray, radius_cells: float) -> np.ndarray:
    """Cells within ``radius_cells`` (Euclidean, in cells) of a True cell."""
    r = int(np.floor(radius_cells))
    out = mask.copy()
    n0, n1 = mask.shape
    for di in range(-r, r + 1):
        for dj in range(-r, r + 1):
            if (di or dj) and di * di + dj * dj <= radius_cells**2:
                src = mask[max(0, -di):n0 - max(0, di), max(0, -dj):n1 - max(0, dj)]
                out[max(0, di):n0 - max(0, -di), max(0, dj):n1 - max(0, -dj)] |= src
    return out


def route_field(occupied: np.ndarray, goal: tuple[int, int], cell_cost: np.ndarray | None = None) -> np.ndarray:
    """Shortest 8-connected path length (in cells) from every free cell to ``goal`` (inf where unreachable);
    a step into a cell costs its length times ``cell_cost`` there (1 if None). Vectorised Bellman-Ford:
    relax all cells against their 8 neighbours until nothing changes (exact for positive costs)."""
    n0, n1 = occupied.shape
    cost = np.ones(occupied.shape) if cell_cost is None else np.asarray(cell_cost, np.float64)
    dist = np.full(occupied.shape, np.inf)
    dist[goal] = 0.0
    blocked = occupied.copy()
    blocked[goal] = False
    for _ in range(4 * (n0 + n1) * 4):
        prev = dist
        new = dist.copy()
        for di, dj, length in _STEPS:
            # cell (a, b) reached from neighbour (a + di, b + dj)
            src = dist[max(0, di):n0 + min(0, di), max(0, dj):n1 + min(0, dj)]
            dst = new[max(0, -di):n0 + min(0, -di), max(0, -dj):n1 + min(0, -dj)]
            step = length * cost[max(0, -di):n0 + min(0, -di), max(0, -dj):n1 + min(0, -dj)]
            np.minimum(dst, src + step, out=dst)
        new[blocked] = np.inf
        new[goal] = 0.0
        dist = new
        if np.array_equal(dist, prev):
            break
    return dist


def clearance_cost(occupied: np.ndarray, cell: float, inflation: float, extra: float) -> np.ndarray:
    """Per-cell step cost: 1 at least ``inflation`` m from any occupied cell, rising linearly to 1 + ``extra``
    next to one (paths keep their distance from obstacles when they can)."""
    from scipy.ndimage import distance_transform_edt

    if not occupied.any():
        return np.ones(occupied.shape)
    clearance = distance_transform_edt(~occupied) * cell
    return 1.0 + extra * np.clip(1.0 - clearance / inflation, 0.0, 1.0)


def descend(dist: np.ndarray, cell: tuple[int, int], steps: int, escape: bool = True) -> tuple[int, int]:
    """The cell reached from ``cell`` by ``steps`` greedy moves to the lowest of its 8 neighbours. From a
    cell off the field (inside a padded obstacle) the first move goes to the finite cell of the 7 x 7 window
    that is nearest (the lower field value breaking ties), so a robot inside a mapped obstacle's padding
    first backs away from it rather than cutting through it. ``escape=False``: plain greedy moves from any cell
    (the privileged autopilot, which the perception datasets were collected with)."""
    n0, n1 = dist.shape
    i, j = cell
    if escape and not np.isfinite(dist[i, j]):
        best = (np.inf, np.inf, i, j)
        for a in range(max(0, i - 3), min(n0, i + 4)):
            for b in range(max(0, j - 3), min(n1, j + 4)):
                if np.isfinite(dist[a, b]) and (np.hypot(a - i, b - j), dist[a, b]) < best[:2]:
                    best = (np.hypot(a - i, b - j), dist[a, b], a, b)
        _, _, i, j = best
        steps -= 1
    for _ in range(steps):
        best = (dist[i, j], i, j)
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                a, b = i + di, j + dj
                if 0 <= a < n0 and 0 <= b < n1 and dist[a, b] < best[0]:
                    best = (dist[a, b], a, b)
        _, i, j = best
    return i, j
