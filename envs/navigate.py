"""``uno_gym/Navigate-v0``: a ground robot reaches a visible goal marker in a cluttered arena.

Each reset builds a walled arena, optionally split by a partition wall with a doorway, furnished
with tables/shelves and small clutter. The state vector gives the goal's bearing and distance;
obstacles are visible only to the camera. The autopilot follows a grid distance field to the goal over
everything (privileged: it collects the perception data).

A policy sees more: ``PerceptionObservation`` hands each perceived semantic map to ``perceived_state``,
which maps it into the robot's occupancy map (``envs.nav_map``: floor projection of the segmentation,
remembered over the episode) and appends the bearing of the route planned on that map plus the floor
plan's walls (a robot knows its building and its odometry, not where the furniture stands). The policy's
expert, ``policy_expert``, steers along the route planned on that same map (the ground-truth one under the
oracle), so what the expert decides is a function of what the policy sees.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from . import nav_map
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
CAMERA_FOVY = 80.0
"""Vertical field of view (deg) of ``ego_cam`` (the one place for it: the scene XML and the map use it)."""
ROUTE_LOOKAHEAD = 4
"""Cells (of GRID m) the route waypoint lies ahead of the robot along the planned distance field."""
INFLATION, INFLATION_COST = 1.0, 5.0
"""Within INFLATION m of a padded obstacle a route cell costs up to 1 + INFLATION_COST: routes keep clear."""
MAP_PAD = ROBOT_RADIUS + 0.1
"""Mapped obstacle cells are padded by this (m): the robot radius and a margin, as the floor plan is."""
NEAR_GOAL = 1.0
"""Closer than this (m), the route points at the goal itself."""


class NavigateEnv(UnoMujocoEnv):
    """Reach the green goal marker without touching walls, furniture or clutter."""

    class_names = NAV_CLASSES
    class_colors = NAV_COLORS
    background_class = 0
    state_names = ("speed", "sin_goal_bearing", "cos_goal_bearing", "goal_distance")
    # speed/MAX_FORWARD (reverse is 0.3 of forward); sin, cos; goal distance in arena sides (at most the diagonal)
    state_low = (-0.3, -1.0, -1.0, 0.0)
    state_high = (1.0, 1.0, 1.0, 1.5)
    uses_perceived_state = True
    perceived_state_names = (*state_names, "sin_route_bearing", "cos_route_bearing")
    # the state, then sin, cos of the bearing to the route waypoint planned on the perceived map
    perceived_state_low = (*state_low, -1.0, -1.0)
    perceived_state_high = (*state_high, 1.0, 1.0)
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
        self._wall_occ = _rasterise(walls, self._centers, ROBOT_RADIUS + 0.1)  # the floor plan, padded
        self._goal_cell = tuple(int(k) for k in np.argwhere(self._dist == 0)[0])
        gx, gy = self.goal  # the goal marker is known: mapped obstacles never close it
        self._near_goal = np.hypot(*np.meshgrid(self._centers - gx, self._centers - gy, indexing="ij")) < GOAL_RADIUS
        self._wall_route: np.ndarray | None = None  # floor-plan-only route field, planned on first need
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
        cams = (f'<camera name="ego_cam" pos="0.28 0 0.35" xyaxes="0 -1 0 0.1 0 1" fovy="{CAMERA_FOVY:g}"/>'
                '<camera name="chase_cam" pos="-3.5 0 2.8" xyaxes="0 -1 0 0.7 0 1" fovy="60"/>')
        return self.planar_ego_xml(robot, (0.0, 0.0, 0.17), cams)

    def _plan_layout(self, rng: np.random.Generator, tries: int = 200) -> bool:
        """Rasterise footprints, pick a reachable start/goal pair and the distance field to the goal.

        Returns False (and sets nothing) if ``tries`` goal cells give no start at least MIN_START_GOAL away.
        """
        h = self.arena_size / 2
        n = int(np.ceil(self.arena_size / GRID))
        centers = (np.arange(n) + 0.5) * GRID - h
        occ = _rasterise(self._footprints, centers, ROBOT_RADIUS + 0.1)
        free = np.argwhere(~occ)
        if len(free) == 0:
            return False
        for _ in range(tries):
            gi = free[rng.integers(len(free))]
            dist = nav_map.route_field(occ, (int(gi[0]), int(gi[1])))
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
        self.perceived_map = nav_map.OccupancyMap(self.arena_size, GRID)
        self._perceived_frames = 0  # frames perceived_state mapped this episode
        self._rays: dict[tuple[int, int], np.ndarray] = {}
        cam = self._ego_cam  # the camera's pose in the ego body, fixed for the episode
        cam_rot = np.zeros(9)
        mujoco.mju_quat2Mat(cam_rot, self.model.cam_quat[cam])
        self._cam_in_body = (self.model.cam_pos[cam] + (0.0, 0.0, self.model.body("ego").pos[2]),
                             cam_rot.reshape(3, 3))
        self._class_ids = ([self.class_names.index(c) for c in nav_map.FREE_CLASSES],
                           [self.class_names.index(c) for c in nav_map.OBSTACLE_CLASSES])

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

    # ------------------------------------------------------------------ the robot's map
    def _scan_into(self, grid: nav_map.OccupancyMap, semantic: np.ndarray) -> None:
        size = tuple(semantic.shape[1:])
        if size not in self._rays:
            self._rays[size] = nav_map.camera_rays(size, CAMERA_FOVY)
        x, y, yaw = self.ego_pose()
        c, s_ = np.cos(yaw), np.sin(yaw)
        body = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
        cam_pos, cam_rot = self._cam_in_body
        pts, down = nav_map.ground_points(self._rays[size], np.array([x, y, 0.0]) + body @ cam_pos, body @ cam_rot)
        free, hit = nav_map.scan_cells(semantic, *self._class_ids, pts, down, np.array([x, y]))
        grid.update(free, hit)

    def _route_target(self, grid: nav_map.OccupancyMap) -> np.ndarray:
        """The waypoint ROUTE_LOOKAHEAD cells ahead on the route planned over the walls and ``grid``'s
        obstacles (padded and inflated), or the goal when near it or when the map leaves no way there."""
        if self._goal_distance() < NEAR_GOAL:
            return self.goal
        x, y, _ = self.ego_pose()
        occ = self._wall_occ | (nav_map.dilate(grid.occupied(), MAP_PAD / GRID) & ~self._near_goal)
        key = np.packbits(occ).tobytes()
        if grid.plan_key != key:  # replan only when the padded map changed (most steps it does not)
            cost = nav_map.clearance_cost(occ, GRID, INFLATION, INFLATION_COST)
            grid.plan_key, grid.plan = key, nav_map.route_field(occ, self._goal_cell, cost)
        field = grid.plan
        cell = self._cell(x, y)
        i, j = nav_map.descend(field, cell, ROUTE_LOOKAHEAD)
        if not np.isfinite(field[i, j]):  # the map closed every way: fall back to the floor plan
            if self._wall_route is None:
                self._wall_route = nav_map.route_field(self._wall_occ, self._goal_cell)
            field = self._wall_route
            i, j = nav_map.descend(field, cell, ROUTE_LOOKAHEAD)
        if field[i, j] == 0 or not np.isfinite(field[i, j]):
            return self.goal
        return np.array([self._centers[i], self._centers[j]])

    def _cell(self, x: float, y: float) -> tuple[int, int]:
        i, j = self.perceived_map.cells(np.array([x, y]))
        return int(i), int(j)

    def _bearing(self, target: np.ndarray) -> float:
        """Angle (rad, in [-pi, pi]) from the robot's heading to ``target``."""
        x, y, yaw = self.ego_pose()
        return float(np.angle(np.exp(1j * (np.arctan2(target[1] - y, target[0] - x) - yaw))))

    def perceived_state(self, semantic: np.ndarray) -> np.ndarray:
        """Map one perceived (C, h, w) semantic map of the current frame, and return the policy's state: the
        environment's state plus sin, cos of the bearing to the route waypoint planned on the perceived map."""
        if self.data is None:
            raise RuntimeError("call reset() before perceived_state()")
        semantic = np.asarray(semantic, np.float32)
        if semantic.ndim != 3 or semantic.shape[0] != len(self.class_names):
            raise ValueError(f"semantic must be ({len(self.class_names)}, h, w) class probabilities, "
                             f"got shape {semantic.shape}")
        self._scan_into(self.perceived_map, semantic)
        self._perceived_frames += 1
        route = self._bearing(self._route_target(self.perceived_map))
        state = np.clip(self._state(), self._state_low, self._state_high)
        return np.concatenate([state, [np.sin(route), np.cos(route)]]).astype(np.float32)

    def policy_expert(self) -> np.ndarray:
        """The action the policy learns: steer along the route planned on the policy's own map (the one
        ``perceived_state`` built this episode; under the oracle front-end, the ground truth's). Labels that
        follow the map the policy sees are a function of its input; labels from a better map than it has are
        not (where two maps route an obstacle on different sides, regression averages the turns to zero)."""
        if self.data is None:
            raise RuntimeError("call reset() before policy_expert()")
        if not self._perceived_frames:
            raise RuntimeError("policy_expert needs the map perceived_state() builds: wrap the env in "
                               "PerceptionObservation (front_end='oracle' for the ground-truth map)")
        return self._steer(self._route_target(self.perceived_map))

    def _steer(self, target: np.ndarray) -> np.ndarray:
        """Turn towards ``target``, slowing as the heading error grows (and near the goal)."""
        err = self._bearing(target)
        turn = np.clip(2.0 * err, -1, 1)
        forward = np.clip(1.0 - abs(err) / 0.8, 0.0, 1.0) * (0.6 if self._goal_distance() < NEAR_GOAL else 0.9)
        return np.array([turn, forward], np.float32)

    def autopilot(self) -> np.ndarray:
        """Descend the distance field (``nav_map.route_field``) 4 cells ahead, steer towards that point (privileged)."""
        if self.data is None:
            raise RuntimeError("call reset() before autopilot()")
        x, y, yaw = self.ego_pose()
        n = len(self._centers)
        cell = np.clip(np.round((np.array([x, y]) + self.arena_size / 2) / GRID - 0.5).astype(int), 0, n - 1)
        i, j = nav_map.descend(self._dist, (int(cell[0]), int(cell[1])), 4, escape=False)
        target = self.goal if self._goal_distance() < 1.0 else np.array([self._centers[i], self._centers[j]])
        err = float(np.angle(np.exp(1j * (np.arctan2(target[1] - y, target[0] - x) - yaw))))
        turn = np.clip(2.0 * err, -1, 1)
        forward = np.clip(1.0 - abs(err) / 0.8, 0.0, 1.0) * (0.6 if self._goal_distance() < 1.0 else 0.9)
        return np.array([turn, forward], np.float32)


def _rasterise(footprints: list[tuple[float, float, float, float, float]], centers: np.ndarray,
               pad: float) -> np.ndarray:
    """Grid cells (centres ``centers`` on both axes) within ``pad`` of any rotated-box footprint."""
    X, Y = np.meshgrid(centers, centers, indexing="ij")
    occ = np.zeros(X.shape, bool)
    for cx, cy, hx, hy, yaw in footprints:
        dx, dy = X - cx, Y - cy
        lx = np.abs(dx * np.cos(yaw) + dy * np.sin(yaw))
        ly = np.abs(-dx * np.sin(yaw) + dy * np.cos(yaw))
        occ |= (lx <= hx + pad) & (ly <= hy + pad)
    return occ
