"""A fusion written in torch, as a uno-gym plugin: the shipped RGB and depth experts, one preprocessing per frame.

The experts run on model-space tensors (``LearnedFrontEnd.predict_tensors``): each frame is turned into tensors
once (``uno_gym.preprocess.to_tensors``), both experts read the same tensors, and the fusion is a
``torch.nn.Module`` over their probabilities on the experts' device. Only the fused map comes back as NumPy.

    uno-gym evaluate uno_gym/Drive-v0 --plugins examples/torch_fusion.py \
        --front-ends torch_fusion,uno++ --conditions fog_0,blackout --seeds 1000
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

import uno_gym
from uno_gym.perception import load_front_end
from uno_gym.preprocess import to_tensors

EXPERTS = ("rgb", "depth")


class ConfidenceWeightedProduct(torch.nn.Module):
    """Per pixel, the product of the experts' distributions, each raised to its confidence: one minus its normalised
    entropy (at least ``floor``). A confident expert dominates the pixel; an unsure one fades towards uniform."""

    def __init__(self, floor: float = 0.05) -> None:
        super().__init__()
        self.floor = float(floor)

    def forward(self, probs: Sequence[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """Experts' probabilities, each (B,C,H,W) -> fused probabilities (B,C,H,W) and each expert's mean
        confidence (E,B) in [0, 1]."""
        stacked = torch.stack(list(probs))  # E,B,C,H,W
        log_p = stacked.clamp_min(1e-8).log()
        entropy = -(stacked * log_p).sum(dim=2, keepdim=True) / math.log(stacked.shape[2])
        confidence = (1.0 - entropy).clamp(self.floor, 1.0)  # E,B,1,H,W
        fused = torch.softmax((confidence * log_p).sum(dim=0), dim=1)
        return fused, confidence.mean(dim=(2, 3, 4))


class TorchFusion(uno_gym.FrontEnd):
    """The ``FrontEnd`` of the plugin: ``factory(env_family, device=...)``."""

    def __init__(self, env_family: str, device: str = "cpu", floor: float = 0.05) -> None:
        self.experts = {m: load_front_end(m, env=env_family, device=device) for m in EXPERTS}
        first = self.experts["rgb"]
        # the wrapper checks these against the environment, as for the built-in front-ends
        self.num_classes, self.max_depth, self.frame_size = first.num_classes, first.max_depth, first.frame_size
        self.class_names, self.device = first.class_names, first.device
        self.fusion = ConfidenceWeightedProduct(floor).to(self.device).eval()

    @torch.no_grad()
    def predict(self, rgb: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        r, d = to_tensors(rgb, depth, self.max_depth)  # once per frame, for both experts
        r, d = r.to(self.device), d.to(self.device)
        probs = [fe.predict_tensors(r, d)[0] for fe in self.experts.values()]
        fused, confidence = self.fusion(probs)
        return (fused.cpu().numpy().astype(np.float32),
                {f"{m}_confidence": c.cpu().numpy().astype(np.float32) for m, c in zip(self.experts, confidence)})


uno_gym.register_front_end("torch_fusion", TorchFusion, inputs=EXPERTS, kwargs={"device": "cpu"})
