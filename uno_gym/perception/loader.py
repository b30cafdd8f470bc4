"""``load_front_end``: the trained perception of an environment, composed into any of the front-ends.

All learned front-ends come from one weights directory: the two SegNet experts, their TempNets, FuseNet,
SSMA, the deviation-ratio statistics and the classic temperatures. The non-learned fusions and UNO are
compositions of the same experts through ``UNOFusion``, never copies. Every front-end remembers what its
networks were trained on (``max_depth``, ``frame_size``, ``class_names``) so the wrappers can refuse an
environment that differs, and runs on a torch ``device`` (outputs come back to the CPU as NumPy).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from uno_gym import catalog
from uno_gym.catalog import Artefact, FrontEndEntry
from uno_gym.fusion import get_fusion_rule
from uno_gym.models.inference import CompiledGraph, FrontEndGraph, FusionGraph, inference_copy, resolve_backend
from uno_gym.preprocess import to_tensors
from uno_gym.uncertainty import CalibrationStats
from uno_gym.uno import UNOFusion

from . import loop_calibration
from .frontend import FrontEnd, check_device
from .loop_calibration import FILE as LOOP_CALIBRATION
from .loop_calibration import LoopCalibration
from .weights import is_shipped, load_models, shipped_dir, verify_sha256

EXPERT_INPUTS = {"rgb": "rgb", "depth": "depth"}
UNO_METRICS = ("temperature", "entropy")


class _Single(torch.nn.Module):
    def __init__(self, kind: str, model: torch.nn.Module) -> None:
        super().__init__()
        self.kind, self.model = kind, model

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor):
        if self.kind in ("fusenet", "ssma"):
            logits = self.model(rgb, depth)
        else:
            logits = self.model(rgb if self.kind == "rgb" else depth)
        return torch.softmax(logits, 1), {}

    def inference_graph(self) -> FusionGraph:
        """The network as a folded inference graph (``uno_gym.models.inference``)."""
        return FusionGraph(single=("rgbd" if self.kind in ("fusenet", "ssma") else self.kind, inference_copy(self.model)))

    def finish_graph(self, outputs) -> tuple[torch.Tensor]:
        return (torch.softmax(outputs[0], 1),)


_MAPS = {0: "batch", 2: "height", 3: "width"}


class _FastPath:
    """A front-end module as one graph (ONNX Runtime or torch): its networks, folded, then its own fusion code
    (``finish_graph``: the same ``uno_fuse`` as the eager path, or the single network's softmax)."""

    def __init__(self, module: torch.nn.Module, backend: str, device: torch.device,
                 frame_size: tuple[int, int] | None) -> None:
        self.module, self.backend = module, backend
        self.delta_names = list(getattr(module, "delta_names", []))
        axes = [_MAPS, {1: "batch"}] if self.delta_names else [_MAPS]
        self.graph = FrontEndGraph(module.inference_graph().to(device), module.finish_graph, axes)
        h, w = frame_size or (64, 64)
        example = (torch.zeros(1, 3, h, w, device=device), torch.zeros(1, 1, h, w, device=device))
        self.compiled = CompiledGraph(self.graph, backend, example)

    def __call__(self, rgb: torch.Tensor, depth: torch.Tensor) -> tuple[torch.Tensor, dict]:
        self.graph.check_inputs(rgb, depth)
        out = self.compiled(rgb, depth)
        return out[0], (dict(zip(self.delta_names, out[1].unbind(0))) if self.delta_names else {})


def _to_numpy(t: torch.Tensor) -> np.ndarray:
    """A result tensor on any device -> float32 NumPy (through the CPU: ``.numpy()`` refuses CUDA tensors)."""
    return t.detach().cpu().numpy().astype(np.float32)


class LearnedFrontEnd(FrontEnd):
    """A front-end over trained networks: ``predict(rgb uint8, depth metres) -> (probs, deltas)`` in NumPy.

    ``max_depth`` (metres mapped to 1) and ``frame_size`` ((h, w) of the training frames, ``None`` if unknown)
    describe the training data; the module runs on ``device`` (moved there here). ``backend`` (one of
    ``uno_gym.models.inference.BACKENDS``): how the networks run. ``"eager"``: ``module`` itself;
    ``"auto"`` (default): the fast path, ONNX Runtime on the CPU when installed, else torch, over batch-norm-folded
    copies of the networks with the fusion in the same graph (faster per frame at small batches: one graph, no
    Python between the networks; measured by ``benchmarks/perception_speed.py``), or eager where a module has no
    inference graph. On random inputs every backend gives the eager probabilities within float rounding
    (``tests/test_fast_inference.py`` holds them to 1e-4), and on rendered frames every path (batch size, backend,
    oneDNN, threads) gives the same fused classes (``benchmarks/backend_agreement.py``; the SegNet pooling switches
    are continuous, ``models/switches.py``).
    ``module`` stays the eager module.
    """

    def __init__(self, name: str, module: torch.nn.Module, num_classes: int, max_depth: float,
                 class_names: tuple[str, ...], frame_size: tuple[int, int] | None = None,
                 device: str | torch.device = "cpu", backend: str = "auto") -> None:
        self.device = check_device(device)
        self.name, self.module, self.num_classes = name, module.eval().to(self.device), num_classes
        self.max_depth, self.class_names = max_depth, class_names
        self.frame_size = None if frame_size is None else (int(frame_size[0]), int(frame_size[1]))
        resolved = resolve_backend(backend, self.device)
        self._fast = None
        if resolved != "eager":
            try:
                if not hasattr(module, "inference_graph"):
                    raise TypeError(f"{type(module).__name__} has no inference graph")
                self._fast = _FastPath(self.module, resolved, self.device, self.frame_size)
            except (TypeError, ValueError) as err:
                if backend != "auto":
                    raise ValueError(f"backend {backend!r} cannot run front-end {name!r}: {err}; "
                                     "use backend='eager'") from err
                resolved = "eager"  # e.g. custom networks or MC-dropout metrics: the module itself
        self.backend = resolved

    @torch.no_grad()
    def predict_tensors(self, rgb: torch.Tensor, depth: torch.Tensor) -> tuple[torch.Tensor, dict]:
        """Model-space inputs (see ``uno_gym.preprocess``) -> (probs tensor, deltas of tensors), on ``device``."""
        rgb, depth = rgb.to(self.device), depth.to(self.device)
        if self._fast is not None:
            return self._fast(rgb, depth)
        return self.module(rgb, depth)

    def predict(self, rgb: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """uint8 RGB and metric depth, (H,W,c) or (B,H,W,c) -> float32 (B,C,H,W) probabilities and (B,) deltas."""
        r, d = to_tensors(rgb, depth, self.max_depth)
        probs, deltas = self.predict_tensors(r, d)
        return _to_numpy(probs), {k: _to_numpy(v) for k, v in deltas.items()}

    def __deepcopy__(self, memo: dict) -> LearnedFrontEnd:
        """Itself: a front-end does not change at inference, and an ONNX Runtime session cannot be copied
        (Gymnasium deep-copies wrapper arguments to record them)."""
        return self

    def __getstate__(self) -> dict:
        """Pickled without the compiled session; ``__setstate__`` rebuilds it (worker processes)."""
        return {**self.__dict__, "_fast": None}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        if self.backend != "eager":
            self._fast = _FastPath(self.module, self.backend, self.device, self.frame_size)

    def __repr__(self) -> str:
        return (f"LearnedFrontEnd({self.name!r}, classes={self.num_classes}, device={str(self.device)!r}, "
                f"backend={self.backend!r})")


def load_loop_calibration(path: Path, num_classes: int, required: bool) -> LoopCalibration | None:
    """``path/calibration_loop.json`` for these experts (None if absent and not ``required``; ValueError if damaged):
    ``loop_calibration.load``, the file's owner."""
    return loop_calibration.load(path, num_classes, required, experts=EXPERT_INPUTS)


def missing_artefacts(front_end: str | FrontEndEntry, loop: LoopCalibration | None,
                      link_power: float | None = None) -> tuple[Artefact, ...]:
    """What ``front_end`` reads from ``calibration_loop.json`` that ``loop`` lacks (everything there without it);
    ``link_power`` overrides its stored k."""
    entry = front_end if isinstance(front_end, FrontEndEntry) else catalog.front_end(front_end)
    return tuple(a for a in entry.artefacts(link_power)
                 if a.file == LOOP_CALIBRATION and (loop is None or not loop.has(a)))


def available(front_end: str | FrontEndEntry, loop: LoopCalibration | None) -> bool:
    """Whether a composed front-end can be built from weights whose loop calibration is ``loop`` (None: absent)."""
    return not missing_artefacts(front_end, loop)


def compose(name: str | FrontEndEntry, models: dict[str, torch.nn.Module], stats: CalibrationStats | None,
            temperatures: dict, metrics: tuple[str, ...] = UNO_METRICS, loop: LoopCalibration | None = None,
            link_power: float | None = None) -> torch.nn.Module:
    """The torch module of front-end ``name`` (rgb, depth) -> (probs, deltas) from trained parts, as its catalogue
    entry says.

    A front-end that reads side information (``privileged-switch``) gets the module of its fusion rule, what it runs
    where the side information decides nothing (``load_front_end`` wraps it).
    ``loop``: the in-loop statistics and the links' k the loop-calibrated entries need; ``link_power`` overrides the
    entry's k (choosing it on validation degradations)."""
    entry = name if isinstance(name, FrontEndEntry) else catalog.front_end(name)  # an entry: a one-off variant
    name = entry.name
    if not entry.builtin or entry.kind == "oracle":
        raise ValueError(f"front-end {name!r} is not composed from weights; composed ones: "
                         f"{', '.join(catalog.composed_front_ends())}")
    if entry.network:
        return _Single(entry.network, models[entry.network])
    calibration = catalog.CALIBRATIONS[entry.calibration]
    if entry.calibration == "loop" and loop is None:
        raise ValueError(f"front-end {name!r} needs the loop calibration ({LOOP_CALIBRATION}; "
                         f"`{calibration.reads.writer}` writes it)")
    missing = missing_artefacts(entry, loop, link_power)
    if missing:
        raise ValueError(f"front-end {name!r} needs {missing[0]} (`{missing[0].writer}` writes it)")
    rule = get_fusion_rule(entry.fusion)  # ValueError naming the known rules
    if calibration.reads is not None and calibration.reads.value == "local":
        return _region(entry, models, loop, link_power)
    kind = entry.link_type
    if kind is not None and not rule.links:
        raise ValueError(f"front-end {name!r}: a link needs a fusion rule with link probabilities "
                         f"({', '.join(n for n, r in _rules().items() if r.links)}), got {entry.fusion!r}")
    k = 0.0
    if kind is not None:
        k = float(link_power if link_power is not None else
                  entry.link.power if entry.link.power is not None else loop.power(kind))
    experts = {e: models[e] for e in EXPERT_INPUTS}
    deviation = calibration.deviation
    return UNOFusion(
        experts, EXPERT_INPUTS,
        tempnets={"rgb": models["tempnet_rgb"], "depth": models["tempnet_depth"]} if deviation else None,
        stats=(loop.stats if entry.calibration == "loop" else stats) if deviation else None,
        leak=models["ssma"] if entry.leak else None,
        metrics=metrics if deviation else (),
        fusion=entry.fusion,
        temperatures={e: temperatures[e] for e in EXPERT_INPUTS} if entry.calibration == "temperature" else None,
        link_power=k,
        **({} if kind is None else {"link": kind.name, "link_statistics": loop.statistics(kind) if k else None}),
    ).eval()  # the link type's maths is uno_gym.links'; k = 0: no link, so no statistics read


def _region(entry: FrontEndEntry, models: dict[str, torch.nn.Module], loop: LoopCalibration,
            link_power: float | None = None) -> torch.nn.Module:
    """A region front-end (a local calibration): δ maps from the local statistics over the calibration's metrics,
    Noisy-Or or the switch per pixel (``uno_gym.region``), with the calibration's relative link per pixel if it has
    one (``link_power`` overrides its stored k: choosing it on validation frames)."""
    from uno_gym.region import REGION_RULES, RegionFusion

    calibration = catalog.CALIBRATIONS[entry.calibration]
    if entry.fusion not in REGION_RULES or entry.link is not None:
        raise ValueError(f"front-end {entry.name!r}: local calibration takes a fusion rule of {list(REGION_RULES)} "
                         f"and no link; got fusion {entry.fusion!r}, link {entry.link}")
    return RegionFusion({e: models[e] for e in EXPERT_INPUTS}, EXPERT_INPUTS,
                        {e: models[f"tempnet_{e}"] for e in EXPERT_INPUTS}, loop.get(calibration.reads.key),
                        rule=entry.fusion, leak=models["ssma"] if entry.leak else None,
                        metrics=calibration.local_metrics,
                        link_power=(0.0 if calibration.local_link is None else float(
                            link_power if link_power is not None else loop.get(calibration.local_link.key)))).eval()


def _rules() -> dict:
    from uno_gym.fusion import FUSION_RULES

    return FUSION_RULES


def _frame_size(manifest: dict) -> tuple[int, int] | None:
    data = manifest.get("data")
    if isinstance(data, dict) and "height" in data and "width" in data:
        return int(data["height"]), int(data["width"])
    return None


def load_front_end(name: str, env: str = "Drive", weights: str | Path | None = None,
                   device: str | torch.device = "cpu", backend: str = "auto",
                   link_power: float | None = None, **overrides: Any) -> LearnedFrontEnd:
    """A shipped (or ``weights``-directory) perception front-end by name, on torch ``device``.

    Names: rgb, depth, softmult, softmult_t, noisyor, noisyor_t, fusenet, ssma, uno, uno++, and any front-end
    registered with ``uno_gym.register_front_end`` (built by its factory; ``weights`` and ``device`` unused).
    ``env``: "Drive" or "Navigate" (or the full env id). ``weights``: a directory written by
    ``uno-gym perception train`` (its files are checked against the manifest's sha256 records).
    ``device``: "cpu" (default), "cuda", "cuda:N", "mps", "auto"; outputs are NumPy either way.
    ``backend``: "auto" (default: the fast path, ONNX Runtime on the CPU if installed, else torch, over
    batch-norm-folded networks), "eager" (the trained modules as they are), "onnxruntime" or "torch"; see
    ``LearnedFrontEnd``.
    ``link_power``: overrides the stored k of a ``-cl`` / ``-gd`` front-end (candidates while choosing it).
    ``overrides``: other spec fields of a composed front-end for this load only (``catalog.VARIANT_FIELDS``:
    ``fusion``, ``calibration``, ``leak``, ``link``), e.g. ``load_front_end("uno++", calibration="loop")``; nothing
    is registered and the front-end keeps its name (``uno_gym.register_variant`` names one for the studies).
    Unknown names, environments, devices, backends, spec fields and missing or damaged files raise ValueError.
    """
    entry = catalog.front_end(name)  # ValueError naming the valid ones
    if overrides:
        unknown = sorted(set(overrides) - set(catalog.VARIANT_FIELDS))
        if unknown:
            raise ValueError(f"load_front_end: unknown keyword arguments {unknown}; spec fields: "
                             f"{', '.join(catalog.VARIANT_FIELDS)}")
        entry = catalog.derive_front_end(entry, **overrides)  # ValueError for a plugin, the oracle or a broken spec
    if entry.kind == "plugin":
        from uno_gym.plugins import build_plugin_front_end

        return build_plugin_front_end(name, catalog.env_family(env))
    if entry.kind == "oracle":
        raise ValueError(f"front-end {name!r} reads ground truth: use OracleFrontEnd (the wrappers do); learned ones: "
                         f"{', '.join(n for n in catalog.perceiving_front_ends())}")
    dev = check_device(device)  # before any loading
    resolve_backend(backend, dev)
    if weights is None:
        path = shipped_dir(env)
    else:
        path = Path(weights)
        if not path.is_dir():
            raise ValueError(f"no perception weights at {path}: not a directory (pass a directory written by "
                             "`uno-gym perception train`, or weights=None for the shipped ones)")
    models, manifest = load_models(path)
    num_classes = len(manifest["class_names"])
    calibration = path / "calibration.json"
    if not calibration.is_file():
        raise ValueError(f"calibration file {calibration} is missing")
    try:
        stats = CalibrationStats.load(calibration, experts=list(EXPERT_INPUTS), num_classes=num_classes)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError) as err:
        raise ValueError(f"corrupted calibration file {calibration}: {err!r}") from err
    loop = None
    if any(a.file == LOOP_CALIBRATION for a in entry.artefacts(link_power)):
        if not (path / LOOP_CALIBRATION).is_file():
            raise ValueError(f"{path / LOOP_CALIBRATION} is missing: front-end {name!r} needs it "
                             f"(`uno-gym calibrate loop ENV --data DATA --out {path}`)")
        verify_sha256(path, manifest, [LOOP_CALIBRATION], required=is_shipped(path))
        loop = load_loop_calibration(path, num_classes, required=True)
    if "degraded" in entry.reads:  # the privileged switch: the two experts, told where the sensors are degraded
        from .reference import PrivilegedSwitch

        experts = {m: LearnedFrontEnd(m, compose(m, models, stats, manifest["temperatures"]), num_classes,
                                      float(manifest["max_depth"]), tuple(manifest["class_names"]),
                                      frame_size=_frame_size(manifest), device=dev, backend=backend)
                   for m in EXPERT_INPUTS}
        return PrivilegedSwitch(name, experts, entry.fusion)
    module = compose(entry, models, stats, manifest["temperatures"], loop=loop, link_power=link_power)
    return LearnedFrontEnd(name, module, num_classes, float(manifest["max_depth"]), tuple(manifest["class_names"]),
                           frame_size=_frame_size(manifest), device=dev, backend=backend)
