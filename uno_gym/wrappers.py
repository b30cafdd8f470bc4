"""Perception in the loop: wrappers that turn RGB-D observations into class-probability maps for a policy.

``PerceptionObservation`` (one environment) and ``VectorPerceptionObservation`` (a Gymnasium vector env,
one batched ``predict`` per step) replace ``rgb``/``depth`` by ``semantic`` — float32 (C, h, w) class
probabilities, area-averaged down to ``size`` so they still sum to one — keep ``state``, and report the
front-end's per-expert deviation ratios in ``info["deviation"]``. ``front_end="oracle"`` reads the ground
truth (``info["segmentation"]``); with it RGB-D is not needed, so an environment that offers
``render_rgbd=False`` can skip rendering it.

A learned front-end only fits frames like those it was trained on: its class count, ``max_depth`` (the
metres it maps to 1) and frame size must equal the environment's, or the wrapper raises ``ValueError`` with the
messages of ``uno_gym.check_front_end`` (no silent renormalisation or resizing: either would feed the networks
inputs they never saw).
``device`` picks the torch device a named front-end runs on (default ``"cpu"``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv, VectorWrapper
from gymnasium.vector.utils import batch_space

from uno_gym import catalog
from uno_gym.contract import check_fit
from uno_gym.perception.frontend import ORACLE, FrontEnd, OracleFrontEnd, check_device

__all__ = [
    "PerceptionObservation", "VectorPerceptionObservation", "area_downsample", "check_front_end_fits",
    "check_front_end_name", "env_family", "resolve_front_end",
]


# ---------------------------------------------------------------------- front-end resolution
def check_front_end_name(name: str) -> str:
    """Return ``name`` if it is a known front-end, else raise ``ValueError`` listing the valid ones (cheap, no loading)."""
    catalog.front_end(name)  # ValueError naming the valid ones (built-ins and registered plugins)
    return name


def _family(spec_id: str | None, class_name: str, class_names: tuple[str, ...]) -> str:
    for text in (spec_id.split("/")[-1] if spec_id else "", class_name):
        for family in catalog.FAMILIES:
            if text.startswith(family):
                return family
    import gymnasium as gym

    for e in catalog.ENVS:
        cls = gym.envs.registration.load_env_creator(e.entry_point)
        if tuple(class_names) == tuple(cls.class_names):
            return e.family
    raise ValueError(f"cannot tell which front-ends fit {class_name}: expected one of {list(catalog.FAMILIES)}")


def env_family(env: gym.Env) -> str:
    """``"Drive"`` or ``"Navigate"``: which environment's shipped front-ends fit ``env`` (from its spec id or class)."""
    base = env.unwrapped
    spec = getattr(base, "spec", None)
    return _family(spec.id if spec is not None else None, type(base).__name__, tuple(base.class_names))


def check_front_end_fits(front_end: Any, max_depth: float | None, frame: tuple[int, int] | None) -> None:
    """ValueError unless ``front_end``'s training ``max_depth`` and ``frame_size`` (where it has them) equal the env's
    (``uno_gym.contract.check_fit``: the messages of ``check_front_end``)."""
    check_fit(front_end, max_depth=max_depth, frame=frame)


def resolve_front_end(front_end: str | FrontEnd, num_classes: int, family: Callable[[], str],
                      device: Any = "cpu", max_depth: float | None = None,
                      frame: tuple[int, int] | None = None) -> Any:
    """A front-end object: the oracle, a shipped one loaded by name for ``family()`` on ``device``, or ``front_end``.

    The class count, and where known ``max_depth``/``frame`` (h, w), must match the front-end's (ValueError).
    """
    if isinstance(front_end, str):
        check_front_end_name(front_end)
        if front_end == ORACLE:
            return OracleFrontEnd(num_classes)
        from uno_gym.perception import load_front_end  # lazy: loading weights is heavy and optional

        front_end = load_front_end(front_end, env=family(), device=device)
    if not (_uses_segmentation(front_end) or callable(getattr(front_end, "predict", None))):
        raise ValueError(f"front_end must be one of {', '.join(catalog.front_ends())} or an object with "
                         "predict(rgb, depth), "
                         f"got {type(front_end).__name__}")
    seg = _uses_segmentation(front_end)  # the ground truth has no depth input and no trained frame size
    check_fit(front_end, num_classes=num_classes, max_depth=None if seg else max_depth, frame=None if seg else frame)
    return front_end


def _space_max_depth(space: spaces.Space) -> float | None:
    """The depth box's (uniform, finite) upper bound: the environment's max_depth when it has no attribute."""
    depth = space.spaces.get("depth") if isinstance(space, spaces.Dict) else None
    if isinstance(depth, spaces.Box):
        high = np.unique(np.asarray(depth.high, np.float64))
        if high.size == 1 and np.isfinite(high[0]):
            return float(high[0])
    return None


def _uses_segmentation(front_end: Any) -> bool:
    return bool(getattr(front_end, "uses_segmentation", False)) and callable(
        getattr(front_end, "predict_segmentation", None))


# ---------------------------------------------------------------------- resizing
def _window_bounds(n_in: int, n_out: int) -> tuple[np.ndarray, np.ndarray]:
    """Start/end indices of adaptive-average-pooling windows (the same windows as torch's)."""
    i = np.arange(n_out)
    return (i * n_in) // n_out, -((-(i + 1) * n_in) // n_out)


def area_downsample(probs: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Area-average (B, C, H, W) maps to (B, C, h, w), like ``adaptive_avg_pool2d``: each output is the mean of a
    window of inputs, so per-pixel distributions stay distributions."""
    b, c, hh, ww = probs.shape
    h, w = size
    if (h, w) == (hh, ww):
        return probs
    if hh % h == 0 and ww % w == 0:
        return probs.reshape(b, c, h, hh // h, w, ww // w).mean(axis=(3, 5), dtype=np.float64).astype(np.float32)
    integral = np.zeros((b, c, hh + 1, ww + 1), np.float64)
    integral[:, :, 1:, 1:] = probs.astype(np.float64).cumsum(2).cumsum(3)
    y0, y1 = _window_bounds(hh, h)
    x0, x1 = _window_bounds(ww, w)
    total = (integral[:, :, y1][:, :, :, x1] - integral[:, :, y0][:, :, :, x1]
             - integral[:, :, y1][:, :, :, x0] + integral[:, :, y0][:, :, :, x0])
    area = (y1 - y0)[:, None] * (x1 - x0)[None, :]
    return (total / area).astype(np.float32)


def _resolve_size(size: tuple[int, int] | None, frame: tuple[int, int]) -> tuple[int, int]:
    if size is None:
        return frame
    parts = [size, size] if np.isscalar(size) else list(size) if isinstance(size, (tuple, list, np.ndarray)) else None
    if (parts is None or len(parts) != 2
            or not all(isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_)) for v in parts)):
        raise ValueError(f"size must be None, an int or an (h, w) pair of ints within 1..{frame[0]} x 1..{frame[1]} "
                         f"(the frame), got {size!r}")
    h, w = int(parts[0]), int(parts[1])
    if not (1 <= h <= frame[0] and 1 <= w <= frame[1]):
        raise ValueError(f"size must lie within 1..{frame[0]} x 1..{frame[1]} (the frame), got {size!r}")
    return h, w


class _Perceiver:
    """The shared core: frames (batched) -> (semantic (B,C,h,w), deltas name->(B,))."""

    def __init__(self, front_end: Any, size: tuple[int, int]) -> None:
        self.front_end = front_end
        self.size = size
        self.uses_segmentation = _uses_segmentation(front_end)
        self.reads_degraded = bool(getattr(front_end, "reads_degraded", False))
        """The front-end declares it reads ``info["degraded"]`` (a privileged reference): it gets the masks."""

    def __call__(self, obs: dict[str, np.ndarray], seg: np.ndarray | None,
                 degraded: dict[str, np.ndarray] | None = None) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        if self.uses_segmentation:
            if seg is None:
                raise KeyError("the oracle front-end needs info['segmentation'] from the environment")
            probs, deltas = self.front_end.predict_segmentation(np.asarray(seg))
        elif self.reads_degraded:
            if degraded is None:
                raise KeyError(f"front-end {getattr(self.front_end, 'name', '?')!r} reads info['degraded'] (the "
                               "degradation masks per modality) from the environment")
            probs, deltas = self.front_end.predict(obs["rgb"], obs["depth"], degraded=degraded)
        else:
            probs, deltas = self.front_end.predict(obs["rgb"], obs["depth"])
        probs = np.asarray(probs, np.float32)
        if probs.ndim != 4:
            raise ValueError(f"front-end must return (B,C,H,W) probabilities, got shape {probs.shape}")
        semantic = np.clip(area_downsample(probs, self.size), 0.0, 1.0)
        deltas = {str(k): np.asarray(v, np.float64).reshape(-1) for k, v in (deltas or {}).items()}
        return semantic, deltas


# ---------------------------------------------------------------------- single environment
class PerceptionObservation(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Replace ``rgb``/``depth`` by ``semantic`` (C, h, w) class probabilities from a perception front-end.

    ``front_end``: ``"oracle"`` (ground-truth one-hot), a shipped front-end name (loaded with
    ``uno_gym.perception.load_front_end`` for this environment), or any object with ``predict(rgb, depth)``.
    ``size``: (h, w) of the semantic map (area-averaged from the frame), ``None`` for the frame's own size.
    ``device``: torch device a named front-end runs on ("cpu", "cuda", ...). ``info["deviation"]`` gets the
    deviation ratio per expert (empty for front-ends without). A learned front-end whose training
    ``max_depth`` or frame size differs from the environment's is refused with ``ValueError``.
    """

    def __init__(self, env: gym.Env, front_end: str | FrontEnd = ORACLE, size: tuple[int, int] | None = (32, 32),
                 device: Any = "cpu") -> None:
        if isinstance(front_end, str):
            check_front_end_name(front_end)  # before any heavy work
        check_device(device)
        if not isinstance(env, gym.Env):
            raise ValueError(f"PerceptionObservation wraps a gymnasium.Env, got {type(env).__name__}")
        gym.utils.RecordConstructorArgs.__init__(self, front_end=front_end, size=size, device=device)
        gym.ObservationWrapper.__init__(self, env)
        space = env.observation_space
        if not isinstance(space, spaces.Dict) or "state" not in space.spaces or "rgb" not in space.spaces:
            raise ValueError("PerceptionObservation needs a Dict observation space with rgb, depth and state")
        frame = space["rgb"].shape[:2]
        c = len(env.unwrapped.class_names)
        max_depth = getattr(env.unwrapped, "max_depth", None)
        self.front_end = resolve_front_end(front_end, c, lambda: env_family(env), device=device,
                                           max_depth=max_depth if max_depth is not None else _space_max_depth(space),
                                           frame=tuple(frame))
        self.size = _resolve_size(size, frame)
        self._perceive = _Perceiver(self.front_end, self.size)
        base = env.unwrapped
        self._perceived_state = base.perceived_state if getattr(base, "uses_perceived_state", False) else None
        state_space = (spaces.Box(np.array(base.perceived_state_low, np.float32),
                                  np.array(base.perceived_state_high, np.float32), dtype=np.float32)
                       if self._perceived_state is not None else space["state"])
        self.observation_space = spaces.Dict({
            "semantic": spaces.Box(0.0, 1.0, (c, *self.size), np.float32),
            "state": state_space,
        })

    def _transform(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> dict[str, np.ndarray]:
        batch = {k: obs[k][None] for k in ("rgb", "depth") if k in obs}
        seg = info.get("segmentation")
        semantic, deltas = self._perceive(batch, None if seg is None else np.asarray(seg)[None],
                                          _batched_masks(info.get("degraded"), None))
        info["deviation"] = {k: float(v[0]) for k, v in deltas.items()}
        state = obs["state"] if self._perceived_state is None else self._perceived_state(semantic[0])
        return {"semantic": semantic[0], "state": state}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        return self._transform(obs, info), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._transform(obs, info), reward, terminated, truncated, info

    def observation(self, observation: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Transform one raw observation (the oracle needs it to carry ``segmentation``: ``observe_segmentation=True``)."""
        return self._transform(observation, {"segmentation": observation["segmentation"]} if "segmentation" in observation
                               else {})


# ---------------------------------------------------------------------- vector environments
class VectorPerceptionObservation(VectorWrapper):
    """``PerceptionObservation`` for a Gymnasium vector env: one batched ``predict`` over all sub-environments.

    Works in every autoreset mode: the frame and ``infos["segmentation"]`` of a step always come from the same
    call, so NEXT_STEP/DISABLED need nothing special; in SAME_STEP mode the terminal observations in
    ``infos["final_obs"]`` are transformed too (with ``infos["final_info"]["segmentation"]``), and their
    deviation ratios go to ``infos["final_info"]["deviation"]``.
    ``infos["deviation"]`` maps expert name -> float array (num_envs,) with the usual ``_name`` masks.
    With ``AsyncVectorEnv``, pass ``context="forkserver"`` (or ``"spawn"``) once this process has rendered:
    forked workers inherit the EGL context and hang.
    """

    def __init__(self, env: VectorEnv, front_end: str | FrontEnd = ORACLE,
                 size: tuple[int, int] | None = (32, 32), device: Any = "cpu") -> None:
        if isinstance(front_end, str):
            check_front_end_name(front_end)
        check_device(device)
        if not isinstance(env, VectorEnv):
            raise ValueError(f"VectorPerceptionObservation wraps a gymnasium.vector.VectorEnv, got {type(env).__name__}")
        super().__init__(env)
        single = env.single_observation_space
        if not isinstance(single, spaces.Dict) or "state" not in single.spaces or "rgb" not in single.spaces:
            raise ValueError("VectorPerceptionObservation needs a Dict observation space with rgb, depth and state")
        class_names = tuple(env.get_attr("class_names")[0])
        if env.get_attr("uses_perceived_state")[0]:
            raise ValueError("this environment builds its policy state from each sub-environment's own map "
                             "(perceived_state): wrap every environment in PerceptionObservation before "
                             "vectorising instead")
        spec = env.get_attr("spec")[0]
        max_depth = _space_max_depth(single)  # the depth box's bound (asking async workers for a missing attribute
        if max_depth is None:                  # would kill them), else the attribute
            try:
                max_depth = env.get_attr("max_depth")[0]
            except AttributeError:
                max_depth = None
        family = lambda: _family(spec.id if spec is not None else None, "", class_names)  # noqa: E731
        self.front_end = resolve_front_end(front_end, len(class_names), family, device=device, max_depth=max_depth,
                                           frame=tuple(single["rgb"].shape[:2]))
        self.size = _resolve_size(size, single["rgb"].shape[:2])
        self._perceive = _Perceiver(self.front_end, self.size)
        self.single_observation_space = spaces.Dict({
            "semantic": spaces.Box(0.0, 1.0, (len(class_names), *self.size), np.float32),
            "state": single["state"],
        })
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        mode = env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
        self.autoreset_mode = AutoresetMode(mode) if isinstance(mode, str) else mode

    def _segmentation(self, infos: dict[str, Any], n: int) -> np.ndarray | None:
        if not self._perceive.uses_segmentation:
            return None
        if "segmentation" not in infos or not np.all(infos.get("_segmentation", True)):
            raise KeyError("the oracle front-end needs infos['segmentation'] from every sub-environment")
        return np.asarray(infos["segmentation"])[:n]

    def _transform(self, obs: dict[str, np.ndarray], infos: dict[str, Any]) -> dict[str, np.ndarray]:
        semantic, deltas = self._perceive(obs, self._segmentation(infos, self.num_envs),
                                          _batched_masks(infos.get("degraded"), slice(None)))
        infos["deviation"] = _vector_info(deltas, self.num_envs)
        infos["_deviation"] = np.ones(self.num_envs, np.bool_)
        return {"semantic": semantic, "state": obs["state"]}

    def _transform_final(self, infos: dict[str, Any]) -> None:
        """SAME_STEP autoreset: transform the terminal observations kept in ``infos["final_obs"]``."""
        mask = np.asarray(infos.get("_final_obs", np.zeros(self.num_envs, np.bool_)))
        idx = np.flatnonzero(mask)
        if idx.size == 0:
            return
        finals = [infos["final_obs"][i] for i in idx]
        batch = {k: np.stack([f[k] for f in finals]) for k in ("rgb", "depth", "state") if k in finals[0]}
        final_info = infos.setdefault("final_info", {})
        seg = None
        if self._perceive.uses_segmentation:
            if "segmentation" not in final_info:
                raise KeyError("the oracle front-end needs infos['final_info']['segmentation'] for terminal frames")
            seg = np.asarray(final_info["segmentation"])[idx]
        semantic, deltas = self._perceive(batch, seg, _batched_masks(final_info.get("degraded"), idx))
        for j, i in enumerate(idx):
            infos["final_obs"][i] = {"semantic": semantic[j], "state": batch["state"][j]}
        dev = final_info.get("deviation", {})
        for name, values in deltas.items():
            arr = dev.get(name, np.zeros(self.num_envs, np.float64))
            arr[idx] = values
            m = dev.get(f"_{name}", np.zeros(self.num_envs, np.bool_))
            m[idx] = True
            dev[name], dev[f"_{name}"] = arr, m
        final_info["deviation"] = dev
        final_info["_deviation"] = mask.copy()

    def reset(self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None):
        obs, infos = self.env.reset(seed=seed, options=options)
        return self._transform(obs, infos), infos

    def step(self, actions):
        obs, rewards, terminations, truncations, infos = self.env.step(actions)
        out = self._transform(obs, infos)
        if "final_obs" in infos:
            self._transform_final(infos)
        return out, rewards, terminations, truncations, infos


def _batched_masks(degraded: Any, index: Any) -> dict[str, np.ndarray] | None:
    """``info["degraded"]`` as per-modality (B, H, W) masks: one env's (``index`` None) gets a batch axis, a vector
    env's are indexed by ``index``; None when absent."""
    if not isinstance(degraded, dict) or any(m not in degraded for m in catalog.MODALITIES):
        return None
    if index is None:
        return {m: np.asarray(degraded[m])[None] for m in catalog.MODALITIES}
    return {m: np.asarray(degraded[m])[index] for m in catalog.MODALITIES}


def _vector_info(deltas: dict[str, np.ndarray], n: int) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for name, values in deltas.items():
        out[name] = values.astype(np.float64)
        out[f"_{name}"] = np.ones(n, np.bool_)
    return out
