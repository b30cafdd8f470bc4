"""Trained perception on disk: one state-dict file per network plus calibration and a manifest.

Layout of a weights directory: ``<kind>.pt`` for kind in rgb, depth, fusenet, ssma, tempnet_rgb,
tempnet_depth; ``calibration.json`` (deviation-ratio statistics); ``manifest.json`` (command, seed,
data, model config, class table, scalar temperatures, validation figures). Shipped weights live in
``uno_gym/weights/<env>/``.
"""

from __future__ import annotations

import json
from dataclasses import fields
from pathlib import Path

import torch

from uno_gym.models.config import KINDS, ModelConfig, build

SHIPPED = Path(__file__).resolve().parent.parent / "weights"
ENV_NAMES = {"Drive": "uno_gym/Drive-v0", "Navigate": "uno_gym/Navigate-v0"}


def shipped_dir(env: str) -> Path:
    """Directory of the weights shipped for ``env`` ("Drive", "Navigate" or a full env id)."""
    short = {v: k for k, v in ENV_NAMES.items()}.get(env, env)
    if short not in ENV_NAMES:
        raise ValueError(f"unknown environment {env!r}; valid: {list(ENV_NAMES)} or {list(ENV_NAMES.values())}")
    return SHIPPED / short.lower()


def save_weights(out: str | Path, models: dict, stats, temperatures: dict, manifest: dict, cfg: ModelConfig) -> None:
    """Write every model's weights, the calibration statistics and the manifest to ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for kind, model in models.items():
        torch.save({k: v.detach().clone() for k, v in model.state_dict().items()}, out / f"{kind}.pt")
    stats.save(out / "calibration.json")
    manifest = {**manifest, "model_config": cfg.to_dict(), "temperatures": temperatures,
                "files": sorted(f"{k}.pt" for k in models)}
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2, default=str))


def read_manifest(path: str | Path) -> dict:
    """The manifest of a weights directory (ValueError if missing or unreadable)."""
    f = Path(path) / "manifest.json"
    if not f.exists():
        raise ValueError(f"no perception weights at {Path(path)} (missing manifest.json)")
    try:
        return json.loads(f.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"corrupted manifest {f}: {err}") from err


def load_models(path: str | Path, kinds: tuple[str, ...] = KINDS) -> tuple[dict[str, torch.nn.Module], dict]:
    """Build and load the networks ``kinds`` from a weights directory (eval mode); returns (models, manifest)."""
    path = Path(path)
    manifest = read_manifest(path)
    known = {f.name for f in fields(ModelConfig)}
    cfg = ModelConfig(**{k: v for k, v in manifest["model_config"].items() if k in known})
    num_classes = len(manifest["class_names"])
    models = {}
    for kind in kinds:
        f = path / f"{kind}.pt"
        if not f.exists():
            raise ValueError(f"weights file {f} is missing")
        try:
            state = torch.load(f, map_location="cpu", weights_only=True)
        except Exception as err:  # noqa: BLE001
            raise ValueError(f"corrupted weights file {f}: {err}") from err
        model = build(kind, cfg, num_classes)
        try:
            model.load_state_dict(state)
        except RuntimeError as err:
            raise ValueError(f"weights file {f} does not match the {kind} model of {path}/manifest.json: {err}") from err
        models[kind] = model.eval()
    return models, manifest
