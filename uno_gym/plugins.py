"""Bring your own fusion or degradation: ``register_front_end``, ``register_degradation``, ``load_plugins``.

A registered front-end works everywhere a built-in name does (``load_front_end``, ``PerceptionObservation``,
``uno-gym evaluate --front-ends``, ``uno-gym study report``, ``uno-gym perception eval``); a registered degradation is a
condition for ``gym.make``, ``reset(options=...)``, schedules, ``collect``, ``perception-eval`` and
``evaluate --conditions``. The study derives which episodes are one measurement from a front-end's
``inputs`` and a degradation's ``modality``. Register from an importable module and name it with
``--plugins MODULE`` (or the entry-point group ``uno_gym.plugins``) so every worker process, local or Ray,
imports it too.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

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


# ---------------------------------------------------------------------- front-ends
def register_front_end(name: str, factory: Callable[[str], Any] | str, *,
                       inputs: Sequence[str] = ("rgb", "depth")) -> None:
    """Register a perception front-end: ``factory(env_family)`` returns an object with
    ``predict(rgb, depth) -> (probs, deltas)`` (probs float32 (B,C,H,W) summing to one over C; deltas a dict).

    ``inputs``: the sensor streams it reads, a non-empty subset of ("rgb", "depth"). Re-registering a plugin
    name replaces it; a built-in name is refused (ValueError).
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
    ordered = tuple(m for m in catalog.MODALITIES if m in ins)
    catalog.add_front_end(catalog.FrontEndEntry(name, "plugin", ordered, factory=factory))


class CheckedFrontEnd:
    """A plugin front-end whose outputs are checked on first use: shape, dtype, a distribution, no NaN."""

    def __init__(self, name: str, inner: Any) -> None:
        if not callable(getattr(inner, "predict", None)):
            raise ValueError(f"front-end {name!r}: its factory returned {type(inner).__name__}, "
                             "which has no predict(rgb, depth) method")
        self.name, self._inner, self._checked = name, inner, False

    def __getattr__(self, attr: str) -> Any:  # num_classes, max_depth, frame_size, ... of the plugin
        if attr.startswith("_"):
            raise AttributeError(attr)
        return getattr(self._inner, attr)

    def predict(self, rgb: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """The plugin's ``predict``, its first output validated (ValueError naming what is wrong)."""
        out = self._inner.predict(rgb, depth)
        if not self._checked:
            check_prediction(self.name, out, np.asarray(rgb), getattr(self._inner, "num_classes", None))
            self._checked = True
        return out


def check_prediction(name: str, out: Any, rgb: np.ndarray, num_classes: int | None = None) -> None:
    """ValueError unless ``out`` is (probs float32 (B,C,H,W) summing to one, no NaN; deltas a dict)."""
    if not (isinstance(out, tuple) and len(out) == 2):
        raise ValueError(f"front-end {name!r}: predict must return (probs, deltas), got {type(out).__name__}")
    probs, deltas = out
    batch, (h, w) = (1 if rgb.ndim == 3 else rgb.shape[0]), rgb.shape[-3:-1]
    if not isinstance(probs, np.ndarray) or probs.dtype != np.float32 or probs.ndim != 4:
        raise ValueError(f"front-end {name!r}: probs must be a float32 (B,C,H,W) array, got "
                         f"{getattr(probs, 'dtype', type(probs).__name__)} {getattr(probs, 'shape', '')}")
    if probs.shape[0] != batch or probs.shape[2:] != (h, w):
        raise ValueError(f"front-end {name!r}: probs have shape {probs.shape}, expected ({batch}, C, {h}, {w})")
    if num_classes is not None and probs.shape[1] != int(num_classes):
        raise ValueError(f"front-end {name!r}: probs have {probs.shape[1]} classes, its num_classes is {num_classes}")
    if not np.isfinite(probs).all():
        raise ValueError(f"front-end {name!r}: probs contain NaN or inf")
    if probs.min() < -1e-6 or np.abs(probs.sum(axis=1) - 1.0).max() > 1e-3:
        raise ValueError(f"front-end {name!r}: probs are not a distribution over classes (each pixel must be "
                         f">= 0 and sum to 1; sums span {probs.sum(axis=1).min():.4g}..{probs.sum(axis=1).max():.4g})")
    if not isinstance(deltas, dict):
        raise ValueError(f"front-end {name!r}: deltas must be a dict (possibly empty), got {type(deltas).__name__}")


def build_plugin_front_end(name: str, family: str) -> CheckedFrontEnd:
    """Instantiate plugin front-end ``name`` for an environment family."""
    entry = catalog.front_end(name)
    return CheckedFrontEnd(name, resolve_factory(entry.factory)(family))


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
    if name in builtin or conditions._FOG_RE.match(name) or name in catalog.front_ends():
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
    try:
        importlib.import_module(ref)
    except ImportError as err:
        raise ValueError(f"cannot import plugin module {ref!r}: {err} (give an importable module name or a .py path)"
                         ) from err
    return ref


def load_plugins(modules: str | Sequence[str] | None) -> tuple[str, ...]:
    """Import plugins: module names or ``.py`` paths, as a comma list or a sequence. Each is remembered (paths
    made absolute) so study workers, local or Ray, import the same ones; returns what was loaded."""
    if not modules:
        return ()
    refs = [m.strip() for m in modules.split(",")] if isinstance(modules, str) else [str(m).strip() for m in modules]
    loaded = []
    for ref in refs:
        if not ref:
            continue
        key = _import_plugin(ref)
        loaded.append(key)
        if key not in _LOADED:
            _LOADED.append(key)
    return tuple(loaded)


def loaded_modules() -> tuple[str, ...]:
    """The plugin modules imported through ``load_plugins`` in this process."""
    return tuple(_LOADED)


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


def load_entry_point_plugins() -> None:
    """Import every installed package's ``uno_gym.plugins`` entry point (a failing one warns, never breaks)."""
    from importlib.metadata import entry_points

    for ep in entry_points(group=ENTRY_POINT_GROUP):
        try:
            obj = ep.load()
            if callable(obj):
                obj()
        except Exception as err:  # noqa: BLE001 - a broken third-party plugin must not break ``import uno_gym``
            warnings.warn(f"uno-gym plugin {ep.name!r} ({ep.value}) failed to load: {err!r}", stacklevel=2)
