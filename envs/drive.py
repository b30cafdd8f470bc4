"""``uno_gym/Drive-v0``: an ego car follows a procedurally generated road with obstacles in its lane.

The road (straights and arcs) has lane markings, sidewalks, buildings, trees, pedestrians walking
the sidewalks, oncoming traffic, and cones, barriers and stopped cars blocking the ego lane, so the
policy must *see* to avoid them. The state vector gives speed, heading error, lane offset, curvature
ahead and progress; obstacles appear only in the camera.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .base import UnoMujocoEnv
from .route import Route, generate_route, tiles
from .scene import EGO_CONTYPE, SceneBuilder

ROAD_HALF_WIDTH = 3.5
LANE_OFFSET = -ROAD_HALF_WIDTH / 2  # right-hand traffic: ego lane centre is right of the centreline
SIDEWALK_WIDTH = 2.5
WHEELBASE = 2.7
MAX_STEER = 0.45
MAX_SPEED = 12.0
CAR_HALF = (2.0, 0.9, 0.55)
MAX_ACTORS = 50
"""Largest num_obstacles / num_oncoming / num_pedestrians accepted (keeps scenes within the renderer's geoms)."""

DRIVE_CLASSES: tuple[str, ...] = (
    "sky", "road", "lane_marking", "sidewalk", "terrain", "building", "vegetation", "vehicle", "pedestrian",
    "obstacle",
)
DRIVE_COLORS = np.array(
    [[135, 180, 230], [70, 70, 75], [240, 240, 240], [170, 165, 160], [90, 140, 60], [150, 100, 80],
     [30, 100, 40], [20, 40, 200], [220, 20, 60], [255, 140, 0]], np.uint8,
)


def _yaw_between(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.arctan2(b[1] - a[1], b[0] - a[0]))


class DriveEnv(UnoMujocoEnv):
    """Drive to the end of a procedurally generated road without collision or leaving the road."""

    class_names = DRIVE_CLASSES
    class_colors = DRIVE_COLORS
    background_class = 0
    state_names = ("speed", "sin_heading_error", "cos_heading_error", "lane_offset", "curvature_ahead",
                   "progress")
    # speed/MAX_SPEED; sin, cos; lane offset in road half-widths (off the road ends the episode);
    # heading change (rad, wrapped); arc-length progress (the episode ends at the route's end)
    state_low = (0.0, -1.0, -1.0, -3.0, -np.pi, -0.25)
    state_high = (1.0, 1.0, 1.0, 3.0, np.pi, 1.25)
    control_dt = 0.1
    scene_extent = 10.0

    def __init__(self, route_length: float = 120.0, num_obstacles: int = 3, num_oncoming: int = 2,
                 num_pedestrians: int = 4, **kwargs: Any) -> None:
        if (isinstance(route_length, (bool, np.bool_))
                or not isinstance(route_length, (int, float, np.integer, np.floating))
                or not 40 <= route_length <= 1000):
            raise ValueError(f"route_length must be a number within 40..1000 m, got {route_length!r}")
        counts = {}
        for name, v in (("num_obstacles", num_obstacles), ("num_oncoming", num_oncoming),
                        ("num_pedestrians", num_pedestrians)):
            if (isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer))
                    or not 0 <= v <= MAX_ACTORS):
                raise ValueError(f"{name} must be an integer in 0..{MAX_ACTORS}, got {v!r}")
            counts[name] = int(v)
        self.route_length = float(route_length)
        self.num_obstacles, self.num_oncoming, self.num_pedestrians = counts.values()
        super().__init__(**kwargs)

    # ------------------------------------------------------------------ scene
    def _box_along(self, b: SceneBuilder, cls: str, s0: float, s1: float, d: float, half_w: float,
                   z: float, half_h: float, solid: bool = False, rgba=None, pad: float = 0.25) -> None:
        p0, p1 = self.route.offset_point(s0, d), self.route.offset_point(s1, d)
        mid = (p0 + p1) / 2
        half_l = np.linalg.norm(p1 - p0) / 2 + pad
        b.geom(cls, solid=solid, type="box", pos=(mid[0], mid[1], z), size=(half_l, half_w, half_h),
               euler=(0, 0, _yaw_between(p0, p1)), rgba=rgba if rgba is not None else self._rgba(cls))

    def _rgba(self, cls: str, jitter: float = 0.0) -> tuple:
        c = DRIVE_COLORS[DRIVE_CLASSES.index(cls)] / 255.0
        if jitter:
            c = np.clip(c + self._scene_rng.uniform(-jitter, jitter, 3), 0, 1)
        return (*c, 1.0)

    def _build_scene(self, b: SceneBuilder, rng: np.random.Generator) -> str:
        self._scene_rng = rng
        self.route: Route = generate_route(rng, self.route_length)
        L = self.route.length
        b.geom("terrain", type="plane", size=(500, 500, 100.0), pos=(0, 0, 0), rgba=self._rgba("terrain"))
        walk_d = ROAD_HALF_WIDTH + SIDEWALK_WIDTH / 2
        for s0, s1 in tiles(self.route):
            self._box_along(b, "road", s0, s1, 0.0, ROAD_HALF_WIDTH, 0.01, 0.01)
            for side in (-1, 1):
                self._box_along(b, "sidewalk", s0, s1, side * walk_d, SIDEWALK_WIDTH / 2, 0.06, 0.06)
            if (s1 - s0) > 3:
                sm = (s0 + s1) / 2
                self._box_along(b, "lane_marking", sm - 1.0, sm + 1.0, 0.0, 0.1, 0.025, 0.01, pad=0)
        # Buildings and trees line both sides, beyond the sidewalk.
        for side in (-1, 1):
            s = float(rng.uniform(0, 8))
            while s < L + 10:
                if rng.random() < 0.65:
                    depth, length, height = rng.uniform(3, 7), rng.uniform(3, 7), rng.uniform(3, 10)
                    d = side * (ROAD_HALF_WIDTH + SIDEWALK_WIDTH + 1.5 + depth + rng.uniform(0, 4))
                    _, h = self.route.at(min(s, L))
                    p = self.route.offset_point(min(s, L), d)
                    b.geom("building", solid=True, type="box", pos=(p[0], p[1], height),
                           size=(length, depth, height), euler=(0, 0, h), rgba=self._rgba("building", 0.2))
                    s += 2 * length + rng.uniform(2, 6)
                else:
                    d = side * (ROAD_HALF_WIDTH + SIDEWALK_WIDTH + 0.8)
                    p = self.route.offset_point(min(s, L), d)
                    b.geom("vegetation", solid=True, type="cylinder", pos=(p[0], p[1], 1.2), size=(0.18, 1.2),
                           rgba=(0.35, 0.22, 0.1, 1))
                    b.geom("vegetation", type="sphere", pos=(p[0], p[1], 3.0), size=(rng.uniform(1.0, 1.8),),
                           rgba=self._rgba("vegetation", 0.1))
                    s += rng.uniform(5, 10)
        # Obstacles blocking the ego lane, spaced so the car can return to its lane between them.
        self.obstacles: list[tuple[float, float]] = []  # (s, d) of each obstacle's centre
        if self.num_obstacles:
            span = (35.0, L - 20.0)
            slots = np.linspace(*span, self.num_obstacles + 1)
            for k in range(self.num_obstacles):
                s = float(rng.uniform(slots[k], max(slots[k], slots[k + 1] - 12)))
                self._add_obstacle(b, rng, s)
        # Pedestrians walk along the sidewalks; oncoming cars drive the left lane.
        for k in range(self.num_pedestrians):
            side = 1 if k % 2 else -1
            b.mocap(f"ped{k}", "pedestrian", pos=(0, 0, -20), geoms=[
                dict(type="capsule", size=(0.25, 0.55), pos=(0, 0, 0.85), rgba=self._rgba("pedestrian", 0.25)),
                dict(type="sphere", size=(0.2,), pos=(0, 0, 1.65), rgba=(0.9, 0.75, 0.6, 1)),
            ])
        for k in range(self.num_oncoming):
            b.mocap(f"car{k}", "vehicle", pos=(0, 0, -20), geoms=self._car_geoms(self._rgba("vehicle", 0.4)))
        cams = ('<camera name="ego_cam" pos="2.05 0 0.45" xyaxes="0 -1 0 0.12 0 1" fovy="75"/>'
                '<camera name="chase_cam" pos="-9 0 3.5" xyaxes="0 -1 0 0.38 0 1" fovy="55"/>')
        ego = b.body_xml("vehicle", self._car_geoms((0.85, 0.1, 0.1, 1)), contype=EGO_CONTYPE)
        return self.planar_ego_xml(ego, (0.0, 0.0, CAR_HALF[2] + 0.15), cams)

    @staticmethod
    def _car_geoms(rgba) -> list[dict]:
        return [
            dict(type="box", size=CAR_HALF, pos=(0, 0, 0), rgba=rgba),
            dict(type="box", size=(1.0, 0.8, 0.3), pos=(-0.3, 0, CAR_HALF[2] + 0.3), rgba=rgba),
        ]

    def _add_obstacle(self, b: SceneBuilder, rng: np.random.Generator, s: float) -> None:
        kind = rng.choice(["cones", "barrier", "stopped_car"])
        p, h = self.route.at(s)
        if kind == "stopped_car":
            q = self.route.offset_point(s, LANE_OFFSET)
            for g in self._car_geoms(self._rgba("vehicle", 0.4)):
                gpos = np.asarray(g["pos"], float)
                off = np.array([np.cos(h), np.sin(h)]) * gpos[0]
                b.geom("vehicle", solid=True, type="box", size=g["size"], rgba=g["rgba"],
                       pos=(q[0] + off[0], q[1] + off[1], CAR_HALF[2] + 0.15 + gpos[2]), euler=(0, 0, h))
        elif kind == "barrier":
            q = self.route.offset_point(s, LANE_OFFSET)
            b.geom("obstacle", solid=True, type="box", size=(0.25, 1.4, 0.5), pos=(q[0], q[1], 0.5),
                   euler=(0, 0, h), rgba=(0.9, 0.2, 0.1, 1))
        else:
            for d in np.linspace(LANE_OFFSET - 1.1, LANE_OFFSET + 1.1, 3):
                q = self.route.offset_point(s + rng.uniform(-0.5, 0.5), d)
                b.geom("obstacle", solid=True, type="cylinder", size=(0.3, 0.4), pos=(q[0], q[1], 0.4),
                       rgba=self._rgba("obstacle", 0.05))
        self.obstacles.append((s, LANE_OFFSET))

    # ------------------------------------------------------------------ task
    def _reset_task(self, rng: np.random.Generator) -> None:
        m = self.model
        self._mocap = {name: m.body(name).mocapid[0] for name in
                       [f"ped{k}" for k in range(self.num_pedestrians)] + [f"car{k}" for k in range(self.num_oncoming)]}
        L = self.route.length
        self._peds = [(float(rng.uniform(0, L)), float(rng.choice([-1.0, 1.0])) * 1.3) for _ in range(self.num_pedestrians)]
        self._cars = [float(rng.uniform(60, L + 60)) for _ in range(self.num_oncoming)]
        start = self.route.offset_point(2.0, LANE_OFFSET)
        self.data.qpos[:3] = (start[0], start[1], self.route.at(2.0)[1])
        self.speed = float(rng.uniform(3.0, 6.0))
        self._s, self._d, self._idx = self.route.project(start)
        self._last_s = self._s
        self._avoid_offset = LANE_OFFSET  # the autopilot's planned lateral offset, advanced in each step
        self._move_actors()

    def _move_actors(self) -> None:
        t = self.steps * self.control_dt
        L = self.route.length
        walk_d = ROAD_HALF_WIDTH + SIDEWALK_WIDTH / 2
        for k, (s0, v) in enumerate(self._peds):
            side = 1 if k % 2 else -1
            s = (s0 + v * t) % L
            p, h = self.route.at(s)
            q = self.route.offset_point(s, side * walk_d)
            self.data.mocap_pos[self._mocap[f"ped{k}"]] = (q[0], q[1], 0.12)
        for k, s0 in enumerate(self._cars):
            s = s0 - 7.0 * t
            mid = self._mocap[f"car{k}"]
            if s < -10 or any(abs(s - so) < 22 for so, _ in self.obstacles):
                self.data.mocap_pos[mid] = (0, 0, -20)  # out of play near lane blockages
                continue
            p, h = self.route.at(s)
            q = self.route.offset_point(s, -LANE_OFFSET)
            self.data.mocap_pos[mid] = (q[0], q[1], CAR_HALF[2] + 0.15)
            self.data.mocap_quat[mid] = (np.cos((h + np.pi) / 2), 0, 0, np.sin((h + np.pi) / 2))

    def _control(self, action: np.ndarray) -> None:
        self._avoid_offset = self._next_avoid_offset()[0]  # the plan follows the state, whoever drives
        steer, throttle = float(action[0]), float(action[1])
        accel = 4.0 * throttle if throttle >= 0 else 8.0 * throttle
        self.speed = float(np.clip(self.speed + accel * self.control_dt - 0.05 * self.speed * self.control_dt,
                                   0.0, MAX_SPEED))
        yaw_rate = self.speed * np.tan(MAX_STEER * steer) / WHEELBASE
        self._set_ego_velocity(self.speed, yaw_rate)
        self._move_actors()

    def _task_step(self, collided: bool) -> tuple[dict[str, float], bool, dict[str, Any]]:
        x, y, yaw = self.ego_pose()
        self._s, self._d, self._idx = self.route.project(np.array([x, y]), self._idx)
        progress = self._s - self._last_s
        self._last_s = self._s
        offroad = abs(self._d) > ROAD_HALF_WIDTH
        success = self._s >= self.route.length - 5.0 and not collided and not offroad
        terms = {
            "progress": 0.1 * progress,
            "lane": -0.01 * abs(self._d - LANE_OFFSET),
            "collision": -10.0 if collided else 0.0,
            "offroad": -10.0 if offroad else 0.0,
            "success": 10.0 if success else 0.0,
        }
        info = {"is_success": bool(success), "collision": bool(collided), "offroad": bool(offroad),
                "route_progress": float(self._s / self.route.length), "speed": self.speed}
        return terms, bool(collided or offroad or success), info

    def _state(self) -> np.ndarray:
        _, _, yaw = self.ego_pose()
        _, h = self.route.at(self._s)
        err = float(np.angle(np.exp(1j * (yaw - h))))
        return np.array([
            self.speed / MAX_SPEED, np.sin(err), np.cos(err), (self._d - LANE_OFFSET) / ROAD_HALF_WIDTH,
            self.route.heading_change(self._s, 15.0), self._s / self.route.length,
        ], np.float32)

    def _next_avoid_offset(self) -> tuple[float, bool]:
        """The avoidance plan's lateral offset for this step (moves at most 0.6 m towards the target lane,
        the left lane while an obstacle is near) and whether the lane is blocked; changes no state."""
        blocked = any(-8.0 <= so - self._s <= 24.0 for so, _ in self.obstacles)
        target = -LANE_OFFSET if blocked else LANE_OFFSET
        return self._avoid_offset + float(np.clip(target - self._avoid_offset, -0.6, 0.6)), blocked

    def autopilot(self) -> np.ndarray:
        """Pure pursuit on the ego lane, swerving to the left lane around obstacles (privileged; no side effects)."""
        if self.data is None:
            raise RuntimeError("call reset() before autopilot()")
        s = self._s
        offset, blocked = self._next_avoid_offset()
        look = 6.0 + 0.5 * self.speed
        goal = self.route.offset_point(s + look, offset)
        x, y, yaw = self.ego_pose()
        alpha = np.arctan2(goal[1] - y, goal[0] - x) - yaw
        alpha = float(np.angle(np.exp(1j * alpha)))
        steer = np.arctan2(2 * WHEELBASE * np.sin(alpha), look) / MAX_STEER
        curve = abs(self.route.heading_change(s, 20.0))
        v_target = 9.0 - 8.0 * min(curve, 0.5) - (2.0 if blocked else 0.0)
        throttle = np.clip(0.6 * (v_target - self.speed), -1, 1)
        return np.array([np.clip(steer, -1, 1), throttle], np.float32)
