"""Train the perception models on a dataset's train split (fog 0 and 50 only) and calibrate them.

Trains, in order: the RGB and depth SegNet experts, FuseNet and SSMA (cross-entropy, Adam, best epoch
by validation mIoU), one TempNet per modality with its expert frozen (per-pixel NLL of
softmax(logits * t)), then fits the deviation-ratio statistics and the classic scalar temperatures on
the validation split. Every model checkpoints after each epoch; rerunning resumes where it stopped.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from uno_gym.catalog import TRAIN_FOGS
from uno_gym.models.config import ModelConfig, build
from uno_gym.models.tempnet import tempnet_loss
from uno_gym.options import add_env, add_out
from uno_gym.preprocess import depth_to_tensor, rgb_to_tensor
from uno_gym.provenance import command_line

from .balance import CLASS_WEIGHTINGS, class_frequencies, class_weights
from .dataset import load_split
from .metrics import confusion, mean_iou

SEG_KINDS = ("rgb", "depth", "fusenet", "ssma")
TEMPNET_KINDS = ("tempnet_rgb", "tempnet_depth")
ALL_METRICS = ("temperature", "entropy", "predictive_entropy", "mutual_information")
CALIBRATION_NOTE = ("deviation-ratio statistics (calibration.json) and the scalar temperatures are fitted on the "
                    "validation split (fog 0 and 50, in distribution); the test split is never used")


@dataclass
class TrainConfig:
    """Hyper-parameters of the perception study (one place; saved in the manifest)."""

    seed: int = 0
    """Seed for weight init, batch order and augmentation."""
    epochs: int = 8
    """Epochs for each segmentation model (experts, FuseNet, SSMA)."""
    tempnet_epochs: int = 3
    """Epochs for each TempNet (expert frozen)."""
    batch_size: int = 32
    """Frames per optimisation step."""
    lr: float = 2e-3
    """Adam learning rate (the paper's 1e-5 over 500k iterations does not fit a CPU budget)."""
    tempnet_lr: float = 1e-3
    """Adam learning rate for the TempNets."""
    max_train_frames: int | None = None
    """Use at most this many training frames (None: all); for quick runs and tests."""
    mc_samples: int = 8
    """MC-dropout passes for predictive entropy and mutual information statistics."""
    threads: int = 1
    """torch CPU threads (1 avoids oversubscription when other jobs share the cores)."""
    class_weighting: str = "sqrt_median_freq"
    """Segmentation loss weights from train-split class frequencies (``balance.CLASS_WEIGHTINGS``); the
    same for every segmentation model, so experts and learned fusions get equal treatment."""
    model: ModelConfig = field(default_factory=ModelConfig)
    """Network sizes."""


def _tensors(data: dict[str, np.ndarray], max_depth: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    return rgb_to_tensor(data["rgb"]), depth_to_tensor(data["depth"], max_depth), torch.from_numpy(data["segmentation"])


def _forward(kind: str, model: torch.nn.Module, rgb: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
    if kind in ("fusenet", "ssma"):
        return model(rgb, depth)
    return model(rgb if kind.endswith("rgb") else depth)


def _batches(n: int, batch_size: int, gen: torch.Generator | None):
    order = torch.randperm(n, generator=gen) if gen is not None else torch.arange(n)
    for i in range(0, n, batch_size):
        yield order[i : i + batch_size]


@torch.no_grad()
def evaluate_miou(kind: str, model: torch.nn.Module, rgb, depth, seg, num_classes: int, batch_size: int = 64) -> float:
    """Validation mean IoU (%) of a segmentation model."""
    model.eval()
    conf = np.zeros((num_classes, num_classes), np.int64)
    for idx in _batches(len(seg), batch_size, None):
        pred = _forward(kind, model, rgb[idx], depth[idx]).argmax(1)
        conf += confusion(pred, seg[idx], num_classes)
    return mean_iou(conf)


def _flip(rgb, depth, seg, mask):
    rgb, depth, seg = rgb.clone(), depth.clone(), seg.clone()
    rgb[mask] = rgb[mask].flip(-1)
    depth[mask] = depth[mask].flip(-1)
    seg[mask] = seg[mask].flip(-1)
    return rgb, depth, seg


class _Checkpoint:
    """Per-model training state on disk, written atomically after every epoch."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def load(self) -> dict | None:
        if not self.path.exists():
            return None
        try:
            return torch.load(self.path, map_location="cpu", weights_only=False)
        except Exception as err:  # noqa: BLE001 - any unreadable file is the same problem for the user
            raise ValueError(f"corrupted checkpoint {self.path}: {err}; delete it to retrain that model") from err

    def save(self, state: dict) -> None:
        tmp = self.path.with_suffix(".tmp")
        torch.save(state, tmp)
        tmp.replace(self.path)


def train_model(kind: str, cfg: TrainConfig, train, val, num_classes: int, out: Path, writer=None,
                expert: torch.nn.Module | None = None, progress: bool = True,
                weights: torch.Tensor | None = None) -> tuple[torch.nn.Module, dict]:
    """Train one model (resuming from ``out/checkpoints/<kind>.pt``); returns the best model and its record.

    ``weights``: per-class cross-entropy weights for segmentation models (TempNets ignore them: their
    NLL is a calibration objective and must not be reweighted).
    """
    torch.manual_seed(cfg.seed * 100 + (SEG_KINDS + TEMPNET_KINDS).index(kind))
    model = build(kind, cfg.model, num_classes)
    is_temp = kind in TEMPNET_KINDS
    epochs = cfg.tempnet_epochs if is_temp else cfg.epochs
    opt = torch.optim.Adam(model.parameters(), lr=cfg.tempnet_lr if is_temp else cfg.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, epochs))
    ckpt = _Checkpoint(out / "checkpoints" / f"{kind}.pt")
    gen = torch.Generator().manual_seed(cfg.seed)
    state = ckpt.load()
    start, best, best_state, history = 0, -float("inf"), None, []
    if state is not None:
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        gen.set_state(state["generator"])
        start, best, best_state, history = state["epoch"], state["best"], state["best_state"], state["history"]
    rgb, depth, seg = train
    v_rgb, v_depth, v_seg = val
    for epoch in range(start, epochs):
        model.train()
        if expert is not None:
            expert.eval()
        total, count = 0.0, 0
        batches = list(_batches(len(seg), cfg.batch_size, gen))
        flips = torch.rand(len(seg), generator=gen) < 0.5
        bar = tqdm(batches, desc=f"{kind} epoch {epoch + 1}/{epochs}", leave=False, disable=not progress)
        for idx in bar:
            r, d, s = _flip(rgb[idx], depth[idx], seg[idx], flips[idx])
            if is_temp:
                with torch.no_grad():
                    logits = _forward(kind.removeprefix("tempnet_"), expert, r, d)
                loss = tempnet_loss(logits, model(r if kind == "tempnet_rgb" else d), s)
            else:
                loss = F.cross_entropy(_forward(kind, model, r, d), s, weight=weights)
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
            count += len(idx)
            bar.set_postfix(loss=f"{total / count:.3f}")
        sched.step()
        if is_temp:  # select on validation NLL (higher score = lower NLL)
            score = -_tempnet_nll(kind, model, expert, v_rgb, v_depth, v_seg)
        else:
            score = evaluate_miou(kind, model, v_rgb, v_depth, v_seg, num_classes)
        history.append({"epoch": epoch + 1, "train_loss": total / max(count, 1), "val_score": score})
        if writer is not None:
            writer.add_scalar(f"{kind}/train_loss", total / max(count, 1), epoch + 1)
            writer.add_scalar(f"{kind}/{'val_neg_nll' if is_temp else 'val_miou'}", score, epoch + 1)
        if score > best:
            best, best_state = score, {k: v.clone() for k, v in model.state_dict().items()}
        ckpt.save({"model": model.state_dict(), "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
                   "generator": gen.get_state(), "epoch": epoch + 1, "best": best, "best_state": best_state,
                   "history": history})
        if progress:
            print(f"  {kind} epoch {epoch + 1}/{epochs}: loss {total / max(count, 1):.4f}  val {score:.3f}",
                  file=sys.stderr)
    if best_state is not None:
        model.load_state_dict(best_state)
    model.eval()
    return model, {"best_val": best, "epochs": epochs, "history": history,
                   "selected_by": "val_neg_nll" if is_temp else "val_miou"}


@torch.no_grad()
def _tempnet_nll(kind, tempnet, expert, rgb, depth, seg, batch_size: int = 64) -> float:
    tempnet.eval()
    total = 0.0
    for idx in _batches(len(seg), batch_size, None):
        x = rgb[idx] if kind == "tempnet_rgb" else depth[idx]
        logits = expert(x)
        total += float(F.cross_entropy(logits * tempnet(x), seg[idx], reduction="sum"))
    return total / seg.numel()


def train_perception(data_dir: str | Path, out_dir: str | Path, cfg: TrainConfig | None = None,
                     progress: bool = True, command: str | None = None) -> dict:
    """Train and calibrate every perception model; writes weights, stats and ``manifest.json`` to ``out_dir``."""
    from torch.utils.tensorboard import SummaryWriter

    from uno_gym.uncertainty import CalibrationStats
    from uno_gym.uno import UNOFusion, fit_calibration

    from .weights import save_weights

    cfg = cfg or TrainConfig()
    torch.set_num_threads(cfg.threads)
    out = Path(out_dir)
    (out / "checkpoints").mkdir(parents=True, exist_ok=True)
    train_np, meta = load_split(data_dir, "train")
    val_np, vmeta = load_split(data_dir, "val")
    if meta.env_id != vmeta.env_id or meta.class_names != vmeta.class_names:
        raise ValueError(f"train ({meta.env_id}) and val ({vmeta.env_id}) splits come from different environments")
    bad = sorted(set(np.unique(train_np["fog"]).tolist()) - set(TRAIN_FOGS))
    if bad:
        raise ValueError(f"training frames must be fog 0 or 50 (in distribution); found fog {bad}")
    if cfg.max_train_frames is not None:
        train_np = {k: v[: cfg.max_train_frames] for k, v in train_np.items()}
    num_classes = len(meta.class_names)
    train = _tensors(train_np, meta.max_depth)
    val = _tensors(val_np, meta.max_depth)
    weights = None
    if cfg.class_weighting != "none":
        freq = class_frequencies(train[2], num_classes)
        weights = torch.as_tensor(class_weights(freq, cfg.class_weighting), dtype=torch.float32)
    torch.manual_seed(cfg.seed)
    writer = SummaryWriter(str(out / "tb"))
    t0 = time.time()
    models, records = {}, {}
    for kind in SEG_KINDS:
        models[kind], records[kind] = train_model(kind, cfg, train, val, num_classes, out, writer, progress=progress,
                                                  weights=weights)
    for kind in TEMPNET_KINDS:
        expert = models[kind.removeprefix("tempnet_")]
        for p in expert.parameters():
            p.requires_grad_(False)
        models[kind], records[kind] = train_model(kind, cfg, train, val, num_classes, out, writer, expert=expert,
                                                  progress=progress)
    writer.close()
    # Deviation-ratio statistics and classic temperatures, on the validation split (in distribution).
    uno = UNOFusion({"rgb": models["rgb"], "depth": models["depth"]}, {"rgb": "rgb", "depth": "depth"},
                    tempnets={"rgb": models["tempnet_rgb"], "depth": models["tempnet_depth"]},
                    metrics=(), mc_samples=cfg.mc_samples)
    v_rgb, v_depth, v_seg = val
    batches = [(v_rgb[i : i + 64], v_depth[i : i + 64]) for i in range(0, len(v_seg), 64)]
    stats: CalibrationStats = fit_calibration(uno, batches, metrics=ALL_METRICS, num_classes=num_classes)
    temperatures = _fit_temperatures(models, val)
    manifest = {
        "command": command or command_line(),
        "env_id": meta.env_id,
        "seed": cfg.seed,
        "config": asdict(cfg),
        "data": {"dir": str(data_dir), "train_frames": int(len(train[2])), "val_frames": int(len(v_seg)),
                 "collect_seed": meta.seed, "width": meta.width, "height": meta.height, "fog_levels": meta.fog_levels},
        "class_names": list(meta.class_names),
        "class_colors": [list(c) for c in meta.class_colors],
        "max_depth": meta.max_depth,
        "class_weights": None if weights is None else [round(float(w), 4) for w in weights],
        "calibration": CALIBRATION_NOTE,
        "validation": {k: r["best_val"] for k, r in records.items()},
        "temperatures": temperatures,
        "train_seconds": round(time.time() - t0, 1),
        "torch_version": torch.__version__,
        "records": records,
    }
    save_weights(out, models, stats, temperatures, manifest, cfg.model)
    return manifest


@torch.no_grad()
def _fit_temperatures(models: dict, val) -> dict[str, float]:
    from uno_gym.fusion import fit_temperature

    rgb, depth, seg = val
    out = {}
    for kind in ("rgb", "depth", "ssma", "fusenet"):
        logits = [_forward(kind, models[kind], rgb[i : i + 64], depth[i : i + 64]) for i in range(0, len(seg), 64)]
        labels = [seg[i : i + 64] for i in range(0, len(seg), 64)]
        out[kind] = float(fit_temperature(logits, labels))
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_env(p, "environment the dataset was collected from (checked against it): an id or its family")
    p.add_argument("--data", required=True, help="dataset directory (with train/ and val/ splits)")
    add_out(p, "output directory for weights, logs and checkpoints", required=True)
    p.add_argument("--seed", type=int, default=TrainConfig.seed, help="training seed")
    p.add_argument("--epochs", type=int, default=TrainConfig.epochs, help="epochs per segmentation model")
    p.add_argument("--tempnet-epochs", type=int, default=TrainConfig.tempnet_epochs, help="epochs per TempNet")
    p.add_argument("--batch-size", type=int, default=TrainConfig.batch_size, help="batch size")
    p.add_argument("--max-train-frames", type=int, default=None, help="cap on training frames")
    p.add_argument("--threads", type=int, default=TrainConfig.threads, help="torch CPU threads")
    p.add_argument("--class-weighting", choices=CLASS_WEIGHTINGS, default=TrainConfig.class_weighting,
                   help="segmentation loss class weights from train-split frequencies")
    p.add_argument("--learning-rate", dest="lr", type=float, default=TrainConfig.lr,
                   help="Adam learning rate of the segmentation models")
    p.add_argument("--net-width", dest="width", metavar="CHANNELS", type=int, default=ModelConfig.width,
                   help="SegNet expert network width (channels)")
    p.add_argument("--tempnet-width", type=int, default=ModelConfig.tempnet_width, help="TempNet width")
    p.add_argument("--fusenet-width", type=int, default=ModelConfig.fusenet_width, help="FuseNet width")
    p.add_argument("--ssma-width", type=int, default=ModelConfig.ssma_width, help="SSMA width")


def run(args: argparse.Namespace) -> int:
    from .dataset import read_meta

    meta = read_meta(args.data, "train")
    if meta.env_id != args.env_id:
        raise ValueError(f"dataset {args.data} was collected from {meta.env_id}, not {args.env_id}")
    model = ModelConfig(width=args.width, tempnet_width=args.tempnet_width, fusenet_width=args.fusenet_width,
                        ssma_width=args.ssma_width)
    cfg = TrainConfig(seed=args.seed, epochs=args.epochs, tempnet_epochs=args.tempnet_epochs,
                      batch_size=args.batch_size, max_train_frames=args.max_train_frames, threads=args.threads,
                      class_weighting=args.class_weighting, lr=args.lr, model=model)
    manifest = train_perception(args.data, args.out, cfg, command=command_line())
    print(json.dumps(manifest["validation"], indent=2))
    return 0
