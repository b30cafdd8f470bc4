"""``load_front_end``: the trained perception of an environment, composed into any of the front-ends.

All learned front-ends come from one weights directory: the two SegNet experts, their TempNets, FuseNet,
SSMA, the deviation-ratio statistics and the classic temperatures. The non-learned fusions and UNO are
compositions of the same experts through ``UNOFusion``, never copies.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from uno_gym.preprocess import to_tensors
from uno_gym.uncertainty import CalibrationStats
from uno_gym.uno import UNOFusion

from .frontend import FRONT_END_NAMES
from .weights import load_models, shipped_dir

EXPERT_INPUTS = {"rgb": "rgb", "depth": "depth"}
UNO_METRICS = ("temperature", "entropy")


@dataclass(frozen=True)
class FrontEndSpec:
    """How a named front-end is composed from the trained parts."""

    single: str | None = None
    """A single network whose softmax is the output (rgb, depth, fusenet, ssma)."""
    fusion: str = "noisy_or"
    """Fusion rule over the two modality experts."""
    scaled: bool = False
    """Classic scalar temperature scaling of each expert (the (T) baselines)."""
    uncertainty: bool = False
    """Deviation-ratio calibration from TempNet + entropy (UNO)."""
    leak: bool = False
    """SSMA as the Noisy-Or leak expert (UNO++)."""


SPECS: dict[str, FrontEndSpec] = {
    "rgb": FrontEndSpec(single="rgb"),
    "depth": FrontEndSpec(single="depth"),
    "fusenet": FrontEndSpec(single="fusenet"),
    "ssma": FrontEndSpec(single="ssma"),
    "softmult": FrontEndSpec(fusion="soft_mult"),
    "softmult_t": FrontEndSpec(fusion="soft_mult", scaled=True),
    "noisyor": FrontEndSpec(),
    "noisyor_t": FrontEndSpec(scaled=True),
    "uno": FrontEndSpec(uncertainty=True),
    "uno++": FrontEndSpec(uncertainty=True, leak=True),
}
if set(SPECS) != set(FRONT_END_NAMES):  # the name list and this table must agree
    raise ImportError(f"front-end specs {sorted(SPECS)} differ from FRONT_END_NAMES {sorted(FRONT_END_NAMES)}")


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


class LearnedFrontEnd:
    """A front-end over trained networks: ``predict(rgb uint8, depth metres) -> (probs, deltas)`` in NumPy."""

    def __init__(self, name: str, module: torch.nn.Module, num_classes: int, max_depth: float,
                 class_names: tuple[str, ...]) -> None:
        self.name, self.module, self.num_classes = name, module.eval(), num_classes
        self.max_depth, self.class_names = max_depth, class_names

    @torch.no_grad()
    def predict_tensors(self, rgb: torch.Tensor, depth: torch.Tensor) -> tuple[torch.Tensor, dict]:
        """Model-space inputs (see ``uno_gym.preprocess``) -> (probs tensor, deltas of tensors)."""
        return self.module(rgb, depth)

    def predict(self, rgb: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        r, d = to_tensors(rgb, depth, self.max_depth)
        probs, deltas = self.predict_tensors(r, d)
        return probs.numpy().astype(np.float32), {k: v.numpy().astype(np.float32) for k, v in deltas.items()}

    def __repr__(self) -> str:
        return f"LearnedFrontEnd({self.name!r}, classes={self.num_classes})"


def compose(name: str, models: dict[str, torch.nn.Module], stats: CalibrationStats | None, temperatures: dict,
            metrics: tuple[str, ...] = UNO_METRICS) -> torch.nn.Module:
    """The torch module of front-end ``name`` (rgb, depth) -> (probs, deltas) from trained parts."""
    spec = SPECS[name]
    if spec.single:
        return _Single(spec.single, models[spec.single])
    experts = {k: models[k] for k in EXPERT_INPUTS}
    return UNOFusion(
        experts, EXPERT_INPUTS,
        tempnets={"rgb": models["tempnet_rgb"], "depth": models["tempnet_depth"]} if spec.uncertainty else None,
        stats=stats if spec.uncertainty else None,
        leak=models["ssma"] if spec.leak else None,
        metrics=metrics if spec.uncertainty else (),
        fusion=spec.fusion,
        temperatures={k: temperatures[k] for k in EXPERT_INPUTS} if spec.scaled else None,
    ).eval()


def load_front_end(name: str, env: str = "Drive", weights: str | Path | None = None) -> LearnedFrontEnd:
    """A shipped (or ``weights``-directory) perception front-end by name.

    Names: rgb, depth, softmult, softmult_t, noisyor, noisyor_t, fusenet, ssma, uno, uno++.
    ``env``: "Drive" or "Navigate" (or the full env id). Unknown names raise ValueError.
    """
    if name not in SPECS:
        raise ValueError(f"unknown front-end {name!r}; valid: {list(SPECS)} (and 'oracle' in the wrapper)")
    path = Path(weights) if weights is not None else shipped_dir(env)
    models, manifest = load_models(path)
    num_classes = len(manifest["class_names"])
    stats = CalibrationStats.load(path / "calibration.json", experts=list(EXPERT_INPUTS), num_classes=num_classes)
    module = compose(name, models, stats, manifest["temperatures"])
    return LearnedFrontEnd(name, module, num_classes, float(manifest["max_depth"]), tuple(manifest["class_names"]))
