"""Fusion by region: UNO with a δ map per expert (``uno_gym.local_uncertainty``) instead of one δ per frame.

``region_fuse`` is the maths: each expert's logits are scaled pixel by pixel by its δ map, ``softmax(z · δ)``, the
leak expert by the pixel-wise minimum of the experts' maps, then Noisy-Or per pixel (the paper's rule, localised);
with the ``delta_switch`` rule each pixel takes the softmax of the expert with the higher δ there instead (the
region switch, the comparator that picks where the method combines). With a link power k > 0 the Noisy-Or also
weights each expert per pixel by the relative link ``(δ_e / max_j δ_j)^k`` (``uno_gym.links``), so where one sensor
is clearly the more trusted the other leaves the product instead of adding flattened evidence, while pixels where
the two are trusted alike fuse as the paper does. ``RegionFusion`` runs the networks (eager, or
as one fast-path graph with TempNet maps) and reports each expert's frame-mean δ as its ``deltas``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from torch import nn

from .fusion import combine_delta_switch, get_fusion_rule
from .links import relative_weights
from .local_uncertainty import INPUT_METRICS, LOCAL_METRICS, LocalDelta, LocalStats, entropy_map, input_contrast_map
from .models.inference import FusionGraph, inference_copy

REGION_RULES: tuple[str, ...] = ("noisy_or", "delta_switch")
"""Rules a region front-end takes: Noisy-Or per pixel with local δ, or the per-pixel switch by local δ."""
SWITCH_MARGIN = 1e-3
"""The region switch leaves the first expert only where another's δ is higher by more than this: where both are
healthy their upsampled maps equal 1 up to rounding (0.99999994 against 1), and a bare argmax would flip pixels
between arithmetic paths."""


def local_maps(logits: torch.Tensor, temperature: torch.Tensor, metrics: Sequence[str],
               contrast: torch.Tensor | None = None) -> torch.Tensor:
    """Stacked per-pixel metric maps ``(E, M, B, H, W)`` from logits ``(E, B, C, H, W)``, TempNet maps
    ``(E, B, H, W)`` and (for ``input_contrast``) each expert's input contrast ``(E, B, H, W)``, in ``metrics``
    order."""
    by_name = {"temperature": lambda: temperature, "entropy": lambda: entropy_map(logits), "input_contrast":
               lambda: contrast}
    maps = [by_name[m]() for m in metrics]
    if any(m is None for m in maps):
        raise ValueError(f"local metrics {list(metrics)} need the experts' input contrast maps")
    return torch.stack(maps, dim=1)


def region_fuse(logits: torch.Tensor, delta: torch.Tensor, leak_logits: torch.Tensor | None = None,
                rule: str = "noisy_or", link_power: float = 0.0) -> torch.Tensor:
    """Fused probabilities ``(B, C, H, W)`` from expert logits ``(E, B, C, H, W)`` and δ maps ``(E, B, H, W)``.

    ``noisy_or``: Noisy-Or over ``softmax(z_e · δ_e)`` per pixel (and the leak's ``softmax(z · min_e δ_e)``), each
    modality expert weighted by its relative link ``(δ_e / max_j δ_j)^k`` where ``link_power`` k > 0 (the leak is
    not linked: its min δ already scales it, and in distribution it carries most of the evidence);
    ``delta_switch``: per pixel, the softmax of the expert with the highest δ (within ``SWITCH_MARGIN``: the
    first), no leak, no link."""
    if rule not in REGION_RULES:
        raise ValueError(f"unknown region rule {rule!r}; valid: {list(REGION_RULES)}")
    if not link_power >= 0:
        raise ValueError(f"link_power must be >= 0, got {link_power}")
    fusion = get_fusion_rule(rule)
    if fusion.by_delta:
        if leak_logits is not None:
            raise ValueError("the region switch picks one modality expert per pixel; it takes no leak expert")
        if link_power:
            raise ValueError("the region switch picks one expert per pixel; a link weights a Noisy-Or (link_power 0)")
        return combine_delta_switch(list(torch.softmax(logits, dim=2).unbind(0)), delta, SWITCH_MARGIN)
    inputs = list(torch.softmax(logits * delta.unsqueeze(2), dim=2).unbind(0))
    leak_delta = None
    if leak_logits is not None:
        leak_delta = delta.amin(dim=0)
        inputs.append(torch.softmax(leak_logits * leak_delta.unsqueeze(1), dim=1))
    if link_power:  # the modality experts only: the leak is already scaled by their min δ
        power = torch.full(delta.shape[1:], float(link_power), dtype=delta.dtype)
        weights = relative_weights(delta, None, power, None)  # (E, B, H, W)
        inputs = [p * w.unsqueeze(1) for p, w in zip(inputs, weights.unbind(0))] + inputs[len(weights):]
    return fusion.combine(inputs)


class RegionFusion(nn.Module):
    """Modality experts with TempNets, local statistics and an optional leak: ``(rgb, depth) -> (probs, deltas)``.

    ``experts``: name -> segmentation model; ``inputs``: name -> ``"rgb"`` / ``"depth"``; ``tempnets``: name ->
    TempNet; ``stats``: the local statistics (``LocalStats``, one patch size); ``rule``: one of ``REGION_RULES``;
    ``leak``: an RGB-D model (Noisy-Or only); ``metrics``: the local metrics δ min-combines (the paper's two, and
    optionally ``input_contrast``); ``link_power``: the relative link's k per pixel (Noisy-Or only; 0: none).
    ``deltas`` are each expert's frame-mean δ ``(B,)``, in [0, 1].

    The networks' outputs (``run_networks``, or the fast path's ``inference_graph``) are one tuple: the experts'
    stacked logits, their TempNet maps, their input contrast maps (with ``input_contrast``), the leak's logits (with
    a leak); ``finish_graph`` and ``delta_maps`` read that tuple.
    """

    def __init__(self, experts: Mapping[str, nn.Module], inputs: Mapping[str, str], tempnets: Mapping[str, nn.Module],
                 stats: LocalStats, rule: str = "noisy_or", leak: nn.Module | None = None,
                 metrics: Sequence[str] = LOCAL_METRICS, link_power: float = 0.0) -> None:
        super().__init__()
        if rule not in REGION_RULES:
            raise ValueError(f"unknown region rule {rule!r}; valid: {list(REGION_RULES)}")
        if not experts:
            raise ValueError("RegionFusion needs at least one modality expert")
        missing = [n for n in experts if n not in tempnets]
        if missing:
            raise ValueError(f"the local temperature needs a TempNet for expert(s) {missing}")
        metrics = tuple(metrics)
        if metrics not in (LOCAL_METRICS, LOCAL_METRICS + INPUT_METRICS):
            raise ValueError(f"a region front-end reads the local metrics {list(LOCAL_METRICS)}, optionally with "
                             f"{list(INPUT_METRICS)}; got {list(metrics)}")
        if rule == "delta_switch" and leak is not None:
            raise ValueError("the region switch picks one modality expert per pixel; it takes no leak expert")
        if not float(link_power) >= 0 or (rule == "delta_switch" and link_power):
            raise ValueError(f"link_power must be >= 0, and 0 for the region switch; got {link_power} with {rule!r}")
        self.link_power = float(link_power)
        self.experts = nn.ModuleDict(dict(experts))
        self.inputs = {n: inputs[n] for n in experts}
        self.tempnets = nn.ModuleDict({n: tempnets[n] for n in experts})
        self.leak, self.rule, self.metrics = leak, rule, metrics
        self.uses_input = "input_contrast" in metrics
        self._delta = LocalDelta(stats, list(experts), metrics)  # ValueError naming what has no statistics
        self.stats = self._delta.stats

    @property
    def delta_names(self) -> list[str]:
        """Names of ``forward``'s δ, in order: the modality experts."""
        return list(self.experts)

    def _split(self, outputs: Sequence[torch.Tensor | None]) -> tuple:
        it = iter(outputs)
        logits, temperature = next(it), next(it)
        contrast = next(it) if self.uses_input else None
        leak = next(it) if self.leak is not None else None
        return logits, temperature, contrast, leak

    def delta_maps(self, outputs: Sequence[torch.Tensor]) -> torch.Tensor:
        """δ maps ``(E, B, H, W)`` from the networks' outputs (``run_networks`` or the fast path's graph)."""
        logits, temperature, contrast, _ = self._split(outputs)
        return self._delta(local_maps(logits, temperature, self.metrics, contrast))

    def run_networks(self, rgb: torch.Tensor, depth: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """The networks' outputs, laid out as the fast path's graph gives them (the class docstring), for ``forward``
        and the jobs that fuse one pass several ways."""
        x = {"rgb": rgb, "depth": depth}
        out = [torch.stack([self.experts[n](x[m]) for n, m in self.inputs.items()]),
               torch.stack([self.tempnets[n](x[m])[:, 0] for n, m in self.inputs.items()])]
        if self.uses_input:
            out.append(torch.stack([input_contrast_map(x[m]) for m in self.inputs.values()]))
        if self.leak is not None:
            out.append(self.leak(rgb, depth))
        return tuple(out)

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Fused probabilities ``(B, C, H, W)`` and each expert's frame-mean δ ``(B,)``."""
        fused, delta = self.finish_graph(self.run_networks(rgb, depth))
        return fused, dict(zip(self.delta_names, delta.unbind(0)))

    def inference_graph(self) -> FusionGraph:
        """The networks as one graph of folded copies, the TempNets giving their maps (``finish_graph`` fuses)."""
        experts = [(self.inputs[n], inference_copy(e)) for n, e in self.experts.items()]
        tempnets = [inference_copy(self.tempnets[n]) for n in self.experts]
        leak = None if self.leak is None else inference_copy(self.leak)
        return FusionGraph(experts, tempnets, leak, tempnet_maps=True,
                           input_maps=input_contrast_map if self.uses_input else None)

    def finish_graph(self, outputs: Sequence[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """The networks' outputs -> fused probabilities and frame-mean δ ``(E, B)``: ``forward``'s maths."""
        logits, _, _, leak = self._split(outputs)
        delta = self.delta_maps(outputs)
        return region_fuse(logits, delta, leak, self.rule, self.link_power), delta.mean(dim=(-2, -1))
