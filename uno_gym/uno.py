"""UNO: uncertainty-aware Noisy-Or fusion of per-modality segmentation experts (paper §III).

Per expert: logits, per-image uncertainty metrics, deviation ratios against in-distribution statistics,
``δ_min`` = their minimum, calibrated probabilities ``softmax(logits · δ_min)``; a multimodal leak
expert is scaled by the minimum of the modality experts' ``δ_min``; then Noisy-Or (or another rule).

The same module composes the non-learned baselines: without statistics (or with no metrics) δ = 1,
giving plain NoisyOr / SoftMult; fixed per-expert ``temperatures`` give NoisyOr(T) / SoftMult(T) with
classic scaling ``softmax(logits / T)``. A Noisy-Or link (not in the paper) weights each expert by a link
probability from δ; its maths is ``uno_gym.links``', by link type, never this module's. Call ``.eval()`` first:
experts should run deterministically.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import torch
from torch import nn

from . import links
from .fusion import get_fusion_rule
from .models.inference import FusionGraph, inference_copy
from .models.segnet import mc_dropout_samples
from .uncertainty import (
    MC_METRICS,
    METRIC_DIRECTION,
    CalibrationStats,
    DeltaCalibrator,
    image_mean,
    mean_entropy,
    mean_entropy_with_probs,
    mutual_information,
    predictive_entropy,
)

MODALITIES = ("rgb", "depth")
LEAK = "leak"
"""Name of the multimodal leak expert in ``deltas``, ``temperatures`` and ``drop``."""


def _check_metrics(metrics: Sequence[str]) -> tuple[str, ...]:
    known = sorted(set(METRIC_DIRECTION) - links.statistic_metrics())  # a link's statistic is no expert's uncertainty
    unknown = [m for m in metrics if m not in known]
    if unknown:
        raise ValueError(f"unknown uncertainty metric(s) {unknown}; known: {known}")
    return tuple(dict.fromkeys(metrics))


def per_image_metrics(
    expert: nn.Module,
    tempnet: nn.Module | None,
    x: torch.Tensor,
    metrics: Sequence[str],
    mc_samples: int = 8,
    logits: torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """Per-image means ``(B,)`` of the requested uncertainty ``metrics`` of ``expert`` on input ``x``.

    ``"temperature"`` needs ``tempnet`` (ValueError otherwise); ``"entropy"`` uses ``logits`` if given
    (saves a pass); MC-dropout samples are drawn only if ``predictive_entropy`` or
    ``mutual_information`` is requested (``mc_samples`` passes, batched).
    """
    metrics = _check_metrics(metrics)
    out: dict[str, torch.Tensor] = {}
    if "temperature" in metrics:
        if tempnet is None:
            raise ValueError("metric 'temperature' needs a TempNet for this expert; none was given")
        out["temperature"] = image_mean(tempnet(x))
    if "entropy" in metrics:
        out["entropy"] = mean_entropy(expert(x) if logits is None else logits)
    if MC_METRICS.intersection(metrics):
        sampler = getattr(expert, "mc_samples", None)
        samples = sampler(x, mc_samples) if callable(sampler) else mc_dropout_samples(expert, x, mc_samples)
        if "predictive_entropy" in metrics:
            out["predictive_entropy"] = image_mean(predictive_entropy(samples))
        if "mutual_information" in metrics:
            out["mutual_information"] = image_mean(mutual_information(samples))
    return out


def _scaled_softmax(logits: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """``softmax(logits · scale)`` over classes (dim -3), ``scale`` one value per leading index."""
    return torch.softmax(logits * scale[..., None, None, None], dim=-3)


def uno_fuse(
    logits: torch.Tensor,
    metric_values: Mapping[str, torch.Tensor],
    calibrator: DeltaCalibrator | None = None,
    leak_logits: torch.Tensor | None = None,
    inv_temperature: torch.Tensor | None = None,
    rule: str = "noisy_or",
    link_power: float = 0.0,
    link: str = "absolute",
    link_calibrator: DeltaCalibrator | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """UNO's own work in one branch-free pass: entropy, δ_min, ``softmax(logits · δ / T)`` and the fusion.

    ``logits``: stacked modality experts ``(E, B, C, H, W)``; ``metric_values``: metric -> per-image values
    ``(E, B)`` for the calibrator's metrics (entropy is computed here, from one log-softmax, unless given);
    ``calibrator``: δ from cached float32 statistics (None: δ = 1); ``leak_logits`` ``(B, C, H, W)``: the
    leak expert, scaled by the min of the experts' δ; ``inv_temperature``: ``(E[+1],)`` classic 1/T per
    expert (leak last); ``link_power`` k > 0 (Noisy-Or only; not in the paper, the ``-cl``, ``-gd`` and ``-gdc``
    front-ends): each expert's probabilities are also weighted by its link probability in the Noisy-Or, computed
    by link type ``link`` (``uno_gym.links``: ``"absolute"`` δ^k, ``"relative"``, ``"consistency"``, or a
    registered one) from δ, k and, for a type that reads statistics, the deviation ratio of its statistic on these
    logits (``link_calibrator``, from ``links.check_link``; None: not read); k = 0: the paper's rule.
    Returns fused probabilities ``(B, C, H, W)`` and δ ``(E[+1], B)``. No
    data-dependent Python branches and no host syncs: every frame takes the same path. ``rule`` is looked up in
    ``uno_gym.fusion.FUSION_RULES``, the table ``noisy_or`` / ``soft_mult`` / ``soft_average`` come from: its
    ``combine`` gets the scaled softmax (``log_softmax`` where the rule works in log space, as SoftMult does, for
    stability), weighted by the links where the rule has them (Noisy-Or).
    """
    e, b = logits.shape[:2]
    if calibrator is not None:
        values = []
        for m in calibrator.metrics:
            if m == "entropy" and m not in metric_values:
                logp = torch.log_softmax(logits, dim=2)
                values.append((logp.exp() * logp).sum(dim=2).mean(dim=(-2, -1)).neg_())
            else:
                values.append(metric_values[m])
        delta = calibrator(torch.stack(values, dim=1).to(logits.dtype))
    else:
        delta = logits.new_ones(e, b)
    leak_delta = None
    if leak_logits is not None:
        leak_delta = delta.amin(dim=0) if e else logits.new_ones(b)
    scale, leak_scale = delta, leak_delta
    if inv_temperature is not None:
        inv_t = inv_temperature.to(delta.dtype)
        scale = delta * inv_t[:e, None]
        if leak_delta is not None:
            leak_scale = leak_delta * inv_t[e]
    groups = ([(logits, scale)] if e else []) + ([(leak_logits[None], leak_scale[None])] if leak_logits is not None else [])
    fusion = get_fusion_rule(rule)  # the one table of rules (ValueError naming the known ones)
    if fusion.by_delta:  # a choice among the experts by δ: each expert's own softmax, the chosen one alone
        return fusion.combine(list(torch.softmax(logits, dim=2).unbind(0)), delta), delta
    if fusion.log_space:
        inputs = [lp for z, s in groups for lp in torch.log_softmax(z * s[..., None, None, None], dim=-3).unbind(0)]
    else:
        inputs = [p for z, s in groups for p in _scaled_softmax(z, s).unbind(0)]
        if link_power and fusion.links:  # each expert's link probability, the link type's maths
            w = links.link_weights(link, delta, leak_delta, link_power, logits, link_calibrator)
            inputs = [p * w_i[:, None, None, None] for p, w_i in zip(inputs, w.unbind(0))]
    fused = fusion.combine(inputs)
    return fused, delta if leak_delta is None else torch.cat([delta, leak_delta[None]])


@dataclass
class NetworkOutputs:
    """What one run of UNOFusion's networks produced (``UNOFusion.run_networks``)."""

    logits: dict[str, torch.Tensor]
    """Expert name -> logits ``(B, C, H, W)``, in the module's expert order."""
    values: dict[str, dict[str, torch.Tensor]]
    """Expert name -> metric -> per-image values ``(B,)``."""
    probs: dict[str, torch.Tensor]
    """Expert name -> ``softmax(logits)``, where the entropy metric produced it."""
    leak: torch.Tensor | None = None
    """The leak expert's logits, if it was run."""


class UNOFusion(nn.Module):
    """Uncertainty-aware Noisy-Or fusion over named modality experts and an optional leak expert.

    ``experts``: name -> segmentation model (input -> logits); ``inputs``: name -> ``"rgb"``/``"depth"``;
    ``tempnets``: name -> TempNet (needed for metric ``"temperature"``); ``stats``: in-distribution
    statistics for the deviation ratio (None: δ = 1); ``leak``: a model ``(rgb, depth) -> logits``;
    ``metrics``: those whose ratios are min-combined; ``fusion``: ``"noisy_or"``, ``"soft_mult"`` or
    ``"soft_average"``; ``temperatures``: fixed classic temperatures (divide logits), name or ``"leak"``.
    TempNets always run on the expert's full-resolution input (paper §III-B), in calibration as in fusion.
    ``link_power`` / ``link``: the Noisy-Or link of each expert, its k and its type (``uno_gym.links``; k = 0: the
    paper's rule); ``link_statistics``: the in-distribution statistics the link type reads (the ``-gdc`` link's:
    the experts' ``expert_disagreement``), checked by ``links.check_link``.

    The networks run in one place, ``run_networks`` (used by ``forward``, ``collect`` and
    ``fit_calibration``); δ is ``DeltaCalibrator``'s and the math is ``uno_fuse``'s.
    """

    def __init__(
        self,
        experts: Mapping[str, nn.Module],
        inputs: Mapping[str, str],
        tempnets: Mapping[str, nn.Module] | None = None,
        stats: CalibrationStats | None = None,
        leak: nn.Module | None = None,
        metrics: Sequence[str] = ("temperature", "entropy"),
        fusion: str = "noisy_or",
        mc_samples: int = 8,
        temperatures: Mapping[str, float] | None = None,
        link_power: float = 0.0,
        link: str = "absolute",
        link_statistics: CalibrationStats | None = None,
    ) -> None:
        super().__init__()
        if not experts and leak is None:
            raise ValueError("UNOFusion needs at least one expert")
        if LEAK in experts:
            raise ValueError(f"expert name {LEAK!r} is reserved for the leak expert")
        for name in experts:
            if inputs.get(name) not in MODALITIES:
                raise ValueError(f"expert {name!r} needs an input in {MODALITIES}, got {inputs.get(name)!r}")
        self.experts = nn.ModuleDict(dict(experts))
        self.inputs = {name: inputs[name] for name in experts}
        self.tempnets = nn.ModuleDict(dict(tempnets or {}))
        self.leak = leak
        self.metrics = _check_metrics(metrics)
        self.fusion = fusion
        self._rule = get_fusion_rule(fusion)
        if self._rule.by_delta and (leak is not None or not (stats is not None and metrics)):
            raise ValueError(f"fusion {fusion!r} chooses a modality expert by deviation ratio: it needs stats and "
                             "metrics, and takes no leak expert")
        if not (isinstance(link_power, (int, float)) and 0.0 <= float(link_power) < 100.0):
            raise ValueError(f"link_power must be a number in [0, 100), got {link_power!r}")
        self.link_power = float(link_power)
        self.link = link
        self.link_statistics = link_statistics
        self._link_cal = links.check_link(link, self.link_power, link_statistics, len(experts))
        self.mc_samples = int(mc_samples)
        self.stats = stats
        self.temperatures = {k: float(v) for k, v in (temperatures or {}).items()}
        bad_t = {k: v for k, v in self.temperatures.items() if not v > 0}
        if bad_t:
            raise ValueError(f"temperatures must be positive, got {bad_t}")
        unknown_t = set(self.temperatures) - set(experts) - {LEAK}
        if unknown_t:
            raise ValueError(f"temperatures for unknown expert(s) {sorted(unknown_t)}")
        if self.uses_deviation:
            self._check_stats(stats)
        if "temperature" in self.metrics and self.uses_deviation:
            missing = [n for n in experts if n not in self.tempnets]
            if missing:
                raise ValueError(f"metric 'temperature' needs a TempNet for expert(s) {missing}")
        self._calibrators: dict[tuple[str, ...], DeltaCalibrator] = {}
        self._inv_t: dict[tuple[str, ...], torch.Tensor | None] = {}

    @property
    def uses_deviation(self) -> bool:
        """Whether δ comes from uncertainty (stats and metrics given) rather than being 1."""
        return self.stats is not None and bool(self.metrics)

    @property
    def network_metrics(self) -> tuple[str, ...]:
        """The metrics ``forward`` needs from the networks (entropy is ``uno_fuse``'s, from the logits)."""
        return tuple(m for m in self.metrics if m != "entropy") if self.uses_deviation else ()

    def _check_stats(self, stats: CalibrationStats) -> None:
        for name in self.experts:
            for metric in self.metrics:
                stats.get(name, metric)  # ValueError naming the missing expert / metric

    def _input(self, name: str, rgb: torch.Tensor | None, depth: torch.Tensor | None) -> torch.Tensor:
        x = rgb if self.inputs[name] == "rgb" else depth
        if x is None:
            raise ValueError(f"expert {name!r} needs the {self.inputs[name]!r} input, got None")
        return x

    def _present(self, drop: Iterable[str]) -> tuple[list[str], bool]:
        drop = set(drop)
        unknown = drop - set(self.experts) - {LEAK}
        if unknown:
            raise ValueError(f"cannot drop unknown expert(s) {sorted(unknown)}; have {list(self.experts)}")
        names = [n for n in self.experts if n not in drop]
        use_leak = self.leak is not None and LEAK not in drop
        if not names and not use_leak:
            raise ValueError("every expert was dropped; nothing to fuse")
        if use_leak and not names and self.uses_deviation:
            raise ValueError("the leak expert's δ is the min of the modality experts' δ: with every modality expert "
                             "dropped it is undefined; keep one modality expert or drop 'leak' too")
        return names, use_leak

    def _calibrator(self, names: Sequence[str]) -> DeltaCalibrator | None:
        """The cached calibrator for these experts (None when δ = 1)."""
        if not self.uses_deviation or not names:
            return None
        key = tuple(names)
        if key not in self._calibrators:
            self._calibrators[key] = DeltaCalibrator(self.stats, key, self.metrics)
        return self._calibrators[key]

    def _inv_temperature(self, names: Sequence[str], leak: bool) -> torch.Tensor | None:
        """Cached 1/T per expert (leak last); None without fixed temperatures."""
        key = (*names, *((LEAK,) if leak else ()))
        if key not in self._inv_t:
            self._inv_t[key] = (torch.tensor([1.0 / self.temperatures.get(n, 1.0) for n in key])
                                if self.temperatures else None)
        return self._inv_t[key]

    def run_networks(
        self,
        rgb: torch.Tensor | None,
        depth: torch.Tensor | None,
        names: Sequence[str],
        metrics: Sequence[str] = (),
        leak: bool = False,
        require_tempnets: bool = True,
    ) -> NetworkOutputs:
        """Run the experts ``names`` once each, with what ``metrics`` need (TempNets, MC passes), and the leak.

        The one place UNOFusion runs networks (``forward``, ``collect``, ``fit_calibration``). Per expert, in
        order: logits, then ``"entropy"`` (with its softmax kept in ``probs``), ``"temperature"`` (the
        TempNet's image mean on the expert's input), then the MC-dropout metrics (``mc_samples`` passes).
        ``require_tempnets=False`` skips ``"temperature"`` for experts without a TempNet (calibration);
        otherwise such an expert is a ValueError.
        """
        metrics = _check_metrics(metrics)
        mc = tuple(m for m in metrics if m in MC_METRICS)
        leak_logits = None
        if leak:
            if self.leak is None:
                raise ValueError("this UNOFusion has no leak expert")
            if rgb is None or depth is None:
                raise ValueError("the leak expert needs both rgb and depth inputs; drop 'leak' otherwise")
            leak_logits = self.leak(rgb, depth)
        out = NetworkOutputs({}, {}, {}, leak_logits)
        for name in names:
            x = self._input(name, rgb, depth)
            z = self.experts[name](x)
            values = {}
            out.logits[name], out.values[name] = z, values
            if "entropy" in metrics:
                values["entropy"], out.probs[name] = mean_entropy_with_probs(z)
            if "temperature" in metrics:
                if name in self.tempnets:
                    values["temperature"] = image_mean(self.tempnets[name](x))
                elif require_tempnets:
                    raise ValueError(f"metric 'temperature' needs a TempNet for expert {name!r}; none was given")
            if mc:
                values.update(per_image_metrics(self.experts[name], None, x, mc, self.mc_samples))
        return out

    def collect(
        self,
        rgb: torch.Tensor | None,
        depth: torch.Tensor | None,
        drop: Iterable[str] = (),
        metrics: Sequence[str] | None = None,
    ) -> tuple[dict[str, torch.Tensor], dict[str, dict[str, torch.Tensor]], dict[str, torch.Tensor]]:
        """Run the present modality experts: logits, per-image metrics, and any softmax already computed.

        ``metrics`` defaults to the fusion's own (none when δ is fixed at 1, to save the cost). The third
        dict holds ``softmax(logits)`` per expert where the entropy metric produced it.
        """
        names, _ = self._present(drop)
        if metrics is None:
            metrics = self.metrics if self.uses_deviation else ()
        out = self.run_networks(rgb, depth, names, metrics)
        return out.logits, out.values, out.probs

    def deltas(self, metric_values: Mapping[str, Mapping[str, torch.Tensor]], batch: int) -> dict:
        """δ_min per expert ``(B,)`` from its per-image metrics (ones when δ is not in use)."""
        names = list(metric_values)
        cal = self._calibrator(names)
        if cal is None:
            return {name: torch.ones(batch) for name in names}
        v = torch.stack([torch.stack([metric_values[n][m] for m in cal.metrics]) for n in names])
        return dict(zip(names, cal(v).unbind(0)))

    def fuse_stacked(
        self,
        names: Sequence[str],
        stacked: torch.Tensor,
        stacked_values: Mapping[str, torch.Tensor],
        leak_logits: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """``uno_fuse`` with this module's calibrator, temperatures and rule, on stacked outputs.

        ``stacked``: the experts ``names``' logits ``(E, B, C, H, W)``; ``stacked_values``: metric ->
        ``(E, B)`` (entropy may be left out: ``uno_fuse`` computes it). Returns fused probabilities and δ per
        expert (and ``"leak"``).
        """
        names = list(names)
        fused, delta = uno_fuse(stacked, stacked_values, self._calibrator(names), leak_logits,
                                self._inv_temperature(names, leak_logits is not None), self.fusion, self.link_power,
                                self.link, self._link_cal)
        keys = [*names, *((LEAK,) if leak_logits is not None else ())]
        return fused, dict(zip(keys, delta.unbind(0)))

    def fuse_logits(
        self,
        logits: Mapping[str, torch.Tensor],
        metric_values: Mapping[str, Mapping[str, torch.Tensor]],
        leak_logits: torch.Tensor | None = None,
        probs: Mapping[str, torch.Tensor] | None = None,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Deviation ratios, calibrated probabilities and fusion (``uno_fuse``) from already computed expert outputs.

        ``probs`` is accepted for compatibility and unused: ``uno_fuse`` always takes the same path.
        """
        names = list(logits)
        all_logits = dict(logits)
        if leak_logits is not None:
            all_logits[LEAK] = leak_logits
        if not all_logits:
            raise ValueError("fusion needs at least one expert; got none")
        ref_name, ref = next(iter(all_logits.items()))
        for name, z in all_logits.items():
            if z.shape != ref.shape:
                raise ValueError(f"expert {name!r} logits {tuple(z.shape)} differ from {ref_name!r} {tuple(ref.shape)}")
        if self.uses_deviation and self.stats.num_classes != ref.shape[1]:
            raise ValueError(f"calibration stats are for {self.stats.num_classes} classes, experts give {ref.shape[1]}")
        if leak_logits is not None and not names and self.uses_deviation:
            self._present(self.experts)  # the same clear ValueError as forward
        cal = self._calibrator(names)
        stacked_values = {}
        if cal is not None:
            missing = [(n, m) for n in names for m in cal.metrics if m not in metric_values.get(n, {})
                       and m != "entropy"]
            if missing:
                raise ValueError(f"no per-image values for (expert, metric) {missing}")
            stacked_values = {m: torch.stack([metric_values[n][m] for n in names]) for m in cal.metrics
                              if all(m in metric_values.get(n, {}) for n in names)}
        stacked = torch.stack([logits[n] for n in names]) if names else ref.new_zeros((0, *ref.shape))
        return self.fuse_stacked(names, stacked, stacked_values, leak_logits)

    def inference_graph(self) -> FusionGraph:
        """Every network ``forward`` runs with nothing dropped (experts, TempNets where δ needs them, leak), as
        one graph of folded inference copies (``uno_gym.models.inference``); ``finish_graph`` fuses its outputs.

        ValueError for the MC-dropout metrics (stochastic passes have no fast path); TypeError for networks
        that are not SegNet / TempNet / FuseNet / SSMA.
        """
        needs = self.network_metrics
        if MC_METRICS.intersection(needs):
            raise ValueError("the MC-dropout metrics have no inference graph; run the module itself")
        experts = [(self.inputs[n], inference_copy(e)) for n, e in self.experts.items()]
        tempnets = [inference_copy(self.tempnets[n]) for n in self.experts] if "temperature" in needs else None
        return FusionGraph(experts, tempnets, None if self.leak is None else inference_copy(self.leak))

    @property
    def delta_names(self) -> list[str]:
        """Names of ``forward``'s δ with nothing dropped, in order (the experts, then ``"leak"``)."""
        return [*self.experts, *((LEAK,) if self.leak is not None else ())]

    def finish_graph(self, outputs: Sequence[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """``inference_graph()``'s outputs -> fused probabilities and δ stacked as ``delta_names`` ``(E[+1], B)``.

        The same ``uno_fuse`` as ``forward``; the fast path exports it into the inference graph (traced).
        """
        it = iter(outputs)
        names = list(self.experts)
        stacked = next(it) if names else None
        values = {"temperature": next(it)} if names and "temperature" in self.network_metrics else {}
        leak = next(it) if self.leak is not None else None
        if stacked is None:
            stacked = leak.new_zeros((0, *leak.shape))
        return uno_fuse(stacked, values, self._calibrator(names), leak,
                        self._inv_temperature(names, leak is not None), self.fusion, self.link_power,
                        self.link, self._link_cal)

    def forward(
        self, rgb: torch.Tensor | None, depth: torch.Tensor | None, drop: Iterable[str] = ()
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Fused class probabilities ``(B, C, H, W)`` and δ per present expert ``(B,)``.

        ``drop`` names experts (or ``"leak"``) missing at run time; the rest are fused.
        """
        names, use_leak = self._present(tuple(drop))
        out = self.run_networks(rgb, depth, names, self.network_metrics, leak=use_leak)
        return self.fuse_logits(out.logits, out.values, out.leak)


def fit_calibration(
    uno: UNOFusion,
    batches: Iterable[tuple[torch.Tensor, torch.Tensor]],
    metrics: Sequence[str] | None = None,
    num_classes: int | None = None,
) -> CalibrationStats:
    """In-distribution statistics of every expert's per-image ``metrics`` over ``(rgb, depth)`` batches.

    ``metrics`` defaults to ``uno.metrics``; ``"temperature"`` is measured only for experts with a
    TempNet. The networks run through ``uno.run_networks``, exactly as in fusion. The class count is read
    from the experts' logits unless given.
    """
    metrics = _check_metrics(uno.metrics if metrics is None else metrics)
    seen_classes: list[int] = []

    def values():
        for rgb, depth in batches:
            out = uno.run_networks(rgb, depth, list(uno.experts), metrics, require_tempnets=False)
            seen_classes.extend(z.shape[1] for z in out.logits.values())
            yield out.values

    with torch.no_grad():
        collected = list(values())
    if num_classes is None:
        if not seen_classes:
            raise ValueError("fit_calibration got no batches")
        num_classes = seen_classes[0]
    return CalibrationStats.fit(collected, num_classes=num_classes)
