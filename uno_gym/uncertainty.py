"""Per-pixel uncertainty metrics, their in-distribution statistics, and the paper's deviation ratio.

Pure tensor code (no Gymnasium, no models). Shapes: logits ``(B, C, H, W)``; MC-dropout samples of
logits ``(T, B, C, H, W)``; per-pixel metrics ``(B, H, W)``; per-image metrics ``(B,)``.

The deviation ratio (paper eq. 4, and the paper's code for the temperature metric) turns a per-image
metric into a confidence scale ``δ ∈ (0, 1]``: 1 in distribution, smaller the further the image lies
beyond one standard deviation of the in-distribution statistics.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import torch

from uno_gym.provenance import write_json_atomic

METRIC_DIRECTION: dict[str, str] = {
    "temperature": "falls",
    "entropy": "rises",
    "predictive_entropy": "rises",
    "mutual_information": "rises",
    "expert_disagreement": "rises",
}
"""How each metric moves under degradation: "rises" (more uncertain) or "falls" (TempNet's t)."""

CONSISTENCY_METRIC = "expert_disagreement"
"""The cross-modal consistency metric (``expert_disagreement``): not an expert's own uncertainty, so UNO's δ never
min-combines it; only the ``-gdc`` front-end's link reads its deviation ratio."""
CONSISTENCY_KEY = "experts"
"""The name its statistics are stored under in ``CalibrationStats`` (one value per image, not per expert)."""

MC_METRICS: frozenset[str] = frozenset({"predictive_entropy", "mutual_information"})
"""Metrics that need Monte-Carlo dropout samples (T stochastic passes: expensive)."""

DELTA_FLOOR = 1e-3
"""Smallest deviation ratio returned, so that ``logits · δ`` never collapses to exactly zero."""

_EPS = 1e-12


def entropy(logits: torch.Tensor) -> torch.Tensor:
    """Softmax entropy per pixel (paper eq. 3) of logits ``(B, C, H, W)`` -> ``(B, H, W)``, in nats.

    Computed from ``log_softmax`` so that extreme logits give neither NaN nor Inf.
    """
    _check_ndim(logits, 4, "logits")
    logp = torch.log_softmax(logits, dim=1)
    return -(logp.exp() * logp).sum(dim=1)


def mean_entropy_with_probs(logits: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-image mean softmax entropy ``(B,)`` and the softmax probabilities ``(B, C, H, W)``.

    Equals ``image_mean(entropy(logits))`` but in fewer passes over the logits (it runs every frame):
    with ``m`` the class max and ``s = Σ_c exp(z_c − m)``, ``H = log s − Σ_c p_c (z_c − m)``; the
    shift keeps it as stable as ``log_softmax``. The probabilities come for free and let UNO skip a
    second softmax where δ = 1.
    """
    _check_ndim(logits, 4, "logits")
    shifted = logits - logits.amax(dim=1, keepdim=True)
    exp = shifted.exp()
    total = exp.sum(dim=1, keepdim=True)
    probs = exp.div_(total)
    pixels = logits.shape[2] * logits.shape[3]
    h = total.log_().sum(dim=(1, 2, 3)).sub_((probs * shifted).sum(dim=(1, 2, 3))).div_(pixels)
    return h, probs


def mean_entropy(logits: torch.Tensor) -> torch.Tensor:
    """Per-image mean softmax entropy ``(B,)`` (``image_mean(entropy(logits))``, computed faster)."""
    return mean_entropy_with_probs(logits)[0]


def _mean_log_probs(samples: torch.Tensor) -> torch.Tensor:
    """log of the MC-mean probability, ``log (1/T) Σ_t p_t``, from logits ``(T, B, C, H, W)``."""
    logp = torch.log_softmax(samples, dim=2)
    return torch.logsumexp(logp, dim=0) - math.log(samples.shape[0])


def predictive_entropy(samples: torch.Tensor) -> torch.Tensor:
    """Predictive entropy ``H[mean_t p_t]`` (paper eq. 1) from MC logits ``(T,B,C,H,W)`` -> ``(B,H,W)``."""
    _check_ndim(samples, 5, "samples")
    logp_mean = _mean_log_probs(samples)
    return -(logp_mean.exp() * logp_mean).sum(dim=1)


def mutual_information(samples: torch.Tensor) -> torch.Tensor:
    """Mutual information ``H[mean_t p_t] − mean_t H[p_t]`` (paper eq. 2) -> ``(B, H, W)``, ≥ 0.

    The clamp at zero removes tiny negative values from floating-point round-off.
    """
    _check_ndim(samples, 5, "samples")
    logp = torch.log_softmax(samples, dim=2)
    mean_entropy = -(logp.exp() * logp).sum(dim=2).mean(dim=0)
    return (predictive_entropy(samples) - mean_entropy).clamp_min(0.0)


def expert_disagreement(logits: torch.Tensor) -> torch.Tensor:
    """Per image, the share of pixels where the modality experts' top classes differ ``(B,)`` (mean over pairs).

    ``logits``: stacked modality experts ``(E, B, C, H, W)``; fewer than two experts disagree nowhere (zeros). A
    sensor that fails confidently (fog hiding far objects from the camera) can leave its expert's own entropy
    near the clean range while the two experts contradict each other on many pixels (measured: ``uno-gym
    delta-profile``); the disagreement says *that* a sensor fails, each expert's δ says *which*.
    """
    _check_ndim(logits, 5, "logits")
    top = logits.argmax(dim=2)  # (E, B, H, W)
    e = top.shape[0]
    if e < 2:
        return logits.new_zeros(top.shape[1])
    pairs = [(top[i] != top[j]).to(logits.dtype).mean(dim=(-2, -1)) for i in range(e) for j in range(i + 1, e)]
    return torch.stack(pairs).mean(dim=0)


def image_mean(x: torch.Tensor) -> torch.Tensor:
    """Per-image mean over all non-batch dimensions: ``(B, ...)`` -> ``(B,)``."""
    if x.ndim < 1:
        raise ValueError("image_mean needs a batched tensor (B, ...), got a scalar")
    return x.reshape(x.shape[0], -1).mean(dim=1)


def deviation_ratio(
    value: torch.Tensor | float,
    mean: torch.Tensor | float,
    std: torch.Tensor | float,
    direction: str,
    floor: float = DELTA_FLOOR,
) -> torch.Tensor:
    """Deviation ratio δ of per-image metric values against in-distribution ``mean``/``std``.

    ``"rises"``: δ = μ / (μ + max(0, e − μ − σ)) (entropy-like metrics, paper eq. 4).
    ``"falls"``: δ = (μ + min(0, t + σ − μ)) / μ (TempNet temperature, the paper's code).
    Batched (broadcasting), computed in float64, clamped into ``[floor, 1]``; μ ≤ 0 is guarded with
    an epsilon and a NaN value counts as maximally out of distribution (δ = floor).
    """
    if direction not in ("rises", "falls"):
        raise ValueError(f"direction must be 'rises' or 'falls', got {direction!r}")
    v = torch.as_tensor(value)
    out_dtype = v.dtype if v.is_floating_point() else torch.get_default_dtype()
    return _ratio(v, mean, std, direction == "rises", floor).to(out_dtype)


def _ratio(
    value: torch.Tensor,
    mean: torch.Tensor | float,
    std: torch.Tensor | float,
    rises: torch.Tensor | bool,
    floor: float = DELTA_FLOOR,
    dtype: torch.dtype = torch.float64,
) -> torch.Tensor:
    """The deviation ratio (the one implementation), in ``dtype``, direction a (broadcastable) bool: True = "rises"."""
    v = value.to(dtype)
    mu = torch.as_tensor(mean, dtype=dtype, device=v.device).clamp_min(_EPS)
    sigma = torch.as_tensor(std, dtype=dtype, device=v.device).abs()
    rising = mu / (mu + (v - (mu + sigma)).clamp_min(0.0))
    falling = (mu + (v - (mu - sigma)).clamp_max(0.0)) / mu
    delta = torch.where(torch.as_tensor(rises, device=v.device), rising, falling)
    return torch.nan_to_num(delta, nan=floor).clamp_(floor, 1.0)


class DeltaCalibrator:
    """δ_min per expert from cached float32 (μ, σ) tensors: one vectorised ratio over (expert, metric, image).

    Built once from ``CalibrationStats`` for an ordered list of experts and metrics; calling it with the
    stacked per-image values ``(E, M, B)`` gives ``(E, B)`` without host syncs or per-call tensor building.
    """

    def __init__(self, stats: CalibrationStats, experts: Sequence[str], metrics: Sequence[str],
                 dtype: torch.dtype = torch.float32) -> None:
        if not metrics:
            raise ValueError("DeltaCalibrator needs at least one metric")
        unknown = [m for m in metrics if m not in METRIC_DIRECTION]
        if unknown:
            raise ValueError(f"unknown metric(s) {unknown}; known: {sorted(METRIC_DIRECTION)}")
        self.stats, self.experts, self.metrics, self.dtype = stats, tuple(experts), tuple(metrics), dtype
        pairs = [[stats.get(e, m) for m in self.metrics] for e in self.experts]  # ValueError naming what is missing
        self.mu = torch.tensor([[p[0] for p in row] for row in pairs], dtype=dtype).reshape(len(pairs), -1, 1)
        self.sd = torch.tensor([[p[1] for p in row] for row in pairs], dtype=dtype).reshape(len(pairs), -1, 1)
        self.rises = torch.tensor([METRIC_DIRECTION[m] == "rises" for m in self.metrics]).reshape(1, -1, 1)

    def subset(self, experts: Sequence[str]) -> DeltaCalibrator:
        """The calibrator for some of the experts, in the given order."""
        return DeltaCalibrator(self.stats, experts, self.metrics, self.dtype)

    def __call__(self, values: torch.Tensor) -> torch.Tensor:
        """``(E, M, B)`` per-image metric values (metrics in ``self.metrics`` order) -> δ_min ``(E, B)``."""
        if self.mu.device != values.device:
            self.mu, self.sd, self.rises = (t.to(values.device) for t in (self.mu, self.sd, self.rises))
        return _ratio(values, self.mu, self.sd, self.rises, dtype=self.dtype).amin(dim=1)


def combine_min(ratios: Mapping[str, torch.Tensor], metrics: Sequence[str]) -> torch.Tensor:
    """δ_min: element-wise minimum of the deviation ratios of the chosen ``metrics`` (paper eq. 5)."""
    if not metrics:
        raise ValueError("combine_min needs at least one metric")
    missing = [m for m in metrics if m not in ratios]
    if missing:
        raise ValueError(f"combine_min: no ratio for metric(s) {missing}; have {sorted(ratios)}")
    return torch.stack([ratios[m] for m in metrics], dim=0).amin(dim=0)


def _check_ndim(x: torch.Tensor, ndim: int, name: str) -> None:
    if x.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} dimensions, got shape {tuple(x.shape)}")


@dataclass
class _Running:
    """Running count/mean/M2 (Chan et al.'s parallel form of Welford's method), in float64."""

    count: int = 0
    mean: float = 0.0
    m2: float = 0.0

    def update(self, values: torch.Tensor) -> None:
        v = values.detach().reshape(-1).to(torch.float64)
        n = int(v.numel())
        if n == 0:
            return
        if not bool(torch.isfinite(v).all()):
            raise ValueError("calibration values must be finite")
        b_mean = float(v.mean())
        b_m2 = float(((v - b_mean) ** 2).sum())
        total = self.count + n
        d = b_mean - self.mean
        self.mean += d * n / total
        self.m2 += b_m2 + d * d * self.count * n / total
        self.count = total

    @property
    def std(self) -> float:
        return math.sqrt(self.m2 / self.count) if self.count else 0.0


@dataclass
class CalibrationStats:
    """In-distribution mean and std of each expert's per-image metrics (the μ, σ of the deviation ratio).

    ``mean[expert][metric]`` and ``std[expert][metric]`` are over per-image means (population std,
    ddof = 0, as ``numpy.std``); ``count`` holds the number of images; ``num_classes`` is the class
    count of the experts they were measured on, checked on load.
    """

    num_classes: int
    mean: dict[str, dict[str, float]] = field(default_factory=dict)
    std: dict[str, dict[str, float]] = field(default_factory=dict)
    count: dict[str, dict[str, int]] = field(default_factory=dict)

    @property
    def experts(self) -> list[str]:
        """Names of the experts these statistics cover."""
        return sorted(self.mean)

    def metrics(self, expert: str) -> list[str]:
        """Names of the metrics recorded for ``expert``."""
        return sorted(self.mean.get(expert, {}))

    def get(self, expert: str, metric: str) -> tuple[float, float]:
        """``(mean, std)`` of ``metric`` for ``expert``; ValueError naming what is missing."""
        if expert not in self.mean:
            raise ValueError(f"calibration stats have no expert {expert!r}; have {self.experts}")
        if metric not in self.mean[expert]:
            raise ValueError(
                f"calibration stats for expert {expert!r} have no metric {metric!r}; have {self.metrics(expert)}"
            )
        return self.mean[expert][metric], self.std[expert][metric]

    def ratio(self, expert: str, metric: str, value: torch.Tensor) -> torch.Tensor:
        """Deviation ratio of per-image ``value`` ``(B,)`` for ``expert``'s ``metric``."""
        mu, sigma = self.get(expert, metric)
        return deviation_ratio(value, mu, sigma, METRIC_DIRECTION[metric])

    def delta_min(self, values: Mapping[str, Mapping[str, torch.Tensor]], metrics: Sequence[str]) -> dict[str, torch.Tensor]:
        """δ_min ``(B,)`` per expert: min over ``metrics`` of the deviation ratios of its per-image values.

        Vectorised over experts and metrics (one small float64 computation), since it runs per frame.
        """
        if not metrics:
            raise ValueError("delta_min needs at least one metric")
        names = list(values)
        if not names:
            return {}
        pairs = [[self.get(e, m) for m in metrics] for e in names]
        ref = values[names[0]][metrics[0]]
        mu = torch.tensor([[p[0] for p in row] for row in pairs], dtype=torch.float64, device=ref.device)
        sd = torch.tensor([[p[1] for p in row] for row in pairs], dtype=torch.float64, device=ref.device)
        rises = torch.tensor([METRIC_DIRECTION[m] == "rises" for m in metrics], device=ref.device)
        missing = [(e, m) for e in names for m in metrics if m not in values[e]]
        if missing:
            raise ValueError(f"delta_min: no per-image values for (expert, metric) {missing}")
        v = torch.stack([torch.stack([values[e][m] for m in metrics]) for e in names])  # (E, M, B)
        dmin = _ratio(v, mu[..., None], sd[..., None], rises[:, None]).amin(dim=1).to(ref.dtype)
        return dict(zip(names, dmin.unbind(0)))

    @classmethod
    def fit(
        cls,
        batches: Iterable[Mapping[str, Mapping[str, torch.Tensor]]],
        num_classes: int,
    ) -> CalibrationStats:
        """Accumulate per-image metric values over in-distribution batches.

        Each batch maps expert -> metric -> per-image values ``(B,)``; batches may differ in size.
        """
        if int(num_classes) < 1:
            raise ValueError(f"num_classes must be >= 1, got {num_classes}")
        running: dict[str, dict[str, _Running]] = {}
        for batch in batches:
            for expert, per_metric in batch.items():
                for metric, values in per_metric.items():
                    if metric not in METRIC_DIRECTION:
                        raise ValueError(f"unknown metric {metric!r}; known: {sorted(METRIC_DIRECTION)}")
                    running.setdefault(expert, {}).setdefault(metric, _Running()).update(torch.as_tensor(values))
        if not running:
            raise ValueError("CalibrationStats.fit got no values")
        stats = cls(num_classes=int(num_classes))
        for expert, per_metric in running.items():
            stats.mean[expert] = {m: r.mean for m, r in per_metric.items()}
            stats.std[expert] = {m: r.std for m, r in per_metric.items()}
            stats.count[expert] = {m: r.count for m, r in per_metric.items()}
        return stats

    def to_dict(self) -> dict:
        """JSON-ready form: ``{"num_classes", "experts": {name: {metric: {mean, std, count}}}}``."""
        experts = {
            e: {
                m: {"mean": self.mean[e][m], "std": self.std[e][m], "count": self.count.get(e, {}).get(m, 0)}
                for m in sorted(self.mean[e])
            }
            for e in sorted(self.mean)
        }
        return {"format": "uno_gym.CalibrationStats/1", "num_classes": self.num_classes, "experts": experts}

    @classmethod
    def from_dict(cls, data: Mapping) -> CalibrationStats:
        """Inverse of ``to_dict`` (ValueError on a malformed mapping)."""
        try:
            stats = cls(num_classes=int(data["num_classes"]))
            for e, per_metric in data["experts"].items():
                for m, v in per_metric.items():
                    if m not in METRIC_DIRECTION:
                        raise ValueError(f"unknown metric {m!r} for expert {e!r}")
                    stats.mean.setdefault(e, {})[m] = float(v["mean"])
                    stats.std.setdefault(e, {})[m] = float(v["std"])
                    stats.count.setdefault(e, {})[m] = int(v.get("count", 0))
        except (KeyError, TypeError, AttributeError) as exc:
            raise ValueError(f"malformed calibration stats: {exc!r}") from exc
        return stats

    def save(self, path: str | Path) -> None:
        """Write the statistics as JSON (metric and expert names included)."""
        write_json_atomic(path, self.to_dict(), sort_keys=True)

    @classmethod
    def load(
        cls,
        path: str | Path,
        experts: Sequence[str] | None = None,
        num_classes: int | None = None,
    ) -> CalibrationStats:
        """Read JSON statistics; refuse (ValueError) if ``experts`` are missing or the class count differs."""
        stats = cls.from_dict(json.loads(Path(path).read_text()))
        if num_classes is not None and stats.num_classes != int(num_classes):
            raise ValueError(f"calibration stats in {path} are for {stats.num_classes} classes, expected {num_classes}")
        if experts is not None:
            missing = [e for e in experts if e not in stats.mean]
            if missing:
                raise ValueError(f"calibration stats in {path} lack expert(s) {missing}; have {stats.experts}")
        return stats
