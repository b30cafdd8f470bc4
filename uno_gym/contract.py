"""The front-end contract, stated once: the ``FrontEnd`` base class and ``check_front_end``.

Everything that reads a front-end (the perception wrappers, the study workers, the perception evaluation, the
first-use check of a registered plugin) checks it with the functions here, so every refusal reads the same.
``uno_gym.plugins`` re-exports them; ``uno_gym.FrontEnd`` and ``uno_gym.check_front_end`` are the public names.
"""

from __future__ import annotations

import math
from abc import ABCMeta, abstractmethod
from collections.abc import Sequence
from typing import Any

import numpy as np

from uno_gym import catalog

PROB_TOLERANCE = 1e-3
"""How far a front-end's class probabilities may sum away from one."""
SAME_TOLERANCE = 1e-5
"""How far two outputs of the same computation may differ (absolute and relative, ``np.allclose``): the same frame
twice, and a frame against the frame with an undeclared input changed."""
BATCH_TOLERANCE = 1e-3
"""How far a batch row may differ from its frame predicted alone (absolute and relative): batched convolutions round
differently. The shipped networks on the eager CPU path differ by up to 3e-4 between a batch of 3 and one frame
(1e-6 on the fast path); a front-end that uses statistics over the batch differs by far more."""


# ---------------------------------------------------------------------- the base class
class _ClassName:
    """The default ``name``: the class's name, until an instance sets its own."""

    def __get__(self, obj: Any, cls: type) -> str:
        return cls.__name__


class _FrontEndMeta(ABCMeta):
    def __instancecheck__(cls, obj: Any) -> bool:
        if super().__instancecheck__(obj):
            return True
        # duck typing: an object with every required attribute is a FrontEnd too (subclassing is not needed)
        try:
            return cls is FrontEnd and not attribute_violations(obj)
        except Exception:  # noqa: BLE001 - an object whose attributes raise is not one
            return False


class FrontEnd(metaclass=_FrontEndMeta):
    """A perception front-end: what turns RGB-D frames into class probabilities for a policy.

    Required: ``name``, ``num_classes`` and ``predict``; the rest has the defaults below. Subclass it (the built-ins
    and ``examples/`` do), or give any object the required attributes: ``isinstance(x, FrontEnd)`` is True for
    both, and ``check_front_end(x, env)`` checks either against an environment. The contract:

    - ``predict(rgb, depth) -> (probs, deltas)``: ``rgb`` uint8 (B,H,W,3) or (H,W,3), ``depth`` float32 metres
      (B,H,W,1) or (H,W,1); ``probs`` a float32 NumPy (B,C,H,W) array, C = ``num_classes``, finite, >= 0, summing to
      one over C; ``deltas`` a dict (possibly empty) str -> (B,) finite values in [0, 1] (the wrappers report them
      in ``info["deviation"]``).
    - Each output row depends on its own frame only (batch rows equal the frames predicted alone), the same frame
      gives the same output (deterministic), and the input arrays are left unchanged.
    - It reads only the sensor streams it declares (``register_front_end(..., inputs=...)``): the study reuses an
      episode under a condition that degrades only streams a front-end does not read.
    - ``max_depth`` and ``frame_size``, where not None, must equal the environment's; ``num_classes`` must equal
      its ``len(class_names)``.

    The oracle is the one front-end that reads ground truth instead (``uses_segmentation = True`` and
    ``predict_segmentation(seg)``); a privileged reference that is told where the sensors are degraded has
    ``reads_degraded = True`` and ``predict(rgb, depth, degraded=masks)``.

    The shipped front-ends (``load_front_end``) also have ``predict_tensors(rgb, depth)`` on model-space tensors
    (``uno_gym.preprocess.to_tensors``, on their ``device``): a fusion plugin over several of them preprocesses each
    frame once and fuses in torch (``examples/torch_fusion.py``).
    """

    name: str = _ClassName()  # type: ignore[assignment]
    """Its name in tables and error messages (default: the class name; a registered plugin is given its registered
    name)."""
    num_classes: int
    """C, the classes of its probability maps: must equal the environment's ``len(class_names)``."""
    max_depth: float | None = None
    """The metres its depth input maps to 1 (what it was trained with): must equal the environment's ``max_depth``;
    None: any."""
    frame_size: tuple[int, int] | None = None
    """(h, w) of the frames it was trained on: must equal the environment's frame; None: any size."""
    class_names: tuple[str, ...] | None = None
    """The names of its C classes, in channel order (None: not known)."""
    uses_segmentation: bool = False
    """The oracle: reads the ground truth through ``predict_segmentation(seg)`` instead of ``predict``."""
    reads_degraded: bool = False
    """A privileged reference: the wrappers pass ``predict(..., degraded=info["degraded"])``."""

    @abstractmethod
    def predict(self, rgb: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """``rgb`` uint8 (B,H,W,3) or (H,W,3), ``depth`` float32 metres (B,H,W,1) or (H,W,1) -> ``probs`` float32
        (B,C,H,W), ``deltas`` str -> (B,) in [0, 1] (see the class docstring)."""


# ---------------------------------------------------------------------- what is checked
def attribute_violations(front_end: Any) -> list[str]:
    """What is wrong with the attributes of ``front_end`` (nothing is called)."""
    out = []
    if not callable(getattr(front_end, "predict", None)):
        out.append("missing method predict(rgb, depth)")
    name = getattr(front_end, "name", None)
    if not isinstance(name, str) or not name:
        out.append(f"missing attribute name (a non-empty str), got {name!r}")
    n = getattr(front_end, "num_classes", None)
    if n is None:
        out.append("missing attribute num_classes (a positive int)")
    elif isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        out.append(f"num_classes must be a positive int, got {n!r}")
    depth = getattr(front_end, "max_depth", None)
    if depth is not None and (isinstance(depth, bool) or not isinstance(depth, (int, float, np.number))
                              or not np.isfinite(depth) or depth <= 0):
        out.append(f"max_depth must be None or a positive number of metres, got {depth!r}")
    frame = getattr(front_end, "frame_size", None)
    if frame is not None and not (isinstance(frame, (tuple, list)) and len(frame) == 2
                                  and all(isinstance(v, (int, np.integer)) and v > 0 for v in frame)):
        out.append(f"frame_size must be None or (h, w) positive ints, got {frame!r}")
    names = getattr(front_end, "class_names", None)
    if names is not None and isinstance(n, (int, np.integer)) and len(tuple(names)) != int(n):
        out.append(f"class_names has {len(tuple(names))} names, its num_classes is {n}")
    return out


def fit_violations(front_end: Any, *, num_classes: int | None = None, max_depth: float | None = None,
                   frame: tuple[int, int] | None = None, class_names: Sequence[str] | None = None) -> list[str]:
    """Where ``front_end`` does not fit an environment with ``num_classes`` classes (``class_names``, named in the
    message), ``max_depth`` metres and ``frame`` (h, w) frames; None: not checked. The wrappers and
    ``check_front_end`` both refuse with these."""
    out = []
    n = getattr(front_end, "num_classes", None)
    if num_classes is None and class_names is not None:
        num_classes = len(class_names)
    if (num_classes is not None and isinstance(n, (int, np.integer)) and not isinstance(n, bool)
            and int(n) != int(num_classes)):
        named = f" {list(class_names)}" if class_names is not None else ""
        out.append(f"its num_classes is {n} but the environment has {num_classes} classes{named}; train perception "
                   "for the environment's classes")
    trained = getattr(front_end, "max_depth", None)
    if (max_depth is not None and isinstance(trained, (int, float, np.number)) and not isinstance(trained, bool)
            and trained > 0 and not math.isclose(float(trained), float(max_depth), rel_tol=1e-6)):
        out.append(f"it was trained with max_depth {float(trained):g} m (its depth input is metres / max_depth) but the "
                   f"environment has max_depth {float(max_depth):g} m; make the environment with "
                   f"max_depth={float(trained):g} or train perception for it")
    size = getattr(front_end, "frame_size", None)
    if (frame is not None and isinstance(size, (tuple, list)) and len(size) == 2
            and tuple(int(v) for v in size) != tuple(int(v) for v in frame)):
        (th, tw), (h, w) = size, frame
        out.append(f"it was trained on {tw}x{th} frames but the environment renders {w}x{h}; make the environment "
                   f"with width={tw}, height={th} or train perception at {w}x{h}")
    return out


def check_fit(front_end: Any, **env: Any) -> None:
    """ValueError naming ``front_end`` and every way it does not fit the environment (``fit_violations``'s keywords)."""
    problems = fit_violations(front_end, **env)
    if problems:
        raise ValueError(f"front-end {_name(front_end)!r} does not fit the environment: " + "; ".join(problems))


def output_violations(out: Any, batch: int, frame: tuple[int, int], num_classes: Any) -> list[str]:
    """What is wrong with ``predict``'s output for ``batch`` frames of size ``frame`` (h, w)."""
    if not (isinstance(out, tuple) and len(out) == 2):
        return [f"predict must return a tuple (probs, deltas), got {type(out).__name__}"]
    probs, deltas = out
    problems = []
    h, w = frame
    if not isinstance(probs, np.ndarray) or probs.dtype != np.float32 or probs.ndim != 4:
        problems.append(f"probs must be a float32 NumPy array (B,C,H,W), got {type(probs).__name__} "
                        f"{getattr(probs, 'dtype', '')} {getattr(probs, 'shape', '')}".rstrip())
    probs = probs if isinstance(probs, np.ndarray) and probs.ndim == 4 else None
    if probs is not None:
        if probs.shape[0] != batch or probs.shape[2:] != (h, w):
            problems.append(f"probs have shape {probs.shape}, expected ({batch}, C, {h}, {w}) for {batch} frame(s)")
        if isinstance(num_classes, (int, np.integer)) and probs.shape[1] != int(num_classes):
            problems.append(f"probs have {probs.shape[1]} classes, its num_classes is {num_classes}")
        p = probs.astype(np.float64, copy=False)
        if not np.isfinite(p).all():
            problems.append(f"probs contain NaN or inf ({int((~np.isfinite(p)).sum())} values)")
        elif p.size:
            sums = p.sum(axis=1)
            if p.min() < -1e-6 or np.abs(sums - 1.0).max() > PROB_TOLERANCE:
                problems.append(f"probs are not a distribution over classes (each pixel must be >= 0 and sum to 1; "
                                f"min {p.min():.4g}, sums span {sums.min():.4g}..{sums.max():.4g})")
    if not isinstance(deltas, dict):
        problems.append(f"deltas must be a dict (possibly empty), got {type(deltas).__name__}")
        return problems
    for key, value in deltas.items():
        if not isinstance(key, str):
            problems.append(f"deltas key {key!r} is not a str")
        try:
            v = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            problems.append(f"deltas[{key!r}] is not numeric, got {type(value).__name__}")
            continue
        if v.reshape(-1).shape != (batch,):
            problems.append(f"deltas[{key!r}] has shape {v.shape}, expected ({batch},): one value per frame")
        if not np.isfinite(v).all():
            problems.append(f"deltas[{key!r}] contains NaN or inf")
        elif v.size and (v.min() < 0.0 or v.max() > 1.0):
            problems.append(f"deltas[{key!r}] must lie in [0, 1], got {v.min():.4g}..{v.max():.4g}")
    return problems


def _difference(a: tuple, b: tuple, row: int | None = None, tolerance: float = SAME_TOLERANCE) -> float:
    """The largest difference between two valid outputs (row ``row`` of ``a``), 0 if they are equal within
    ``tolerance``; inf if their shapes or delta names differ."""
    pa, da = a
    pb, db = b
    if row is not None:
        pa, da = pa[row:row + 1], {k: np.asarray(v).reshape(-1)[row:row + 1] for k, v in da.items()}
    if pa.shape != pb.shape or set(da) != set(db):
        return math.inf
    worst = 0.0
    for x, y in [(pa, pb), *((np.asarray(da[k]).reshape(-1), np.asarray(db[k]).reshape(-1)) for k in da)]:
        x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
        if x.shape != y.shape:
            return math.inf
        if not np.allclose(x, y, rtol=tolerance, atol=tolerance):
            worst = max(worst, float(np.abs(x - y).max()))
    return worst


def _perturbed(modality: str, rgb: np.ndarray, depth: np.ndarray, max_depth: float) -> tuple[np.ndarray, np.ndarray]:
    """The frame with ``modality`` replaced by another valid frame of that stream (inverted colours; the depth range
    mirrored, or a receding wall where mirroring changes nothing)."""
    if modality == "rgb":
        return (255 - rgb).astype(np.uint8), depth
    other = np.clip(np.float32(max_depth) - depth, 0.0, max_depth).astype(np.float32)
    if np.allclose(other, depth):
        ramp = np.linspace(0.5, max_depth, depth.shape[1], dtype=np.float32)
        other = np.broadcast_to(ramp[None, :, None], depth.shape).astype(np.float32)
    return rgb, other


def behaviour_violations(front_end: Any, rgb: np.ndarray, depth: np.ndarray,
                         inputs: Sequence[str] = catalog.MODALITIES, max_depth: float | None = None,
                         name: str | None = None) -> list[str]:
    """What ``predict`` gets wrong on one real frame ``rgb`` (H,W,3), ``depth`` (H,W,1): its outputs (one frame, and a
    batch of three different frames), determinism (the frame twice), batch independence (each batch row against its
    frame alone), its inputs left unchanged, and that it reads only ``inputs`` (each other stream replaced by another
    valid frame must leave the output unchanged). ``max_depth``: the depth range of a replaced depth frame (default:
    the front-end's, else the frame's largest reading). ``name``: what the messages call it (default: its own)."""
    rgb, depth = np.asarray(rgb), np.asarray(depth)
    n = getattr(front_end, "num_classes", None)
    frame = tuple(rgb.shape[:2])
    problems: list[str] = []
    modified: set[str] = set()

    def call(r: np.ndarray, d: np.ndarray, what: str) -> Any:
        r_in, d_in = r.copy(), d.copy()
        try:
            out = front_end.predict(r_in, d_in)
        except Exception as err:  # noqa: BLE001 - reported with the other violations
            problems.append(f"predict({what}) raised {err!r}")
            return None
        for m, given, kept in (("rgb", r_in, r), ("depth", d_in, d)):
            if m not in modified and not np.array_equal(given, kept):
                modified.add(m)
                problems.append(f"predict modified its {m} input in place; leave the arrays it is given unchanged "
                                f"(work on a copy: np.array({m}))")
        return out

    single = call(rgb, depth, "one frame")
    if single is None:
        return problems
    bad = output_violations(single, 1, frame, n)
    if bad:
        return problems + bad
    again = call(rgb, depth, "one frame")
    if again is not None and (output_violations(again, 1, frame, n) or _difference(again, single)):
        problems.append(f"predict is not deterministic: the same frame twice gave outputs that differ by up to "
                        f"{_difference(again, single):.3g}; fix any randomness when it is built (seed it), or draw "
                        "it from the frame")
        return problems  # the comparisons below would only repeat it
    # two other valid frames with other statistics: mirrored, darker and nearer; shifted, inverted colours
    frames = [(rgb, depth), (rgb[:, ::-1] // 2, depth[:, ::-1] * np.float32(0.8)),
              (255 - np.roll(rgb, rgb.shape[0] // 3, axis=0), np.roll(depth, depth.shape[0] // 3, axis=0))]
    frames = [(np.ascontiguousarray(r, np.uint8), np.ascontiguousarray(d, np.float32)) for r, d in frames]
    batch = call(np.stack([r for r, _ in frames]), np.stack([d for _, d in frames]), "a batch of 3")
    if batch is not None:
        bad = output_violations(batch, 3, frame, n)
        problems += [f"{p} (batch of three)" for p in bad]
        if not bad:
            alone = [single] + [call(r, d, "one frame") for r, d in frames[1:]]
            rows = [(i, _difference(batch, out, row=i, tolerance=BATCH_TOLERANCE)) for i, out in enumerate(alone)
                    if out is not None and not output_violations(out, 1, frame, n)]
            rows = [(i, diff) for i, diff in rows if diff]
            if rows:
                problems.append(f"batch rows differ from the same frames predicted alone (rows "
                                f"{[i for i, _ in rows]} of a batch of 3, by up to {max(d for _, d in rows):.3g}): each "
                                "row must depend on its own frame only (no statistics over the batch)")
    name = name or _name(front_end)
    for modality in catalog.MODALITIES:
        if modality in inputs:
            continue
        md = getattr(front_end, "max_depth", None) or max_depth or max(float(np.max(depth)), 1.0)
        r, d = _perturbed(modality, rgb, depth, float(md))
        out = call(r, d, f"one frame, another {modality} frame")
        if out is not None and not output_violations(out, 1, frame, n) and _difference(out, single):
            declared = tuple(m for m in catalog.MODALITIES if m in inputs or m == modality)
            problems.append(f"it reads {modality}, which it does not declare (inputs={tuple(inputs)!r}): its output "
                            f"changed when only the {modality} frame changed; declare it "
                            f"(register_front_end({name!r}, factory, inputs={declared!r})), or stop reading it. The "
                            f"study reuses episodes across conditions that degrade only undeclared inputs, so an "
                            f"undeclared read corrupts the study")
    return problems


# ---------------------------------------------------------------------- the checks
def _name(front_end: Any) -> str:
    name = getattr(front_end, "name", None)
    return name if isinstance(name, str) and name else type(front_end).__name__


def raise_violations(front_end: Any, problems: list[str]) -> None:
    """ValueError naming ``front_end`` and listing ``problems`` (none: nothing)."""
    if problems:
        raise ValueError(f"front-end {_name(front_end)!r} breaks the uno_gym.FrontEnd contract ({len(problems)} problem"
                         f"{'s' if len(problems) > 1 else ''}):\n  - " + "\n  - ".join(problems))


def declared_inputs(front_end: Any) -> tuple[str, ...]:
    """The streams ``front_end`` declares: its catalogue entry's ``inputs`` where its name is registered, else all."""
    name = getattr(front_end, "name", None)
    if isinstance(name, str) and name in catalog.front_ends():
        return catalog.front_end(name).inputs
    return catalog.MODALITIES


def environment_fit(env: Any) -> dict[str, Any]:
    """What a front-end must fit in ``env``: ``class_names``, ``max_depth`` (the attribute, else the depth box's
    uniform bound) and ``frame`` (h, w) (``fit_violations``'s keywords; None where ``env`` does not say)."""
    from gymnasium import spaces

    base = getattr(env, "unwrapped", env)
    space = getattr(env, "observation_space", None)
    depth = space.spaces.get("depth") if isinstance(space, spaces.Dict) else None
    rgb = space.spaces.get("rgb") if isinstance(space, spaces.Dict) else None
    max_depth = getattr(base, "max_depth", None)
    if max_depth is None and isinstance(depth, spaces.Box):
        high = np.unique(np.asarray(depth.high, np.float64))
        max_depth = float(high[0]) if high.size == 1 and np.isfinite(high[0]) else None
    names = getattr(base, "class_names", None)
    return {"class_names": None if names is None else tuple(names), "max_depth": max_depth,
            "frame": tuple(rgb.shape[:2]) if isinstance(rgb, spaces.Box) else None}


def check_front_end(front_end: Any, env: Any, *, inputs: Sequence[str] | None = None, seed: int = 0) -> None:
    """Check ``front_end`` against ``env``, in the spirit of ``gymnasium.utils.env_checker.check_env``: ValueError
    naming it and listing every violation of the ``FrontEnd`` contract, else None.

    ``env`` is reset once (``seed``) and ``predict`` runs on that real observation. Checked: the attributes
    (``predict``, ``name``, ``num_classes``, ``max_depth`` / ``frame_size`` / ``class_names`` where not None); that
    they fit ``env`` (class count, max_depth, frame size: the wrappers refuse with the same messages); the outputs of
    one frame and of a batch of three (a ``(probs, deltas)`` tuple; probs float32 (B,C,H,W) with the frame's size
    and ``num_classes`` classes, finite, summing to one over C; deltas a dict of (B,) finite values in [0, 1]); that
    the same frame twice gives the same output, that each batch row equals its frame predicted alone, that the input
    arrays are left unchanged, and that it reads only ``inputs`` (default: its registered ``inputs`` where its name
    is in the catalogue, else both streams): each other stream replaced by another valid frame must leave the output
    unchanged (the study reuses episodes on that promise). Equal means within ``SAME_TOLERANCE`` (batch rows:
    ``BATCH_TOLERANCE``).

    A registered front-end gets the same checks, but the fit, on its first use in each process (on whatever frame
    that is).
    """
    if inputs is not None:
        if isinstance(inputs, str) or any(m not in catalog.MODALITIES for m in inputs):
            raise ValueError(f"inputs must be a sequence of streams from {list(catalog.MODALITIES)}, got {inputs!r}")
    problems = attribute_violations(front_end)
    obs, _ = env.reset(seed=seed)
    if not isinstance(obs, dict) or "rgb" not in obs or "depth" not in obs:
        raise ValueError(f"check_front_end needs an environment whose observations hold 'rgb' and 'depth', got "
                         f"{sorted(obs) if isinstance(obs, dict) else type(obs).__name__} (pass the env before "
                         "PerceptionObservation)")
    rgb, depth = np.asarray(obs["rgb"]), np.asarray(obs["depth"])
    fit = environment_fit(env)
    fit["frame"] = tuple(rgb.shape[:2])
    problems += fit_violations(front_end, **fit)
    if callable(getattr(front_end, "predict", None)) and not getattr(front_end, "uses_segmentation", False):
        problems += behaviour_violations(front_end, rgb, depth, declared_inputs(front_end) if inputs is None else inputs,
                                         fit["max_depth"])
    raise_violations(front_end, problems)
