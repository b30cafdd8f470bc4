"""Bring your own fusion or degradation: ``register_front_end``, ``register_degradation``, ``load_plugins``.

A registered front-end works everywhere a built-in name does (``load_front_end``, ``PerceptionObservation``,
``uno-gym evaluate --front-ends``, ``uno-gym study report``, ``uno-gym perception eval``); a registered degradation is a
condition for ``gym.make``, ``reset(options=...)``, schedules, ``collect``, ``perception-eval`` and
``evaluate --conditions``. The study derives which episodes are one measurement from a front-end's
``inputs`` and a degradation's ``modality``. Register from an importable module and name it with
``--plugins MODULE`` so every worker process, local or Ray, imports it too. An installed package can declare an
entry point in the group ``uno_gym.plugins`` (``"module"`` or ``"module:function"``) instead: it loads on the
catalogue's first query in each process (not at ``import uno_gym``) and is recorded in results like a
``--plugins`` module.

The contract of a front-end is ``FrontEnd``; ``check_front_end(front_end, env)`` checks one on a real observation
and lists every violation, and a registered one gets the same checks on its first use in each process.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from types import MappingProxyType
from typing import Any, Protocol, runtime_checkable

import numpy as np

from uno_gym import catalog

ENTRY_POINT_GROUP = "uno_gym.plugins"
_LOADED: list[str] = []
"""Modules imported by ``load_plugins`` in this process, in order (handed to study workers)."""


def _check_name(name: object, what: str) -> str:
    if not isinstance(name, str) or not name.strip() or name != name.strip() or "," in name or "|" in name:
        raise ValueError(f"{what} name must be a non-empty string without spaces at its ends, ',' or '|', got {name!r}")
    return name


def resolve_factory(factory: Callable[..., Any] | str) -> Callable[..., Any]:
    """A callable, or a ``"module:attr"`` string imported now (so any process can rebuild it by name)."""
    if callable(factory):
        return factory
    if isinstance(factory, str) and factory.count(":") == 1:
        module, attr = factory.split(":")
        try:
            obj = getattr(importlib.import_module(module), attr)
        except (ImportError, AttributeError) as err:
            raise ValueError(f"cannot import factory {factory!r}: {err}") from err
        if callable(obj):
            return obj
    raise ValueError(f"factory must be a callable or a 'module:attr' string naming one, got {factory!r}")


# ---------------------------------------------------------------------- the front-end contract
@runtime_checkable
class FrontEnd(Protocol):
    """What uno-gym reads on a perception front-end: the wrappers (``PerceptionObservation``,
    ``VectorPerceptionObservation``), the study workers and the perception evaluation read these and nothing else.

    A plugin's factory returns one (any object with these attributes: subclassing is not needed);
    ``check_front_end(front_end, env)`` checks one against an environment. ``max_depth`` and ``frame_size`` may be
    absent (read as None). The oracle is the one front-end that reads ground truth instead: it has
    ``uses_segmentation = True`` and ``predict_segmentation(seg)``.

    The shipped front-ends (``load_front_end``) also have ``predict_tensors(rgb, depth)`` on model-space tensors
    (``uno_gym.preprocess.to_tensors``, on their ``device``): a fusion plugin over several of them preprocesses each
    frame once and fuses in torch (``examples/torch_fusion.py``).
    """

    name: str
    """Its name in tables and error messages (a registered plugin is given its registered name)."""
    num_classes: int
    """C, the classes of its probability maps: must equal the environment's ``len(class_names)``."""
    max_depth: float | None
    """The metres its depth input maps to 1 (what it was trained with): must equal the environment's ``max_depth``;
    None: any."""
    frame_size: tuple[int, int] | None
    """(h, w) of the frames it was trained on: must equal the environment's frame; None: any size."""

    def predict(self, rgb: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """``rgb`` uint8 (B,H,W,3) or (H,W,3), ``depth`` float32 metres (B,H,W,1) or (H,W,1) -> ``probs`` float32
        NumPy (B,C,H,W), finite, >= 0, summing to one over C; ``deltas``: a dict (possibly empty) name -> (B,) finite
        values in [0, 1] (the wrappers put them in ``info["deviation"]``)."""
        ...


PROB_TOLERANCE = 1e-3
"""How far a front-end's class probabilities may sum away from one."""
_CHECKED: set[str] = set()
"""Plugin front-ends whose first use in this process passed ``check_front_end``'s checks."""


def _attribute_violations(front_end: Any) -> list[str]:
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
    return out


def _output_violations(out: Any, batch: int, frame: tuple[int, int], num_classes: Any) -> list[str]:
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


def _predict_violations(front_end: Any, rgb: np.ndarray, depth: np.ndarray) -> list[str]:
    batch, frame = (1 if rgb.ndim == 3 else rgb.shape[0]), tuple(rgb.shape[-3:-1])
    try:
        out = front_end.predict(rgb, depth)
    except Exception as err:  # noqa: BLE001 - reported with the other violations
        return [f"predict({'one frame' if rgb.ndim == 3 else f'a batch of {batch}'}) raised {err!r}"]
    return _output_violations(out, batch, frame, getattr(front_end, "num_classes", None))


def _raise(front_end: Any, problems: list[str]) -> None:
    if problems:
        name = getattr(front_end, "name", None) or type(front_end).__name__
        raise ValueError(f"front-end {name!r} breaks the uno_gym.FrontEnd contract ({len(problems)} problem"
                         f"{'s' if len(problems) > 1 else ''}):\n  - " + "\n  - ".join(problems))


def check_front_end(front_end: Any, env: Any, *, seed: int = 0) -> None:
    """Check ``front_end`` against ``env``, in the spirit of ``gymnasium.utils.env_checker.check_env``: ValueError
    listing every violation of the ``FrontEnd`` contract, else None.

    Builds nothing: ``env`` is reset once (``seed``) and ``predict`` runs on that real observation, as one frame and
    as a batch of two. Checked: the attributes (``predict``, ``name``, ``num_classes``, and ``max_depth`` /
    ``frame_size`` where present), that they fit ``env`` (class count, max_depth, frame size), and the outputs
    (a ``(probs, deltas)`` tuple; probs float32 (B,C,H,W) with the frame's size and ``num_classes`` classes, finite,
    summing to one over C; deltas a dict of (B,) finite values in [0, 1]). A registered front-end gets the same
    checks on its first use in a process (its first ``predict``, on whatever frame that is).
    """
    problems = _attribute_violations(front_end)
    base = getattr(env, "unwrapped", env)
    obs, _ = env.reset(seed=seed)
    if not isinstance(obs, dict) or "rgb" not in obs or "depth" not in obs:
        raise ValueError(f"check_front_end needs an environment whose observations hold 'rgb' and 'depth', got "
                         f"{sorted(obs) if isinstance(obs, dict) else type(obs).__name__} (pass the env before "
                         "PerceptionObservation)")
    rgb, depth = np.asarray(obs["rgb"]), np.asarray(obs["depth"])
    classes = getattr(base, "class_names", None)
    n = getattr(front_end, "num_classes", None)
    if classes is not None and isinstance(n, (int, np.integer)) and int(n) != len(classes):
        problems.append(f"num_classes is {n}, the environment has {len(classes)} classes {list(classes)}")
    env_depth = getattr(base, "max_depth", None)
    fe_depth = getattr(front_end, "max_depth", None)
    if (env_depth is not None and isinstance(fe_depth, (int, float, np.number)) and fe_depth > 0
            and not np.isclose(float(fe_depth), float(env_depth), rtol=1e-6)):
        problems.append(f"max_depth is {float(fe_depth):g} m, the environment's is {float(env_depth):g} m")
    fe_frame = getattr(front_end, "frame_size", None)
    if isinstance(fe_frame, (tuple, list)) and len(fe_frame) == 2 and tuple(fe_frame) != tuple(rgb.shape[:2]):
        problems.append(f"frame_size is {tuple(fe_frame)}, the environment renders {tuple(rgb.shape[:2])}")
    if callable(getattr(front_end, "predict", None)):
        single = _predict_violations(front_end, rgb, depth)
        problems += single
        if not single:  # then as the vector wrapper calls it
            problems += [f"{p} (batch of two)" for p in _predict_violations(front_end, np.stack([rgb, rgb]),
                                                                            np.stack([depth, depth]))]
    _raise(front_end, problems)


# ---------------------------------------------------------------------- front-ends
def register_front_end(name: str, factory: Callable[..., Any] | str, *,
                       inputs: Sequence[str] = ("rgb", "depth"), kwargs: Mapping[str, Any] | None = None) -> None:
    """Register a perception front-end: ``factory(env_family, **kwargs)`` returns a ``FrontEnd`` (an object with
    ``num_classes`` and ``predict(rgb, depth) -> (probs, deltas)``, and where it has them ``max_depth`` and
    ``frame_size``), checked by ``check_front_end``'s rules on its first use in each process.

    ``factory``: a callable or a ``"module:attr"`` string naming one (any process rebuilds it by name).
    ``inputs``: the sensor streams it reads, a non-empty subset of ("rgb", "depth"). ``kwargs``: keyword arguments
    of the factory (str keys). Re-registering a plugin name replaces it; a built-in name is refused (ValueError).
    """
    _check_name(name, "front-end")
    existing = catalog._FRONT_ENDS.get(name)
    if existing is not None and existing.builtin:
        raise ValueError(f"front-end {name!r} clashes with a built-in front-end; built-ins: "
                         f"{', '.join(n for n in catalog.front_ends() if catalog.front_end(n).builtin)}")
    if isinstance(inputs, str) or not isinstance(inputs, Sequence):
        raise ValueError(f"inputs must be a sequence of modalities from {list(catalog.MODALITIES)}, got {inputs!r}")
    ins = tuple(inputs)
    if not ins or any(m not in catalog.MODALITIES for m in ins) or len(set(ins)) != len(ins):
        raise ValueError(f"inputs must be a non-empty subset of {list(catalog.MODALITIES)}, got {list(ins)}")
    if not (callable(factory) or isinstance(factory, str)):
        raise ValueError(f"factory must be a callable or a 'module:attr' string, got {type(factory).__name__}")
    if kwargs is not None and (not isinstance(kwargs, Mapping) or not all(isinstance(k, str) for k in kwargs)):
        raise ValueError(f"kwargs must be a mapping with str keys (the factory's keyword arguments), got {kwargs!r}")
    ordered = tuple(m for m in catalog.MODALITIES if m in ins)
    catalog.add_front_end(catalog.FrontEndEntry(name, "plugin", ordered, factory=factory,
                                                factory_kwargs=MappingProxyType(dict(kwargs or {}))))
    _CHECKED.discard(name)


class CheckedFrontEnd:
    """A plugin front-end, checked on its first use in this process (``check_front_end``'s attribute and output
    rules, on its first real frame); every attribute of the plugin reads through."""

    def __init__(self, name: str, inner: Any) -> None:
        if not callable(getattr(inner, "predict", None)):
            raise ValueError(f"front-end {name!r}: its factory returned {type(inner).__name__}, "
                             "which has no predict(rgb, depth) method")
        self.name, self._inner = name, inner

    def __getattr__(self, attr: str) -> Any:  # num_classes, class_names, ... of the plugin
        if attr.startswith("_"):
            raise AttributeError(attr)
        return getattr(self._inner, attr)

    @property
    def max_depth(self) -> float | None:
        return getattr(self._inner, "max_depth", None)

    @property
    def frame_size(self) -> tuple[int, int] | None:
        return getattr(self._inner, "frame_size", None)

    def predict(self, rgb: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """The plugin's ``predict``; on the first call in this process its attributes and output are checked
        (ValueError listing every violation)."""
        out = self._inner.predict(rgb, depth)
        if self.name not in _CHECKED:
            r = np.asarray(rgb)
            problems = _attribute_violations(self)
            problems += _output_violations(out, 1 if r.ndim == 3 else r.shape[0], tuple(r.shape[-3:-1]),
                                           getattr(self._inner, "num_classes", None))
            _raise(self, problems)
            _CHECKED.add(self.name)
        return out


def check_prediction(name: str, out: Any, rgb: np.ndarray, num_classes: int | None = None) -> None:
    """ValueError listing what is wrong with one ``predict`` output on the frames ``rgb`` (``check_front_end``'s
    output rules)."""
    rgb = np.asarray(rgb)
    problems = _output_violations(out, 1 if rgb.ndim == 3 else rgb.shape[0], tuple(rgb.shape[-3:-1]), num_classes)
    if problems:
        raise ValueError(f"front-end {name!r}: " + "; ".join(problems))


def build_plugin_front_end(name: str, family: str) -> CheckedFrontEnd:
    """Instantiate plugin front-end ``name`` for an environment family: ``factory(family, **kwargs)``."""
    entry = catalog.front_end(name)
    return CheckedFrontEnd(name, resolve_factory(entry.factory)(family, **entry.factory_kwargs))


# ---------------------------------------------------------------------- degradations
def register_degradation(name: str, fn: Callable[..., np.ndarray] | str, *, modality: str) -> None:
    """Register a sensor degradation ``fn(image, severity, rng) -> image`` (depth functions also get
    ``max_depth=``) of ``modality`` ("rgb" or "depth"); ``name`` becomes a condition of its own.

    RGB images are uint8 (H,W,3), depth float32 (H,W,1) metres; the output must keep dtype and shape (checked
    on every call; depth is clipped to [0, max_depth] after). Clashes with a built-in are refused.
    """
    from uno_gym import conditions, degrade

    _check_name(name, "degradation")
    if modality not in catalog.MODALITIES:
        raise ValueError(f"modality must be one of {list(catalog.MODALITIES)}, got {modality!r}")
    builtin = {*degrade.registry.builtin_names("rgb"), *degrade.registry.builtin_names("depth"),
               *(f"depth_{n}" for n in degrade.registry.builtin_names("depth")), *conditions.SCHEDULES,
               *conditions.names(), "clean", "none", "fog"}
    if any(ch in name for ch in "+:@"):
        raise ValueError(f"degradation name {name!r} must not contain '+', ':' or '@' (they join and qualify the parts "
                         "of a composite condition name)")
    if (name in builtin or conditions._FOG_RE.match(name) or name in catalog.front_ends()
            or name in catalog.COMPOSITE_CONDITIONS or name in conditions.part_only_names()):
        raise ValueError(f"degradation {name!r} clashes with a built-in condition, corruption, schedule or "
                         "front-end name; choose another name")
    func = resolve_factory(fn)
    degrade.registry.add_plugin(name, _checked_degradation(name, func, modality), modality)


def _checked_degradation(name: str, fn: Callable[..., np.ndarray], modality: str) -> Callable[..., np.ndarray]:
    def run(image: np.ndarray, severity: int, rng: np.random.Generator, **kwargs: Any) -> np.ndarray:
        out = fn(image, severity, rng, **kwargs)
        if not isinstance(out, np.ndarray) or out.dtype != image.dtype or out.shape != image.shape:
            raise ValueError(f"degradation {name!r} must return an array of the input's dtype and shape "
                             f"({image.dtype} {image.shape}), got {getattr(out, 'dtype', type(out).__name__)} "
                             f"{getattr(out, 'shape', '')}")
        if modality == "depth":
            out = np.clip(np.nan_to_num(out, nan=0.0, posinf=kwargs.get("max_depth", 0.0)), 0.0,
                          kwargs.get("max_depth", np.inf)).astype(image.dtype, copy=False)
        return out

    run.__name__ = run.__qualname__ = f"plugin_{name}"
    return run


def unregister(name: str) -> None:
    """Remove a plugin front-end or degradation (tests); built-ins stay."""
    from uno_gym import degrade

    catalog.remove_front_end(name)
    degrade.registry.remove_plugin(name)


# ---------------------------------------------------------------------- loading
def _import_plugin(ref: str) -> str:
    """Import one plugin: a module name (``mypkg.fusion``) or a ``.py`` file path; returns how to find it again
    (the module name, or the file's absolute path)."""
    if ref.endswith(".py"):
        path = Path(ref).resolve()
        if not path.is_file():
            raise ValueError(f"plugin file {ref!r} does not exist")
        name = "uno_gym_plugin_" + "".join(ch if ch.isalnum() else "_" for ch in path.stem)
        if name not in sys.modules or getattr(sys.modules[name], "__file__", None) != str(path):
            spec = importlib.util.spec_from_file_location(name, path)
            module = importlib.util.module_from_spec(spec)
            sys.modules[name] = module
            try:
                spec.loader.exec_module(module)
            except Exception:
                del sys.modules[name]
                raise
        return str(path)
    module, _, attr = ref.partition(":")
    try:
        imported = importlib.import_module(module)
    except ImportError as err:
        raise ValueError(f"cannot import plugin module {module!r}: {err} (give an importable module name, a "
                         "'module:function' reference or a .py path)") from err
    if attr:  # an entry point's form: the module's function that registers the plugin
        obj = getattr(imported, attr, None)
        if obj is None:
            raise ValueError(f"plugin {ref!r}: module {module!r} has no attribute {attr!r}")
        if callable(obj):
            obj()
    return ref


def load_plugins(modules: str | Sequence[str] | None) -> tuple[str, ...]:
    """Import plugins: module names, ``"module:function"`` references (the function is called once: the form of an
    entry point) or ``.py`` paths, as a comma list or a sequence. Each is remembered (paths made absolute) so study
    workers, local or Ray, import the same ones and results record them; returns what was loaded."""
    if not modules:
        return ()
    refs = [m.strip() for m in modules.split(",")] if isinstance(modules, str) else [str(m).strip() for m in modules]
    loaded = []
    for ref in refs:
        if not ref:
            continue
        if ":" in ref and not ref.endswith(".py") and ref in _LOADED:  # a registering function runs once
            loaded.append(ref)
            continue
        key = _import_plugin(ref)
        loaded.append(key)
        if key not in _LOADED:
            _LOADED.append(key)
    return tuple(loaded)


def loaded_modules() -> tuple[str, ...]:
    """The plugin modules imported through ``load_plugins`` in this process."""
    return tuple(_LOADED)


def plugin_file(ref: str) -> Path | None:
    """The source file of a loaded plugin: a ``.py`` reference's path, else its module's ``__file__`` (the module of
    a ``"module:function"`` reference); None if it has none (a namespace package)."""
    if ref.endswith(".py"):
        return Path(ref).resolve()
    module = sys.modules.get(ref.partition(":")[0]) or importlib.import_module(ref.partition(":")[0])
    path = getattr(module, "__file__", None)
    return Path(path).resolve() if path else None


def plugin_hashes(refs: Sequence[str], root: Path | None = None) -> dict[str, str | None]:
    """The SHA-256 of each plugin's source file (``plugin_file``), keyed as results record the plugin
    (``recorded_refs``); None for one without a file. A study hashes these into its resume config, so editing a
    plugin between two runs into one directory refuses to resume rather than mixing two versions' episodes."""
    from uno_gym.provenance import sha256_file

    out: dict[str, str | None] = {}
    for ref, key in zip(refs, recorded_refs(refs, root)):
        path = plugin_file(ref)
        out[key] = sha256_file(path) if path is not None and path.is_file() else None
    return out


def recorded_refs(refs: Sequence[str], root: Path | None = None) -> list[str]:
    """How a results file records the plugins it ran with: a ``.py`` path under ``root`` (default: the working
    directory) relative to it, so a clone at another path finds it again; module names unchanged."""
    base = (Path.cwd() if root is None else Path(root)).resolve()
    out = []
    for ref in refs:
        if ref.endswith(".py") and Path(ref).is_absolute() and Path(ref).resolve().is_relative_to(base):
            ref = Path(ref).resolve().relative_to(base).as_posix()
        out.append(ref)
    return out


def load_recorded_plugins(refs: Sequence[str] | None, root: Path | None = None) -> list[str]:
    """Import the plugins a results file recorded (``recorded_refs``; relative paths against ``root``, default the
    working directory). Returns the ``.py`` files not found here: a caller that needs what they register says so,
    naming ``--plugins``; one that does not can go on without them."""
    base = Path.cwd() if root is None else Path(root)
    missing = []
    for ref in refs or ():
        if ref.endswith(".py"):
            path = Path(ref) if Path(ref).is_absolute() else base / ref
            if not path.is_file():
                missing.append(ref)
                continue
            ref = str(path)
        load_plugins([ref])
    return missing


def load_entry_point_plugins() -> tuple[str, ...]:
    """Load every installed package's ``uno_gym.plugins`` entry point (``"module"`` or ``"module:function"``, the
    function called), each once per process; a failing one warns, never breaks. The catalogue calls this on its first
    query (``catalog.load_entry_points``), not ``import uno_gym``. Each loaded one is remembered like a
    ``--plugins`` module (``loaded_modules``), so study workers load it too and results record it. Returns them."""
    from importlib.metadata import entry_points

    loaded = []
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        ref = ep.value.replace(" ", "")
        if ref in _LOADED:
            continue
        try:
            load_plugins([ref])
        except Exception as err:  # noqa: BLE001 - a broken third-party plugin must not break uno-gym
            warnings.warn(f"uno-gym plugin {ep.name!r} ({ep.value}) failed to load: {err!r}", stacklevel=2)
            continue
        loaded.append(ref)
    return tuple(loaded)
