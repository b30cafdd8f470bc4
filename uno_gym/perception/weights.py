"""Trained perception on disk: one state-dict file per network plus calibration and a manifest.

Layout of a weights directory: ``<kind>.pt`` for kind in rgb, depth, fusenet, ssma, tempnet_rgb,
tempnet_depth; ``calibration.json`` (deviation-ratio statistics); ``manifest.json`` (command, seed,
data, model config, class table, scalar temperatures, validation figures, and ``sha256``: the SHA-256 of
every other file). Shipped weights live in ``uno_gym/weights/<env>/``.

Integrity: ``save_weights`` records the SHA-256 of each file it writes in the manifest, and ``load_models``
checks them before any file is read (a mismatch raises ``ValueError`` naming the file); the shipped
directories must carry them. The same helpers (``sha256_file``, ``verify_sha256``) guard the shipped
policies, which are Stable-Baselines3 zips and therefore unpickle code when loaded.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import fields
from pathlib import Path

import torch

from uno_gym.catalog import env_entry, shipped_weights_root
from uno_gym.models.config import KINDS, ModelConfig, build
from uno_gym.models.switches import LEGACY_TIE_TOLERANCE
from uno_gym.provenance import sha256_file, write_json_atomic

SHIPPED = shipped_weights_root()
MANIFEST_KEYS = ("class_names", "max_depth", "model_config", "temperatures")
"""Keys every weights manifest must have."""


def shipped_dir(env: str) -> Path:
    """Directory of the weights shipped for ``env`` ("Drive", "Navigate" or a full env id)."""
    return SHIPPED / env_entry(env).folder


def is_shipped(path: str | Path) -> bool:
    """Whether ``path`` lies inside the package's shipped weights (where sha256 records are mandatory)."""
    try:
        Path(path).resolve().relative_to(SHIPPED)
    except ValueError:
        return False
    return True


def file_hashes(directory: str | Path, names: Iterable[str]) -> dict[str, str]:
    """``{name: sha256}`` for the files ``names`` of ``directory`` (sorted by name)."""
    directory = Path(directory)
    return {name: sha256_file(directory / name) for name in sorted(names)}


def verify_sha256(directory: str | Path, manifest: dict, names: Iterable[str] | None = None,
                  required: bool = False, manifest_name: str = "manifest.json") -> None:
    """Check files of ``directory`` against the manifest's ``"sha256"`` map before they are used.

    ``names``: the files to check (default: every file the map lists); each must be listed when ``required``
    or when the map exists. Without a map nothing is checked unless ``required``. Raises ``ValueError``
    naming the file on a missing record, a missing file or a mismatch.
    """
    directory = Path(directory)
    where = directory / manifest_name
    hashes = manifest.get("sha256")
    if hashes is None:
        if required:
            raise ValueError(f"{where} has no 'sha256' records; refusing to load unverified files from {directory}")
        return
    if not isinstance(hashes, dict):
        raise ValueError(f"{where}: 'sha256' must map file names to hex digests, got {type(hashes).__name__}")
    for name in (sorted(hashes) if names is None else names):
        if Path(name).name != name:
            raise ValueError(f"{where}: sha256 record {name!r} is not a plain file name")
        if name not in hashes:
            raise ValueError(f"{where} has no sha256 record for {name}; recorded: {', '.join(sorted(hashes))}")
        f = directory / name
        if not f.is_file():
            raise ValueError(f"file {f} listed in {where} is missing")
        actual = sha256_file(f)
        if actual != str(hashes[name]).lower():
            raise ValueError(f"sha256 mismatch for {f}: {where} records {hashes[name]}, the file has {actual} "
                             "(damaged or replaced; re-download or retrain it)")


def save_weights(out: str | Path, models: dict, stats, temperatures: dict, manifest: dict, cfg: ModelConfig) -> None:
    """Write every model's weights, the calibration statistics and the manifest (with their sha256) to ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for kind, model in models.items():
        torch.save({k: v.detach().clone() for k, v in model.state_dict().items()}, out / f"{kind}.pt")
    stats.save(out / "calibration.json")
    files = sorted(f"{k}.pt" for k in models)
    manifest = {**manifest, "model_config": cfg.to_dict(), "temperatures": temperatures, "files": files,
                "sha256": file_hashes(out, [*files, "calibration.json"])}
    write_json_atomic(out / "manifest.json", manifest, default=str)


def read_manifest(path: str | Path) -> dict:
    """The manifest of a weights directory (ValueError if missing or unreadable)."""
    f = Path(path) / "manifest.json"
    if not f.exists():
        raise ValueError(f"no perception weights at {Path(path)} (missing manifest.json)")
    try:
        manifest = json.loads(f.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"corrupted manifest {f}: {err}") from err
    if not isinstance(manifest, dict):
        raise ValueError(f"corrupted manifest {f}: expected a JSON object, got {type(manifest).__name__}")
    missing = [k for k in MANIFEST_KEYS if k not in manifest]
    if missing:
        raise ValueError(f"manifest {f} lacks {', '.join(missing)}; a weights manifest has {', '.join(MANIFEST_KEYS)}")
    return manifest


def recorded_tie_tolerance(manifest: dict) -> tuple[float, float]:
    """The pooling tie tolerance a weights manifest's networks run with: the one recorded in its model config, or
    ``LEGACY_TIE_TOLERANCE`` (1 %) for weights saved before it was recorded (every result up to protocol v1)."""
    return tuple(manifest["model_config"].get("tie_tolerance", LEGACY_TIE_TOLERANCE))


def load_models(path: str | Path, kinds: tuple[str, ...] = KINDS) -> tuple[dict[str, torch.nn.Module], dict]:
    """Build and load the networks ``kinds`` from a weights directory (eval mode); returns (models, manifest).

    Every file with a sha256 record in the manifest (all of them for the shipped weights, which must have
    records) is verified first; a mismatch raises ``ValueError`` naming the file.
    """
    path = Path(path)
    manifest = read_manifest(path)
    unknown = [k for k in kinds if k not in KINDS]
    if unknown:
        raise ValueError(f"unknown model kind(s) {unknown}; valid: {', '.join(KINDS)}")
    verify_sha256(path, manifest, [*(f"{k}.pt" for k in kinds), "calibration.json"], required=is_shipped(path))
    known = {f.name for f in fields(ModelConfig)}
    saved = {k: v for k, v in manifest["model_config"].items() if k in known}
    saved.setdefault("ssma_min_gate", 1)  # weights saved before the gate floor existed had none
    saved["tie_tolerance"] = recorded_tie_tolerance(manifest)
    cfg = ModelConfig(**saved)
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
