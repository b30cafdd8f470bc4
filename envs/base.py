"""The one base environment: simulation, seeding, camera rendering, segmentation and degradation.

Subclasses (``DriveEnv``, ``NavigateEnv``) supply the procedurally generated scene, the ego's
motion model, the reward terms, termination, the state vector and a privileged autopilot.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from uno_gym import conditions as cond_lib

from .render import SensorRenderer
from .scene import EGO_CONTYPE, SceneBuilder


def fog_visibility(fog: float, clear_range: float) -> float:
    """Distance (m) at which in-simulation fog fully hides the scene, for fog level 0..100.

    Fog 50 sees about a quarter of ``clear_range`` and fog 100 about 6%: dense, but not a whiteout.
    """
    return float(clear_range * 0.06 ** (fog / 100.0))


class UnoMujocoEnv(gym.Env):
    """RGB-D + ground-truth segmentation from an egocentric camera in a MuJoCo scene, with weather
    (in-sim fog) and sensor degradations (``uno_gym.degrade``) that can change mid-episode.

    Arguments: ``width``/``height`` of the camera (default 64); ``fog`` 0..100 (in-simulation);
    ``condition`` a condition or schedule name (``uno_gym.conditions``); ``severity`` 1..5 (default 3);
    ``schedule`` (step, condition) pairs or a schedule name; ``max_depth`` metres (depth is clipped);
    ``observe_segmentation`` also puts the ground truth in the observation; ``render_mode="rgb_array"``
    with ``render_size`` gives a chase-camera view; ``render_rgbd=False`` renders segmentation only
    (rgb/depth are zeros: for policies trained on ground-truth maps). ``reset(options=...)`` accepts
    ``condition``, ``schedule``, ``severity`` and ``fog`` to change them for the next episode.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}
    class_names: tuple[str, ...] = ()
    class_colors: np.ndarray = np.zeros((0, 3), np.uint8)
    background_class: int = 0
    state_names: tuple[str, ...] = ()
    control_dt: float = 0.1
    physics_dt: float = 0.02
    scene_extent: float = 10.0
    fog_range: float = 150.0
    sky: tuple = ((0.55, 0.7, 0.9), (0.85, 0.9, 0.95))

    def __init__(
        self,
        width: int = 64,
        height: int = 64,
        fog: float = 0.0,
        condition: str | cond_lib.Condition | None = None,
        severity: int | None = None,
        schedule: Any = None,
        max_depth: float = 50.0,
        observe_segmentation: bool = False,
        render_mode: str | None = None,
        render_size: int = 256,
        render_rgbd: bool = True,
    ) -> None:
        for name, v in (("width", width), ("height", height)):
            if not isinstance(v, (int, np.integer)) or not 16 <= v <= 1024:
                raise ValueError(f"{name} must be an integer in 16..1024, got {v!r}")
        if not 0 <= float(fog) <= 100:
            raise ValueError(f"fog must be within 0..100, got {fog!r}")
        if not float(max_depth) > 0:
            raise ValueError(f"max_depth must be positive, got {max_depth!r}")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        if condition is not None and schedule is not None:
            raise ValueError("give either condition or schedule, not both")
        self.width, self.height = int(width), int(height)
        self.fog = float(fog)
        self.max_depth = float(max_depth)
        self.observe_segmentation = bool(observe_segmentation)
        self.render_mode = render_mode
        self.render_size = int(render_size)
        self.render_rgbd = bool(render_rgbd)
        self._follows_fog = condition is None and schedule is None
        self._schedule = self._make_schedule(condition, severity, schedule)
        self.metadata = {**self.metadata, "render_fps": int(round(1.0 / self.control_dt))}
        self.frame_skip = max(1, int(round(self.control_dt / self.physics_dt)))

        h, w = self.height, self.width
        obs = {
            "rgb": spaces.Box(0, 255, (h, w, 3), np.uint8),
            "depth": spaces.Box(0.0, self.max_depth, (h, w, 1), np.float32),
            "state": spaces.Box(-np.inf, np.inf, (len(self.state_names),), np.float32),
        }
        if self.observe_segmentation:
            obs["segmentation"] = spaces.Box(0, len(self.class_names) - 1, (h, w), np.int64)
        self.observation_space = spaces.Dict(obs)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)

        self.model: mujoco.MjModel | None = None
        self.data: mujoco.MjData | None = None
        self.geom_class = np.zeros(0, np.int64)
        self._renderer: SensorRenderer | None = None
        self._chase: SensorRenderer | None = None
        self._bound_model: bool | None = None
        self._noise_rng = np.random.default_rng(0)
        self.steps = 0

    # ------------------------------------------------------------------ conditions
    def _make_schedule(self, condition, severity, schedule) -> tuple[tuple[int, cond_lib.Condition], ...]:
        if schedule is not None:
            return cond_lib.resolve_schedule(schedule, severity)
        if isinstance(condition, str) and cond_lib.is_schedule_name(condition):
            return cond_lib.resolve_schedule(condition, severity)
        name = f"fog_{self.fog:g}" if condition is None else condition
        return ((0, cond_lib.resolve(name, severity)),)

    def active_condition(self, step: int | None = None) -> cond_lib.Condition:
        """The condition in force at ``step`` (default: the current step)."""
        step = self.steps if step is None else step
        active = self._schedule[0][1]
        for start, c in self._schedule:
            if start <= step:
                active = c
        return active

    def _effective_fog(self, c: cond_lib.Condition) -> float:
        return c.fog if c.corruption is None else self.fog

    def _condition_label(self, c: cond_lib.Condition) -> str:
        fog = self._effective_fog(c)
        return f"{c.name}@fog_{fog:g}" if c.corruption is not None and fog > 0 else c.name

    # ------------------------------------------------------------------ subclass hooks
    def _build_scene(self, builder: SceneBuilder, rng: np.random.Generator) -> str:
        """Fill ``builder`` with the scene; return the XML of extra bodies (the ego)."""
        raise NotImplementedError

    def _reset_task(self, rng: np.random.Generator) -> None:
        """Place the ego and moving actors; called after the scene is compiled."""
        raise NotImplementedError

    def _control(self, action: np.ndarray) -> None:
        """Turn the action into ego velocities and actor motion for the next control step."""
        raise NotImplementedError

    def _task_step(self, collided: bool) -> tuple[dict[str, float], bool, dict[str, Any]]:
        """Reward terms, termination and task info after a control step."""
        raise NotImplementedError

    def _state(self) -> np.ndarray:
        """The privileged-free state vector (``state_names``)."""
        raise NotImplementedError

    def autopilot(self) -> np.ndarray:
        """Scripted expert action from privileged simulator state."""
        raise NotImplementedError

    # ------------------------------------------------------------------ planar ego helpers
    @staticmethod
    def planar_ego_xml(geoms: str, pos: tuple[float, float, float], cameras: str) -> str:
        """XML for an ego body with x/y slide and yaw hinge joints carrying ``geoms`` and ``cameras``."""
        return (
            f'<body name="ego" pos="{pos[0]} {pos[1]} {pos[2]}">'
            '<joint name="ego_x" type="slide" axis="1 0 0" damping="0"/>'
            '<joint name="ego_y" type="slide" axis="0 1 0" damping="0"/>'
            '<joint name="ego_yaw" type="hinge" axis="0 0 1" damping="0"/>'
            f"{geoms}{cameras}</body>"
        )

    def ego_pose(self) -> tuple[float, float, float]:
        """Ego (x, y, yaw) in the world frame."""
        q = self.data.qpos
        return float(q[0]), float(q[1]), float(q[2])

    def _set_ego_velocity(self, speed: float, yaw_rate: float) -> None:
        yaw = self.data.qpos[2]
        self.data.qvel[0] = speed * np.cos(yaw)
        self.data.qvel[1] = speed * np.sin(yaw)
        self.data.qvel[2] = yaw_rate

    def _ego_collided(self) -> bool:
        """True if MuJoCo reports a contact between the ego and any solid scenery or actor."""
        n = self.data.ncon
        if n == 0:
            return False
        g = self.data.contact.geom[:n]
        return bool(np.isin(g, self._ego_geoms).any())

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        unknown = set(options) - {"condition", "schedule", "severity", "fog"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; valid: condition, schedule, severity, fog")
        if "fog" in options:
            if not 0 <= float(options["fog"]) <= 100:
                raise ValueError(f"fog must be within 0..100, got {options['fog']!r}")
            self.fog = float(options["fog"])
        if {"condition", "schedule", "severity", "fog"} & set(options):
            cond, sched, sev = options.get("condition"), options.get("schedule"), options.get("severity")
            if cond is not None or sched is not None:
                self._follows_fog = False
                self._schedule = self._make_schedule(cond, sev, sched)
            elif self._follows_fog:
                self._schedule = self._make_schedule(None, sev, None)
            elif sev is not None:
                self._schedule = tuple((t, c.with_severity(sev)) for t, c in self._schedule)
        rng = self.np_random
        builder = SceneBuilder(self.class_names, self.width, self.height)
        extra = self._build_scene(builder, rng)
        self.model, self.geom_class = builder.compile(
            extra, self.sky, self.physics_dt, self.scene_extent,
            render_size=self.render_size if self.render_mode else 0,
        )
        self.data = mujoco.MjData(self.model)
        self._bound_model = None  # the renderers must bind the new model
        self._ego_geoms = np.flatnonzero(self.model.geom_contype == EGO_CONTYPE)
        self._cam_ids = (self.model.camera("ego_cam").id, self.model.camera("chase_cam").id)
        self._noise_rng = np.random.default_rng(rng.integers(2**63))
        self.steps = 0
        self._reset_task(rng)
        mujoco.mj_forward(self.model, self.data)
        obs, seg = self._observe()
        return obs, self._info(seg)

    def step(self, action):
        if self.data is None:
            raise RuntimeError("call reset() before step()")
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        if action.shape != (2,) or not np.all(np.isfinite(action)):
            raise ValueError(f"action must be 2 finite numbers, got {action!r}")
        action = np.clip(action, -1.0, 1.0)
        self._control(action)
        for _ in range(self.frame_skip):
            mujoco.mj_step(self.model, self.data)
        self.steps += 1
        collided = self._ego_collided()
        terms, terminated, task_info = self._task_step(collided)
        reward = float(sum(terms.values()))
        obs, seg = self._observe()
        info = self._info(seg)
        info.update(task_info)
        info.update({f"reward_{k}": float(v) for k, v in terms.items()})
        return obs, reward, bool(terminated), False, info

    def _info(self, seg: np.ndarray) -> dict[str, Any]:
        c = self.active_condition()
        return {"segmentation": seg, "condition": self._condition_label(c), "fog": self._effective_fog(c)}

    def _bind_renderer(self) -> SensorRenderer:
        if self._renderer is None:
            self._renderer = SensorRenderer(self.width, self.height)
            self._bound_model = None
        if self._bound_model is None:
            self._renderer.set_model(self.model)
            if self._chase is not None:
                self._chase.set_model(self.model)
            self._bound_model = True
        return self._renderer

    def _observe(self) -> tuple[dict[str, np.ndarray], np.ndarray]:
        c = self.active_condition()
        if self.render_rgbd:
            rgb, depth, seg = self.render_sensors(self._effective_fog(c))
            rgb, depth = cond_lib.corrupt(c, rgb, depth, self._noise_rng, self.max_depth)
        else:  # segmentation-only mode for ground-truth (oracle) policies: one render pass
            r = self._bind_renderer()
            seg = r.segmentation(self.data, self._ego_cam, self.geom_class, self.background_class, update=True)
            rgb = np.zeros((self.height, self.width, 3), np.uint8)
            depth = np.zeros((self.height, self.width, 1), np.float32)
        obs = {"rgb": rgb, "depth": depth, "state": self._state().astype(np.float32)}
        if self.observe_segmentation:
            obs["segmentation"] = seg
        return obs, seg

    def render_sensors(self, fog: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Clean (uncorrupted) RGB, depth (H, W, 1) and segmentation of the current state at in-sim ``fog``.

        Lets datasets render one simulator state under several fog levels.
        """
        r = self._bind_renderer()
        rgb, depth = r.rgb_depth(self.data, self._ego_cam, fog_visibility(fog, self.fog_range) if fog > 0 else None)
        seg = r.segmentation(self.data, self._ego_cam, self.geom_class, self.background_class)
        return rgb, np.clip(depth, 0.0, self.max_depth)[..., None].astype(np.float32), seg

    @property
    def _ego_cam(self) -> int:
        return self._cam_ids[0]

    @property
    def _chase_cam(self) -> int:
        return self._cam_ids[1]

    def render(self):
        """Chase-camera RGB view (``render_size`` square) with the ego in frame, fog included."""
        if self.render_mode != "rgb_array" or self.data is None:
            return None
        self._bind_renderer()
        if self._chase is None:
            self._chase = SensorRenderer(self.render_size, self.render_size)
            self._chase.set_model(self.model)
        fog = self._effective_fog(self.active_condition())
        return self._chase.rgb(self.data, self._chase_cam, fog_visibility(fog, self.fog_range) if fog > 0 else None)

    def close(self) -> None:
        for r in (self._renderer, self._chase):
            if r is not None:
                r.close()
        self._renderer = self._chase = None
        self._bound_model = None

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_renderer"] = state["_chase"] = None
        state["_bound_model"] = None
        return state
