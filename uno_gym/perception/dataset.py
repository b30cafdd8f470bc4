"""RGB-D segmentation datasets on disk: chunked, compressed HDF5 files written atomically.

A split lives in ``DIR/<split>/`` as ``chunk_00000.h5``, ``chunk_00001.h5``, ... plus ``meta.json``.
Each chunk is written to a temporary file and renamed into place, so an interrupted collection never
leaves a half-written chunk, and each chunk's content depends only on (seed, split, chunk index), so
resuming reproduces exactly the frames an uninterrupted run would have written.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import h5py
import numpy as np

from uno_gym.provenance import write_json_atomic

FIELDS = ("rgb", "depth", "segmentation", "fog", "state_id", "scene")
LEGACY_SCENE = -1
"""``scene`` of frames collected before scenes were recorded (one episode per chunk, its seed not stored)."""
SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class DatasetMeta:
    """What a split holds and how it was made (stored as ``meta.json`` and on every chunk)."""

    env_id: str
    split: str
    frames: int
    chunk_frames: int
    seed: int
    width: int
    height: int
    max_depth: float
    fog_levels: tuple[float, ...]
    class_names: tuple[str, ...]
    class_colors: tuple[tuple[int, int, int], ...]
    package_version: str
    scene_frames: int = 0
    """Frames recorded per scene (one reset from the split's seed block); 0: a legacy split without scene ids."""

    @property
    def num_chunks(self) -> int:
        return -(-self.frames // self.chunk_frames)


def split_dir(root: str | Path, split: str) -> Path:
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; valid: {SPLITS}")
    return Path(root) / split


def chunk_path(root: str | Path, split: str, index: int) -> Path:
    return split_dir(root, split) / f"chunk_{index:05d}.h5"


def write_meta(root: str | Path, meta: DatasetMeta) -> None:
    d = split_dir(root, meta.split)
    d.mkdir(parents=True, exist_ok=True)
    write_json_atomic(d / "meta.json", asdict(meta))


def read_meta(root: str | Path, split: str) -> DatasetMeta:
    path = split_dir(root, split) / "meta.json"
    if not path.exists():
        raise ValueError(f"no dataset split at {path.parent} (missing meta.json); run `uno-gym perception collect` first")
    raw = json.loads(path.read_text())
    raw["fog_levels"] = tuple(raw["fog_levels"])
    raw["class_names"] = tuple(raw["class_names"])
    raw["class_colors"] = tuple(tuple(c) for c in raw["class_colors"])
    return DatasetMeta(**raw)


def write_chunk(root: str | Path, split: str, index: int, arrays: dict[str, np.ndarray], meta: DatasetMeta) -> Path:
    """Write one chunk atomically (temporary file, then rename)."""
    final = chunk_path(root, split, index)
    tmp = final.with_suffix(".h5.tmp")
    with h5py.File(tmp, "w") as f:
        for name in FIELDS:
            a = arrays[name]
            f.create_dataset(name, data=a, compression="gzip", compression_opts=4, shuffle=True,
                             chunks=(min(len(a), 64), *a.shape[1:]) if a.ndim > 1 else None)
        f.attrs["meta"] = json.dumps(asdict(meta))
        f.attrs["chunk_index"] = index
    os.replace(tmp, final)
    return final


def completed_chunks(root: str | Path, split: str) -> list[int]:
    """Indices of the fully written chunks of a split (temporary leftovers are ignored)."""
    d = split_dir(root, split)
    if not d.exists():
        return []
    return sorted(int(p.stem.split("_")[1]) for p in d.glob("chunk_*.h5"))


def load_split(root: str | Path, split: str) -> tuple[dict[str, np.ndarray], DatasetMeta]:
    """All frames of a split as arrays (rgb uint8 N,H,W,3; depth float32 N,H,W,1; segmentation int64 N,H,W;
    fog float32 N; state_id int64 N: frames sharing a state_id are one simulator state at several fogs;
    scene int64 N: the episode seed the frame's scene was reset with, ``LEGACY_SCENE`` in legacy splits)."""
    meta = read_meta(root, split)
    idx = completed_chunks(root, split)
    if len(idx) < meta.num_chunks:
        raise ValueError(
            f"split {split!r} at {split_dir(root, split)} is incomplete ({len(idx)}/{meta.num_chunks} chunks); "
            "rerun the same `uno-gym perception collect` command to resume"
        )
    parts: dict[str, list[np.ndarray]] = {k: [] for k in FIELDS}
    for i in idx[: meta.num_chunks]:
        try:
            with h5py.File(chunk_path(root, split, i), "r") as f:
                n = len(f["fog"])
                for k in FIELDS:
                    parts[k].append(np.full(n, LEGACY_SCENE, np.int64) if k == "scene" and k not in f else f[k][()])
        except (OSError, KeyError) as err:
            raise ValueError(f"corrupted dataset chunk {chunk_path(root, split, i)}: {err}") from err
    out = {k: np.concatenate(v) for k, v in parts.items()}
    out["segmentation"] = out["segmentation"].astype(np.int64)
    out["depth"] = out["depth"].astype(np.float32)
    return out, meta


def scene_ids(root: str | Path, split: str) -> np.ndarray:
    """The ``scene`` of every frame of a split, read without its images (``LEGACY_SCENE`` in legacy splits)."""
    meta = read_meta(root, split)
    parts = []
    for i in completed_chunks(root, split)[: meta.num_chunks]:
        with h5py.File(chunk_path(root, split, i), "r") as f:
            parts.append(f["scene"][()] if "scene" in f else np.full(len(f["fog"]), LEGACY_SCENE, np.int64))
    return np.concatenate(parts) if parts else np.zeros(0, np.int64)
