"""The one base environment: simulation, seeding, camera rendering, segmentation and degradation.

Subclasses (``DriveEnv``, ``NavigateEnv``) supply the procedurally generated scene, the ego's
motion model, the reward terms, termination, the state vector and a privileged autopilot.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from uno_gym import conditions as cond_lib

from .render import SensorRenderer
from .scene import EGO_CONTYPE, SceneBuilder

FRAME_SIDE = (16, 1024)
"""Valid camera frame width/height in pixels, inclusive."""
RENDER_SIDE = (16, 2048)
"""Valid chase-camera (``render_size``) width/height in pixels, inclusive."""
MAX_DEPTH_LIMIT = 1e6
"""Largest ``max_depth`` (metres) accepted: finite and well inside float32."""
RESET_OPTIONS = ("condition", "schedule", "severity", "fog")
"""Keys ``reset(options=...)`` accepts."""


def _is_int(v: object) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def _check_int_in(name: str, v: object, lo: int, hi: int) -> int:
    if not _is_int(v) or not lo <= v <= hi:
        raise ValueError(f"{name} must be an integer in {lo}..{hi}, got {v!r}")
    return int(v)


def _check_bool(name: str, v: object) -> bool:
    if not isinstance(v, (bool, np.bool_)):
        raise ValueError(f"{name} must be True or False, got {v!r}")
    return bool(v)


def _check_max_depth(v: object) -> float:
    if (isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating))
            or not np.isfinite(v) or not 0 < v <= MAX_DEPTH_LIMIT):
        raise ValueError(f"max_depth must be a finite number of metres in (0, {MAX_DEPTH_LIMIT:g}], got {v!r}")
    return float(v)


def _check_render_size(v: object) -> tuple[int, int]:
    lo, hi = RENDER_SIDE
    if _is_int(v) and lo <= v <= hi:
        return int(v), int(v)
    if isinstance(v, (tuple, list, np.ndarray)) and len(v) == 2 and all(_is_int(x) and lo <= x <= hi for x in v):
        return int(v[0]), int(v[1])
    raise ValueError(f"render_size must be an integer or a (width, height) pair of integers in {lo}..{hi}, got {v!r}")


def _check_seed(seed: object) -> int | None:
    if seed is None:
        return None
    if not _is_int(seed) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer or None, got {seed!r}")
    return int(seed)


def _check_action(action: object) -> np.ndarray:
    """The action as float64 (2,), clipped to [-1, 1]; ValueError for another shape, non-numbers, NaN or inf."""
    try:
        raw = np.asarray(action)
    except (TypeError, ValueError):
        raw = np.asarray(None)
    if raw.dtype.kind not in "iuf":
        raise ValueError(f"action must be 2 finite real numbers in [-1, 1] (shape (2,)), got {action!r}")
    a = raw.astype(np.float64)
    if a.shape != (2,):
        raise ValueError(f"action must have shape (2,) (values in [-1, 1]), got shape {a.shape}: {action!r}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action must be finite (no NaN or inf; values in [-1, 1]), got {action!r}")
    return np.clip(a, -1.0, 1.0)


def fog_visibility(fog: float, clear_range: float) -> float:
    """Distance (m) at which in-simulation fog fully hides the scene, for fog level 0..100.

    Fog 50 sees about a quarter of ``clear_range`` and fog 100 about 6%: dense, but not a whiteout.
    """
    return float(clear_range * 0.06 ** (fog / 100.0))


class UnoMujocoEnv(gym.Env):
    """RGB-D + ground-truth segmentation from an egocentric camera in a MuJoCo scene, with weather
    (in-sim fog) and sensor degradations (``uno_gym.degrade``) that can change mid-episode.

    Arguments: ``width``/``height`` of the camera (integers 16..1024, default 64); ``fog`` 0..100
    (in-simulation, any real number); ``condition`` a condition or schedule name (``uno_gym.conditions``);
    ``severity`` 1..5 (default 3); ``schedule`` (step, condition) pairs or a schedule name; ``max_depth``
    metres (finite, positive; depth is clipped); ``observe_segmentation`` also puts the ground truth in the
    observation; ``render_mode="rgb_array"`` with ``render_size`` (an integer or a (width, height) pair,
    16..2048) gives a chase-camera view; ``render_rgbd=False`` renders segmentation only (rgb/depth are
    zeros: for policies trained on ground-truth maps); ``render_segmentation=False`` skips the ground-truth
    pass (``info["segmentation"]`` is then all background: for perception that never reads it).
    ``reset(options=...)`` accepts ``condition``,
    ``schedule``, ``severity`` and ``fog`` to change them from the next episode on.

    Fog rule: a pure fog condition (``fog_N``) sets its own fog level; ``fog`` is the level under every
    other condition (corruptions) and, with neither condition nor schedule, is itself the condition.
    A ``fog`` that no step of the episode would use (all its conditions are ``fog_N``) raises ValueError.
    Actions are (2,) finite numbers; values outside [-1, 1] are clipped, NaN/inf raise ValueError.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}
    class_names: tuple[str, ...] = ()
    class_colors: np.ndarray = np.zeros((0, 3), np.uint8)
    background_class: int = 0
    state_names: tuple[str, ...] = ()
    state_low: tuple[float, ...] = ()
    state_high: tuple[float, ...] = ()
    uses_perceived_state: bool = False
    """True where ``perceived_state(semantic)`` gives the policy's state (a map built from perception);
    ``PerceptionObservation`` then calls it every frame, and the state space is ``perceived_state_low/high``."""
    perceived_state_low: tuple[float, ...] = ()
    perceived_state_high: tuple[float, ...] = ()
    control_dt: float = 0.1
    physics_dt: float = 0.02
    scene_extent: float = 10.0
    fog_range: float = 150.0
    sky: tuple = ((0.55, 0.7, 0.9), (0.85, 0.9, 0.95))

    def __init__(
        self,
        width: int = 64,
        height: int = 64,
        fog: float | None = None,
        condition: str | cond_lib.Condition | None = None,
        severity: int | None = None,
        schedule: Any = None,
        max_depth: float = 50.0,
        observe_segmentation: bool = False,
        render_mode: str | None = None,
        render_size: int | tuple[int, int] = 256,
        render_rgbd: bool = True,
        render_segmentation: bool = True,
    ) -> None:
        self.width = _check_int_in("width", width, *FRAME_SIDE)
        self.height = _check_int_in("height", height, *FRAME_SIDE)
        fog_given = fog is not None
        self.fog = 0.0 if fog is None else cond_lib.check_fog(fog)
        if severity is not None:
            cond_lib.check_severity(severity)
        self.max_depth = _check_max_depth(max_depth)
        self.observe_segmentation = _check_bool("observe_segmentation", observe_segmentation)
        self.render_rgbd = _check_bool("render_rgbd", render_rgbd)
        self.render_segmentation = _check_bool("render_segmentation", render_segmentation)
        if not self.render_segmentation and (self.observe_segmentation or not self.render_rgbd):
            raise ValueError("render_segmentation=False needs render_rgbd=True and observe_segmentation=False "
                             "(otherwise nothing the observation holds would be rendered)")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.render_mode = render_mode
        self.render_width, self.render_height = _check_render_size(render_size)
        self.render_size = (self.render_width, self.render_height)
        if condition is not None and schedule is not None:
            raise ValueError("give either condition or schedule, not both")
        self._follows_fog = condition is None and schedule is None
        self._schedule = self._make_schedule(condition, severity, schedule)
        self._check_fog_used(fog_given)
        self.metadata = {**self.metadata, "render_fps": int(round(1.0 / self.control_dt))}
        self.frame_skip = max(1, int(round(self.control_dt / self.physics_dt)))

        h, w = self.height, self.width
        if len(self.state_low) != len(self.state_names) or len(self.state_high) != len(self.state_names):
            raise TypeError(f"{type(self).__name__}: state_low/state_high must have one entry per state name")
        self._state_low = np.asarray(self.state_low, np.float32)
        self._state_high = np.asarray(self.state_high, np.float32)
        obs = {
            "rgb": spaces.Box(0, 255, (h, w, 3), np.uint8),
            "depth": spaces.Box(0.0, self.max_depth, (h, w, 1), np.float32),
            "state": spaces.Box(self._state_low, self._state_high, (len(self.state_names),), np.float32),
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
        self._region_seed = 0
        self._masks: dict[str, dict[str, np.ndarray]] = {}
        self.steps = 0

    # ------------------------------------------------------------------ conditions
    def _make_schedule(self, condition, severity, schedule, fog: float | None = None,
                       ) -> tuple[tuple[int, cond_lib.Condition], ...]:
        if schedule is not None:
            return cond_lib.resolve_schedule(schedule, severity)
        if condition is None:  # follow the fog level: the pure fog condition at that level
            c = cond_lib.fog_condition(self.fog if fog is None else fog)
            return ((0, c if severity is None else c.with_severity(severity)),)
        return cond_lib.stages(condition, severity)

    def _check_fog_used(self, fog_given: bool, follows_fog: bool | None = None,
                        schedule: tuple[tuple[int, cond_lib.Condition], ...] | None = None) -> None:
        """The one fog rule: a pure fog condition (``fog_N``) sets its own fog, so an explicit ``fog`` that no
        step of the episode would use (every condition in force is a ``fog_N``) is refused, not ignored."""
        follows_fog = self._follows_fog if follows_fog is None else follows_fog
        schedule = self._schedule if schedule is None else schedule
        if fog_given and not follows_fog and all(c.corruption is None for _, c in schedule):
            names = [c.name for _, c in schedule]
            raise ValueError(
                f"fog would be ignored: the condition(s) {names} set their own fog level. Give the fog level as "
                "the condition (e.g. condition='fog_30'), or combine fog with a corruption condition "
                "(e.g. condition='snow', fog=30)"
            )

    def active_condition(self, step: int | None = None) -> cond_lib.Condition:
        """The condition in force at ``step`` (default: the current step)."""
        if step is not None and (not _is_int(step) or step < 0):
            raise ValueError(f"step must be a non-negative integer or None, got {step!r}")
        step = self.steps if step is None else int(step)
        active = self._schedule[0][1]
        for start, c in self._schedule:
            if start <= step:
                active = c
        return active

    def _effective_fog(self, c: cond_lib.Condition) -> float:
        return cond_lib.effective_fog(c, self.fog)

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
        """Start an episode (new procedural scene). ``options`` may change ``condition`` or ``schedule`` (not
        both), ``severity`` and ``fog`` from this episode on; a ``None`` value leaves that setting unchanged."""
        seed = _check_seed(seed)
        self._apply_reset_options(options)
        super().reset(seed=seed)
        rng = self.np_random
        builder = SceneBuilder(self.class_names, self.width, self.height)
        extra = self._build_scene(builder, rng)
        self.model, self.geom_class = builder.compile(
            extra, self.sky, self.physics_dt, self.scene_extent,
            render_size=self.render_size if self.render_mode else (0, 0),
        )
        self.data = mujoco.MjData(self.model)
        self._bound_model = None  # the renderers must bind the new model
        self._ego_geoms = np.flatnonzero(self.model.geom_contype == EGO_CONTYPE)
        self._cam_ids = (self.model.camera("ego_cam").id, self.model.camera("chase_cam").id)
        noise_seed = rng.integers(2**63)
        self._noise_rng = np.random.default_rng(noise_seed)
        self._region_seed = int(noise_seed)  # where a composite's regions fall this episode (no draw of its own)
        self._masks = {}
        self.steps = 0
        self._reset_task(rng)
        mujoco.mj_forward(self.model, self.data)
        obs, seg = self._observe()
        return obs, self._info(seg)

    def _apply_reset_options(self, options: Mapping[str, Any] | None) -> None:
        """Validate every reset option first, then change the settings (a refused reset changes nothing)."""
        if options is None:
            return
        if not isinstance(options, Mapping):
            raise ValueError(f"options must be a dict (keys {list(RESET_OPTIONS)}) or None, got {type(options).__name__}")
        unknown = [k for k in options if k not in RESET_OPTIONS]
        if unknown:
            raise ValueError(f"unknown reset options {unknown}; valid: {', '.join(RESET_OPTIONS)}")
        opts = {k: v for k, v in options.items() if v is not None}
        if not opts:
            return
        cond, sched, sev = opts.get("condition"), opts.get("schedule"), opts.get("severity")
        if cond is not None and sched is not None:
            raise ValueError("reset options: give either condition or schedule, not both")
        if sev is not None:
            cond_lib.check_severity(sev)
        fog = cond_lib.check_fog(opts["fog"]) if "fog" in opts else self.fog
        follows_fog = self._follows_fog
        if cond is not None or sched is not None:
            follows_fog = False
            schedule = self._make_schedule(cond, sev, sched, fog)
        elif follows_fog:
            schedule = self._make_schedule(None, sev, None, fog)
        elif sev is not None:
            schedule = tuple((t, c.with_severity(sev)) for t, c in self._schedule)
        else:
            schedule = self._schedule
        self._check_fog_used("fog" in opts, follows_fog, schedule)
        self.fog, self._follows_fog, self._schedule = fog, follows_fog, schedule

    def step(self, action):
        """Advance one control step; ``action`` (2,) finite, values outside [-1, 1] are clipped."""
        if self.data is None:
            raise RuntimeError("call reset() before step()")
        action = _check_action(action)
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
        return {"segmentation": seg, "condition": self._condition_label(c), "fog": self._effective_fog(c),
                "degraded": self.degraded_masks(c)}

    def degraded_masks(self, c: cond_lib.Condition | None = None) -> dict[str, np.ndarray]:
        """Per modality, a bool (H, W) mask of the pixels the condition in force degrades this episode
        (``info["degraded"]``, fresh arrays each call; privileged: for reference front-ends, never for the method under
        test)."""
        c = self.active_condition() if c is None else c
        key = f"{c.name}|{c.corruption}|{c.severity}|{self._effective_fog(c):g}"
        if key not in self._masks:
            self._masks[key] = cond_lib.degraded_masks(c, self.height, self.width, self._region_seed, self.fog)
        return {m: a.copy() for m, a in self._masks[key].items()}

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
            if self.render_segmentation:
                rgb, depth, seg = self.render_sensors(self._effective_fog(c))
            else:  # for perception that never reads the ground truth: skip its render pass
                rgb, depth = self._render_rgbd(self._effective_fog(c))
                seg = np.full((self.height, self.width), self.background_class, np.int64)
            rgb, depth = cond_lib.corrupt(c, rgb, depth, self._noise_rng, self.max_depth, self._region_seed)
        else:  # segmentation-only mode for ground-truth (oracle) policies: one render pass
            r = self._bind_renderer()
            seg = r.segmentation(self.data, self._ego_cam, self.geom_class, self.background_class, update=True)
            rgb = np.zeros((self.height, self.width, 3), np.uint8)
            depth = np.zeros((self.height, self.width, 1), np.float32)
        state = np.clip(self._state().astype(np.float32), self._state_low, self._state_high)
        obs = {"rgb": rgb, "depth": depth, "state": state}
        if self.observe_segmentation:
            obs["segmentation"] = seg
        return obs, seg

    def render_sensors(self, fog: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Clean (uncorrupted) RGB, depth (H, W, 1) and segmentation of the current state at in-sim ``fog``.

        Lets datasets render one simulator state under several fog levels.
        """
        if self.data is None:
            raise RuntimeError("call reset() before render_sensors()")
        rgb, depth = self._render_rgbd(cond_lib.check_fog(fog))
        seg = self._bind_renderer().segmentation(self.data, self._ego_cam, self.geom_class, self.background_class)
        return rgb, depth, seg

    def _render_rgbd(self, fog: float) -> tuple[np.ndarray, np.ndarray]:
        """Clean RGB and depth (H, W, 1), clipped to ``max_depth``, at in-sim ``fog`` (one GL pass)."""
        r = self._bind_renderer()
        rgb, depth = r.rgb_depth(self.data, self._ego_cam, fog_visibility(fog, self.fog_range) if fog > 0 else None)
        return rgb, np.clip(depth, 0.0, self.max_depth)[..., None].astype(np.float32)

    @property
    def _ego_cam(self) -> int:
        return self._cam_ids[0]

    @property
    def _chase_cam(self) -> int:
        return self._cam_ids[1]

    def render(self):
        """Chase-camera RGB view (``render_size``: (height, width, 3) uint8) with the ego in frame, fog included."""
        if self.render_mode != "rgb_array" or self.data is None:
            return None
        self._bind_renderer()
        if self._chase is None:
            self._chase = SensorRenderer(self.render_width, self.render_height)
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
