"""``uno_gym/Navigate-v0``: a ground robot reaches a visible goal marker in a cluttered arena.

Each reset builds a walled arena, optionally split by a partition wall with a doorway, furnished
with tables/shelves and small clutter. The state vector gives the goal's bearing and distance;
obstacles are visible only to the camera. The autopilot follows a grid distance field to the goal.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

from .base import UnoMujocoEnv
from .scene import EGO_CONTYPE, SceneBuilder

NAV_CLASSES: tuple[str, ...] = ("background", "floor", "wall", "furniture", "clutter", "goal")
NAV_COLORS = np.array(
    [[0, 0, 0], [160, 130, 100], [200, 200, 210], [110, 60, 160], [230, 200, 20], [0, 220, 90]], np.uint8
)
GRID = 0.2  # planner cell size (m)
ROBOT_RADIUS = 0.3
MAX_FORWARD, MAX_TURN = 1.0, 1.5
GOAL_RADIUS = 0.6
MAX_ITEMS = 500
"""Largest num_furniture / num_clutter accepted (keeps scenes within the renderer's geoms)."""
MIN_START_GOAL = 5.0
"""Shortest path (m) from start to goal that a layout must allow."""


class NavigateEnv(UnoMujocoEnv):
    """Reach the green goal marker without touching walls, furniture or clutter."""

    class_names = NAV_CLASSES
    class_colors = NAV_COLORS
    background_class = 0
    state_names = ("speed", "sin_goal_bearing", "cos_goal_bearing", "goal_distance")
    # speed/MAX_FORWARD (reverse is 0.3 of forward); sin, cos; goal distance in arena sides (at most the diagonal)
    state_low = (-0.3, -1.0, -1.0, 0.0)
    state_high = (1.0, 1.0, 1.0, 1.5)
    control_dt = 0.1
    scene_extent = 5.0
    fog_range = 60.0
    sky = ((0.25, 0.25, 0.28), (0.35, 0.35, 0.38))

    def __init__(self, arena_size: float = 12.0, num_furniture: int = 5, num_clutter: int = 8,
                 **kwargs: Any) -> None:
        if (isinstance(arena_size, (bool, np.bool_))
                or not isinstance(arena_size, (int, float, np.integer, np.floating)) or not 6 <= arena_size <= 40):
            raise ValueError(f"arena_size must be a number within 6..40 m, got {arena_size!r}")
        for name, v in (("num_furniture", num_furniture), ("num_clutter", num_clutter)):
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) or not 0 <= v <= MAX_ITEMS:
                raise ValueError(f"{name} must be an integer in 0..{MAX_ITEMS}, got {v!r}")
        self.arena_size, self.num_furniture, self.num_clutter = float(arena_size), int(num_furniture), int(num_clutter)
        kwargs.setdefault("max_depth", 20.0)
        super().__init__(**kwargs)

    # ------------------------------------------------------------------ scene
    def _solid_box(self, b: SceneBuilder, cls: str, center, half, rgba, yaw: float = 0.0) -> None:
        b.geom(cls, solid=True, type="box", pos=(center[0], center[1], half[2]), size=half,
               euler=(0, 0, yaw), rgba=rgba)
        self._footprints.append((center[0], center[1], half[0], half[1], yaw))

    @staticmethod
    def _furniture_footprint(item: tuple) -> tuple[float, float, float, float, float]:
        c, half, _, yaw = item
        return (c[0], c[1], half[0], half[1], yaw)

    @staticmethod
    def _clutter_footprint(item: tuple) -> tuple[float, float, float, float, float]:
        c, r, _, _ = item
        return (c[0], c[1], r, r, 0.0)

    def _build_scene(self, b: SceneBuilder, rng: np.random.Generator) -> str:
        h = self.arena_size / 2
        self._footprints: list[tuple[float, float, float, float, float]] = []
        floor_rgba = (*np.clip(NAV_COLORS[1] / 255 + rng.uniform(-0.1, 0.1, 3), 0, 1), 1)
        b.geom("floor", type="plane", size=(h + 1, h + 1, h + 1), rgba=floor_rgba)
        wall_rgba = (*np.clip(NAV_COLORS[2] / 255 + rng.uniform(-0.1, 0.05, 3), 0, 1), 1)
        for cx, cy, hx, hy in ((0, h, h, 0.1), (0, -h, h, 0.1), (h, 0, 0.1, h), (-h, 0, 0.1, h)):
            self._solid_box(b, "wall", (cx, cy), (hx, hy, 1.2), wall_rgba)
        if rng.random() < 0.6:  # partition wall across x = wx with a doorway at y = gy
            wx, gy, gap = rng.uniform(-h / 3, h / 3), rng.uniform(-h + 1.5, h - 1.5), 0.9
            lo, hi = (-h, gy - gap), (gy + gap, h)
            for y0, y1 in (lo, hi):
                if y1 - y0 > 0.1:
                    self._solid_box(b, "wall", (wx, (y0 + y1) / 2), (0.08, (y1 - y0) / 2, 1.2), wall_rgba)
        furniture, clutter = [], []
        for _ in range(self.num_furniture):
            half = (rng.uniform(0.3, 0.9), rng.uniform(0.3, 0.9), rng.uniform(0.3, 0.6))
            c = rng.uniform(-h + 1, h - 1, 2)
            rgba = (*np.clip(NAV_COLORS[3] / 255 + rng.uniform(-0.2, 0.2, 3), 0, 1), 1)
            furniture.append((c, half, rgba, float(rng.uniform(0, np.pi))))
        for _ in range(self.num_clutter):
            c = rng.uniform(-h + 0.5, h - 0.5, 2)
            r, z = rng.uniform(0.1, 0.25), rng.uniform(0.1, 0.35)
            rgba = (*np.clip(NAV_COLORS[4] / 255 + rng.uniform(-0.25, 0.1, 3), 0, 1), 1)
            clutter.append((c, r, z, rgba))
        # A layout too crowded for a start/goal pair keeps fewer items: half of them, then a quarter, ...,
        # down to the empty room (walls only), which always has one.
        walls = list(self._footprints)
        n_f, n_c = len(furniture), len(clutter)
        while True:
            self._footprints = walls + [self._furniture_footprint(f) for f in furniture[:n_f]] + [
                self._clutter_footprint(c) for c in clutter[:n_c]]
            if self._plan_layout(rng, tries=200 if (n_f, n_c) == (len(furniture), len(clutter)) else 50):
                break
            if n_f == n_c == 0:
                raise RuntimeError("no start/goal pair even in the empty room")  # unreachable for arena >= 6 m
            n_f, n_c = n_f // 2, n_c // 2
        self.layout_items = (n_f, n_c)  # (furniture, clutter) kept: fewer than asked only when crowded
        for c, half, rgba, yaw in furniture[:n_f]:
            b.geom("furniture", solid=True, type="box", pos=(c[0], c[1], half[2]), size=half,
                   euler=(0, 0, yaw), rgba=rgba)
        for c, r, z, rgba in clutter[:n_c]:
            b.geom("clutter", solid=True, type="cylinder", pos=(c[0], c[1], z), size=(r, z), rgba=rgba)
        gx, gy = self.goal
        b.geom("goal", type="cylinder", pos=(gx, gy, 0.75), size=(0.25, 0.75), rgba=(0.0, 0.86, 0.35, 1))
        b.geom("goal", type="sphere", pos=(gx, gy, 1.7), size=(0.3,), rgba=(0.0, 0.86, 0.35, 1))
        robot = b.body_xml("clutter", [
            dict(type="cylinder", size=(ROBOT_RADIUS, 0.15), pos=(0, 0, 0), rgba=(0.2, 0.2, 0.25, 1)),
        ], contype=EGO_CONTYPE)
        cams = ('<camera name="ego_cam" pos="0.28 0 0.35" xyaxes="0 -1 0 0.1 0 1" fovy="80"/>'
                '<camera name="chase_cam" pos="-3.5 0 2.8" xyaxes="0 -1 0 0.7 0 1" fovy="60"/>')
        return self.planar_ego_xml(robot, (0.0, 0.0, 0.17), cams)

    def _plan_layout(self, rng: np.random.Generator, tries: int = 200) -> bool:
        """Rasterise footprints, pick a reachable start/goal pair and the BFS distance field to the goal.

        Returns False (and sets nothing) if ``tries`` goal cells give no start at least MIN_START_GOAL away.
        """
        h = self.arena_size / 2
        n = int(np.ceil(self.arena_size / GRID))
        centers = (np.arange(n) + 0.5) * GRID - h
        X, Y = np.meshgrid(centers, centers, indexing="ij")
        occ = np.zeros((n, n), bool)
        pad = ROBOT_RADIUS + 0.1
        for cx, cy, hx, hy, yaw in self._footprints:
            dx, dy = X - cx, Y - cy
            lx = np.abs(dx * np.cos(yaw) + dy * np.sin(yaw))
            ly = np.abs(-dx * np.sin(yaw) + dy * np.cos(yaw))
            occ |= (lx <= hx + pad) & (ly <= hy + pad)
        free = np.argwhere(~occ)
        if len(free) == 0:
            return False
        for _ in range(tries):
            gi = free[rng.integers(len(free))]
            dist = _bfs(occ, tuple(gi))
            d_free = dist[free[:, 0], free[:, 1]]
            cand = free[(d_free * GRID >= MIN_START_GOAL) & np.isfinite(d_free)]
            if len(cand):
                si = cand[rng.integers(len(cand))]
                break
        else:  # crowded layout: the caller retries with fewer items
            return False
        self._occ, self._dist, self._centers = occ, dist, centers
        self.goal = np.array([centers[gi[0]], centers[gi[1]]])
        self.start = np.array([centers[si[0]], centers[si[1]]])
        return True

    # ------------------------------------------------------------------ task
    def _reset_task(self, rng: np.random.Generator) -> None:
        self.data.qpos[:3] = (self.start[0], self.start[1], rng.uniform(-np.pi, np.pi))
        self.speed = 0.0
        self._last_dist = self._goal_distance()

    def _goal_distance(self) -> float:
        x, y, _ = self.ego_pose()
        return float(np.hypot(self.goal[0] - x, self.goal[1] - y))

    def _control(self, action: np.ndarray) -> None:
        turn, forward = float(action[0]), float(action[1])
        self.speed = MAX_FORWARD * (forward if forward >= 0 else 0.3 * forward)
        self._set_ego_velocity(self.speed, MAX_TURN * turn)

    def _task_step(self, collided: bool) -> tuple[dict[str, float], bool, dict[str, Any]]:
        dist = self._goal_distance()
        success = dist < GOAL_RADIUS and not collided
        terms = {
            "progress": self._last_dist - dist,
            "time": -0.01,
            "collision": -10.0 if collided else 0.0,
            "success": 10.0 if success else 0.0,
        }
        self._last_dist = dist
        info = {"is_success": bool(success), "collision": bool(collided), "goal_distance": dist}
        return terms, bool(collided or success), info

    def _state(self) -> np.ndarray:
        x, y, yaw = self.ego_pose()
        bearing = float(np.angle(np.exp(1j * (np.arctan2(self.goal[1] - y, self.goal[0] - x) - yaw))))
        return np.array([self.speed / MAX_FORWARD, np.sin(bearing), np.cos(bearing),
                         self._goal_distance() / self.arena_size], np.float32)

    def autopilot(self) -> np.ndarray:
        """Descend the BFS distance field a few cells ahead and steer towards that point (privileged)."""
        if self.data is None:
            raise RuntimeError("call reset() before autopilot()")
        x, y, yaw = self.ego_pose()
        n = len(self._centers)
        cell = np.clip(np.round((np.array([x, y]) + self.arena_size / 2) / GRID - 0.5).astype(int), 0, n - 1)
        i, j = int(cell[0]), int(cell[1])
        for _ in range(4):
            best = (self._dist[i, j], i, j)
            for di in (-1, 0, 1):
                for dj in (-1, 0, 1):
                    a, b = i + di, j + dj
                    if 0 <= a < n and 0 <= b < n and self._dist[a, b] < best[0]:
                        best = (self._dist[a, b], a, b)
            _, i, j = best
        target = self.goal if self._goal_distance() < 1.0 else np.array([self._centers[i], self._centers[j]])
        err = float(np.angle(np.exp(1j * (np.arctan2(target[1] - y, target[0] - x) - yaw))))
        turn = np.clip(2.0 * err, -1, 1)
        forward = np.clip(1.0 - abs(err) / 0.8, 0.0, 1.0) * (0.6 if self._goal_distance() < 1.0 else 0.9)
        return np.array([turn, forward], np.float32)


def _bfs(occ: np.ndarray, goal: tuple[int, int]) -> np.ndarray:
    """8-connected BFS step distance from ``goal`` over free cells (inf where unreachable)."""
    n0, n1 = occ.shape
    dist = np.full(occ.shape, np.inf)
    dist[goal] = 0.0
    q = deque([goal])
    steps = [(-1, 0, 1.0), (1, 0, 1.0), (0, -1, 1.0), (0, 1, 1.0),
             (-1, -1, 1.414), (-1, 1, 1.414), (1, -1, 1.414), (1, 1, 1.414)]
    while q:
        i, j = q.popleft()
        d = dist[i, j]
        for di, dj, c in steps:
            a, b = i + di, j + dj
            if 0 <= a < n0 and 0 <= b < n1 and not occ[a, b] and d + c < dist[a, b]:
                dist[a, b] = d + c
                q.append((a, b))
    return dist
