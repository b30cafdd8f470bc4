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

The contract of a front-end is ``FrontEnd`` (``uno_gym.contract``, stated once there); ``check_front_end(front_end,
env)`` checks one on a real observation and lists every violation, and a registered one gets the same checks on its
first use in each process. ``register_variant`` adds a variant of a composed front-end (other calibration, fusion,
leak or link) that study workers re-create; ``registry_scope`` undoes every registration made inside it.
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.util
import json
import sys
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from uno_gym import catalog
from uno_gym.contract import (  # noqa: F401  (the contract, re-exported)
    BATCH_TOLERANCE,
    PROB_TOLERANCE,
    SAME_TOLERANCE,
    FrontEnd,
    attribute_violations,
    behaviour_violations,
    check_fit,
    check_front_end,
    declared_inputs,
    fit_violations,
    output_violations,
    raise_violations,
)
from uno_gym.factories import resolve_factory  # noqa: F401  (re-exported: its home before uno_gym.factories)

ENTRY_POINT_GROUP = "uno_gym.plugins"
_LOADED: list[str] = []
"""The plugin record of this process, in order (handed to study workers, recorded in results): modules imported by
``load_plugins``, and variants registered outside them (``register_variant``, as ``variant:`` references)."""
_IMPORTING = {"depth": 0}
"""How many plugin modules are being imported now: a variant they register is re-created by importing them again."""
_CHECKED: set[str] = set()
"""Plugin front-ends whose first use in this process passed the contract's checks."""
VARIANT_PREFIX = "variant:"
"""How the plugin record names a variant: ``variant:NAME|base="BASE"|field=value...`` (values in JSON)."""


def _check_name(name: object, what: str) -> str:
    if not isinstance(name, str) or not name.strip() or name != name.strip() or "," in name or "|" in name:
        raise ValueError(f"{what} name must be a non-empty string without spaces at its ends, ',' or '|', got {name!r}")
    return name


# ---------------------------------------------------------------------- front-ends
def register_front_end(name: str, factory: Callable[..., Any] | str, *,
                       inputs: Sequence[str] = ("rgb", "depth"), kwargs: Mapping[str, Any] | None = None) -> None:
    """Register a perception front-end: ``factory(env_family, **kwargs)`` returns a ``uno_gym.FrontEnd`` (subclass
    it, or give any object its attributes): ``name`` (set to the registered name here), ``num_classes``,
    ``predict(rgb, depth) -> (probs, deltas)``, and where it has them ``max_depth``, ``frame_size`` and
    ``class_names`` (default None). The whole contract is ``FrontEnd``'s docstring; ``check_front_end``'s checks run
    on its first use in each process.

    ``factory``: a callable or a ``"module:attr"`` string naming one (any process rebuilds it by name).
    ``inputs``: the sensor streams it reads, a non-empty subset of ("rgb", "depth"): the study reuses its episodes
    across conditions that degrade only other streams, and the first-use check refuses a front-end whose output
    changes with a stream it does not declare. ``kwargs``: keyword arguments of the factory (str keys).
    Re-registering a plugin name replaces it; a built-in or variant name is refused (ValueError).
    """
    _check_name(name, "front-end")
    existing = catalog._FRONT_ENDS.get(name)
    if existing is not None and existing.builtin:
        what = "a variant (uno_gym.register_variant)" if catalog.is_variant(name) else "a built-in front-end"
        raise ValueError(f"front-end {name!r} clashes with {what}; built-ins: "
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


class CheckedFrontEnd(FrontEnd):
    """A plugin front-end, checked on its first use in this process (``check_front_end``'s checks but the fit, on its
    first real frame); every attribute of the plugin reads through."""

    def __init__(self, name: str, inner: Any) -> None:
        if not callable(getattr(inner, "predict", None)):
            raise ValueError(f"front-end {name!r}: its factory returned {type(inner).__name__}, "
                             "which has no predict(rgb, depth) method")
        self.name, self._inner = name, inner

    def __getattr__(self, attr: str) -> Any:  # num_classes, device, ... of the plugin
        if attr.startswith("_"):
            raise AttributeError(attr)
        return getattr(self._inner, attr)

    @property
    def max_depth(self) -> float | None:
        return getattr(self._inner, "max_depth", None)

    @property
    def frame_size(self) -> tuple[int, int] | None:
        return getattr(self._inner, "frame_size", None)

    @property
    def class_names(self) -> tuple[str, ...] | None:
        return getattr(self._inner, "class_names", None)

    def predict(self, rgb: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """The plugin's ``predict``; on the first call in this process the contract is checked on that frame
        (ValueError listing every violation)."""
        if self.name in _CHECKED:
            return self._inner.predict(rgb, depth)
        r, d = np.array(rgb), np.array(depth)  # copies: the first call is checked for writing into its inputs too
        out = self._inner.predict(rgb, depth)
        problems = attribute_violations(self)
        problems += output_violations(out, 1 if r.ndim == 3 else r.shape[0], tuple(r.shape[-3:-1]),
                                      getattr(self._inner, "num_classes", None))
        changed = [m for m, given, kept in (("rgb", rgb, r), ("depth", depth, d))
                   if not np.array_equal(np.asarray(given), kept)]
        problems += [f"predict modified its {m} input in place; leave the arrays it is given unchanged (work on a "
                     f"copy: np.array({m}))" for m in changed]
        if not problems:
            problems = behaviour_violations(self._inner, r if r.ndim == 3 else r[0], d if d.ndim == 3 else d[0],
                                            catalog.front_end(self.name).inputs if self.name in catalog.front_ends()
                                            else catalog.MODALITIES, name=self.name)
        raise_violations(self, problems)
        _CHECKED.add(self.name)
        return out


def build_plugin_front_end(name: str, family: str) -> CheckedFrontEnd:
    """Instantiate plugin front-end ``name`` for an environment family: ``factory(family, **kwargs)``."""
    entry = catalog.front_end(name)
    return CheckedFrontEnd(name, resolve_factory(entry.factory)(family, **entry.factory_kwargs))


# ---------------------------------------------------------------------- variants
def register_variant(name: str, *, base: str, **spec: Any) -> None:
    """Register ``name``, a variant of the composed front-end ``base`` with the spec fields of ``spec`` changed
    (``catalog.VARIANT_FIELDS``: ``fusion``, ``calibration``, ``leak``, ``link`` a link type or None, ``link_power``
    k or None for the stored one), e.g. ``register_variant("uno++-k4", base="uno++-gd", link_power=4)``.

    It then works wherever a built-in name does (``load_front_end``, the wrappers, ``--front-ends``, the perception
    tables), outside the default study and the short tables. The study's workers (forkserver or Ray) re-create it:
    registered in a ``--plugins`` module or entry point, by importing that again; anywhere else, from its entry in the
    plugin record (``loaded_modules()``, a ``variant:`` reference that results record too, so ``uno-gym study
    report`` finds it). Values must be JSON (str, bool, numbers, None). Re-registering a variant replaces it; a
    built-in or plugin name is refused (ValueError, as is a spec breaking the catalogue's rules).
    """
    _check_name(name, "front-end")
    if "|" in str(base) or not isinstance(base, str):
        raise ValueError(f"base must be the name of a composed front-end, got {base!r}")
    try:
        json.dumps(spec, allow_nan=False)
    except (TypeError, ValueError) as err:
        raise ValueError(f"variant {name!r}: spec values must be JSON (str, bool, numbers, None), got {spec!r}") from err
    canonical = {k: float(v) if k == "link_power" and isinstance(v, int) and not isinstance(v, bool) else v
                 for k, v in spec.items()}
    catalog.add_variant(name, base, **canonical)
    ref = variant_ref(name, base, canonical)
    _LOADED[:] = [r for r in _LOADED if not (r.startswith(VARIANT_PREFIX) and _variant_name(r) == name)]
    if not _IMPORTING["depth"]:  # a module's variant comes back when the module is imported again
        _LOADED.append(ref)


def variant_ref(name: str, base: str, spec: Mapping[str, Any]) -> str:
    """The plugin-record reference of a variant: ``variant:NAME|base="BASE"|field=value...`` (JSON values, sorted
    fields; no commas, so a comma list of references stays one)."""
    fields = [f"base={json.dumps(base)}", *(f"{k}={json.dumps(spec[k])}" for k in sorted(spec))]
    return VARIANT_PREFIX + "|".join([name, *fields])


def _variant_name(ref: str) -> str:
    return ref[len(VARIANT_PREFIX):].split("|", 1)[0]


def _register_variant_ref(ref: str) -> None:
    """Re-create the variant of a ``variant:`` reference (``variant_ref``)."""
    name, *fields = ref[len(VARIANT_PREFIX):].split("|")
    spec: dict[str, Any] = {}
    for field in fields:
        key, sep, value = field.partition("=")
        try:
            spec[key] = json.loads(value)
        except json.JSONDecodeError:
            sep = ""
        if not sep:
            raise ValueError(f"malformed variant reference {ref!r}: expected variant:NAME|base=\"BASE\"|field=JSON...")
    if "base" not in spec:
        raise ValueError(f"malformed variant reference {ref!r}: it names no base")
    register_variant(name, **spec)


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
    """Remove a plugin front-end, variant or degradation; built-ins stay. Tests: ``registry_scope``."""
    from uno_gym import degrade

    catalog.remove_front_end(name)
    degrade.registry.remove_plugin(name)
    _LOADED[:] = [r for r in _LOADED if not (r.startswith(VARIANT_PREFIX) and _variant_name(r) == name)]


@contextlib.contextmanager
def registry_scope() -> Iterator[None]:
    """Undo, on exit, every registration made inside: the front-end table (plugins, variants), the degradations, the
    fusion rules, the regions, the link types, the plugin record (``loaded_modules``) and the first-use checks; the
    plugin modules ``load_plugins`` imported inside are forgotten (``sys.modules``), so loading one again registers
    it again.

    ``with uno_gym.registry_scope(): uno_gym.register_front_end(...)``: what tests use instead of unregistering."""
    from uno_gym import degrade, fusion
    from uno_gym.conditions import regions

    tables: list[dict] = [catalog._FRONT_ENDS, catalog._VARIANTS, catalog._ENTRY_POINTS, fusion.FUSION_RULES,
                          fusion.SELECTION_RULES, regions.REGIONS, *degrade.registry._PLUGINS.values()]
    links = sys.modules.get("uno_gym.links")  # the link types (their rows and maths), where loaded
    for module, attr in ((catalog, "_LINK_TYPES"), (links, "LINK_MATHS"), (links, "METRIC_DIRECTION")):
        if isinstance(getattr(module, attr, None), dict):
            tables.append(getattr(module, attr))
    saved = [dict(t) for t in tables]
    loaded, checked, modules = list(_LOADED), set(_CHECKED), set(sys.modules)
    try:
        yield
    finally:
        for table, before in zip(tables, saved):
            table.clear()
            table.update(before)
        for ref in _LOADED:
            if ref not in loaded and not ref.startswith(VARIANT_PREFIX):
                for mod in (_module_name(ref), ref.partition(":")[0]):
                    if mod not in modules:
                        sys.modules.pop(mod, None)
        _LOADED[:] = loaded
        _CHECKED.clear()
        _CHECKED.update(checked)


# ---------------------------------------------------------------------- loading
def _module_name(ref: str) -> str:
    """The ``sys.modules`` name of a plugin reference (a ``.py`` file's is derived from its stem)."""
    if ref.endswith(".py"):
        return "uno_gym_plugin_" + "".join(ch if ch.isalnum() else "_" for ch in Path(ref).stem)
    return ref.partition(":")[0]


def _import_plugin(ref: str) -> str:
    """Import one plugin: a module name (``mypkg.fusion``), a ``.py`` file path or a variant (``variant_ref``);
    returns how to find it again (the module name, the file's absolute path, the reference)."""
    if ref.startswith(VARIANT_PREFIX):
        _register_variant_ref(ref)
        return ref
    if ref.endswith(".py"):
        path = Path(ref).resolve()
        if not path.is_file():
            raise ValueError(f"plugin file {ref!r} does not exist")
        name = _module_name(ref)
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
    entry point) or ``.py`` paths, as a comma list or a sequence, and re-create variants from their ``variant:``
    references (``register_variant``; pass those as a sequence). Each is remembered (paths made absolute) so study
    workers, local or Ray, load the same ones and results record them; returns what was loaded."""
    if not modules:
        return ()
    refs = [m.strip() for m in modules.split(",")] if isinstance(modules, str) else [str(m).strip() for m in modules]
    loaded = []
    for ref in refs:
        if not ref:
            continue
        if not ref.endswith(".py") and (moved := catalog.MOVED_MODULES.get(ref.partition(":")[0])):
            ref = moved + ref[len(ref.partition(":")[0]):]  # recorded before the module moved
        if ":" in ref and not ref.endswith(".py") and ref in _LOADED:  # a registering function runs once
            loaded.append(ref)
            continue
        module = not ref.startswith(VARIANT_PREFIX)
        _IMPORTING["depth"] += module
        try:
            key = _import_plugin(ref)
        finally:
            _IMPORTING["depth"] -= module
        loaded.append(key)
        if key not in _LOADED:
            _LOADED.append(key)
    return tuple(loaded)


def loaded_modules() -> tuple[str, ...]:
    """The plugin record of this process, in order: the plugin modules imported through ``load_plugins`` and the
    variants registered outside them (``variant:`` references). Study workers load it; results record it."""
    return tuple(_LOADED)


def plugin_file(ref: str) -> Path | None:
    """The source file of a loaded plugin: a ``.py`` reference's path, else its module's ``__file__`` (the module of
    a ``"module:function"`` reference); None if it has none (a namespace package, a variant)."""
    if ref.startswith(VARIANT_PREFIX):
        return None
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


def _check_fusion_rule(name: str) -> None:
    from uno_gym.fusion import get_fusion_rule

    get_fusion_rule(name)  # ValueError naming the known rules


# The catalogue imports no other project module: what it calls but does not own is installed here.
catalog.install_hook("load_entry_points", load_entry_point_plugins)
catalog.install_hook("check_fusion_rule", _check_fusion_rule)
