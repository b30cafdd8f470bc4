"""One pass of the experts over a stack of frames: what the in-loop calibration and diagnosis jobs measure per frame.

``expert_pass`` batches uint8 RGB and metric depth frames, turns each batch into the experts' inputs (``to_tensors``,
with the weights' ``max_depth``), runs every expert of ``EXPERT_INPUTS`` once (no gradients) and hands the batch to a
``measure`` callback, whose per-frame arrays it concatenates. The jobs differ only in what they measure: the
entropy and TempNet temperature of each expert (``calibrate loop``, ``inspect diagnose``), δ and the peak-region
entropy (``inspect delta-profile``), the experts' disagreement (``calibrate consistency``)."""

from __future__ import annotations

from collections.abc import Callable, Hashable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from uno_gym.preprocess import to_tensors

from .loader import EXPERT_INPUTS, UNO_METRICS


@dataclass(frozen=True)
class ExpertBatch:
    """One batch of frames through the experts."""

    inputs: dict[str, torch.Tensor]
    """Expert -> its input ``(B, c, H, W)``."""
    logits: dict[str, torch.Tensor]
    """Expert -> its logits ``(B, C, H, W)``, in ``EXPERT_INPUTS`` order."""
    models: Mapping[str, torch.nn.Module]
    """The networks of the weights (``load_models``): the TempNets too (``tempnet_<expert>``)."""


def expert_pass(models: Mapping[str, torch.nn.Module], manifest: dict, rgb: np.ndarray, depth: np.ndarray,
                measure: Callable[[ExpertBatch], Mapping[Hashable, np.ndarray]],
                batch: int = 50) -> dict[Hashable, np.ndarray]:
    """``measure`` of every batch of ``batch`` frames (uint8 RGB ``(N, H, W, 3)``, metric depth ``(N, H, W, 1)``),
    concatenated per key in the order ``measure`` first returns them; the networks ``models`` and ``manifest`` of
    one weights directory (``load_models``)."""
    max_depth = float(manifest["max_depth"])
    out: dict[Hashable, list[np.ndarray]] = {}
    with torch.no_grad():
        for i in range(0, len(rgb), batch):
            r, d = to_tensors(rgb[i : i + batch], depth[i : i + batch].astype(np.float32), max_depth)
            streams = {"rgb": r, "depth": d}
            inputs = {name: streams[m] for name, m in EXPERT_INPUTS.items()}
            logits = {name: models[name](x) for name, x in inputs.items()}
            for key, value in measure(ExpertBatch(inputs, logits, models)).items():
                out.setdefault(key, []).append(value)
    return {k: np.concatenate(v) for k, v in out.items()}


def expert_metrics(weights: str | Path, rgb: np.ndarray, depth: np.ndarray,
                   batch: int = 50) -> dict[str, dict[str, np.ndarray]]:
    """Expert -> metric -> per-image values ``(N,)`` of the entropy and TempNet temperature UNO uses
    (``per_image_metrics``), on uint8 RGB and metric depth frames (in batches of ``batch``), with the networks of
    ``weights`` (and their ``max_depth``)."""
    from uno_gym.uno import per_image_metrics

    from .weights import load_models

    models, manifest = load_models(weights)

    def measure(b: ExpertBatch) -> dict[tuple[str, str], np.ndarray]:
        return {(expert, m): v.numpy() for expert, x in b.inputs.items()
                for m, v in per_image_metrics(models[expert], models[f"tempnet_{expert}"], x, UNO_METRICS,
                                              logits=b.logits[expert]).items()}

    out: dict[str, dict[str, np.ndarray]] = {}
    for (expert, m), v in expert_pass(models, manifest, rgb, depth, measure, batch).items():
        out.setdefault(expert, {})[m] = v
    return out
