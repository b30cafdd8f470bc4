"""Collect an RGB-D segmentation dataset by driving the autopilot with exploration noise.

Train and validation frames use fog 0 and fog 50 only (the paper's in-distribution split); test
frames render every simulator state at fog 0, 50 and 100 so the evaluation can compare conditions
on identical scenes. Resumable: rerun the same command after an interruption.
"""

from __future__ import annotations

import argparse

import numpy as np
from tqdm import tqdm

from uno_gym.catalog import TRAIN_FOGS

from .dataset import SPLITS, DatasetMeta, completed_chunks, write_chunk, write_meta

SPLIT_FOGS = {"train": TRAIN_FOGS, "val": TRAIN_FOGS, "test": (*TRAIN_FOGS, 100.0)}
SPLIT_SALT = {"train": 0, "val": 1, "test": 2}
FRAME_STRIDE = 3  # control steps between recorded frames (decorrelates consecutive frames)


def _noisy_autopilot(env, rng: np.random.Generator, noise: float) -> np.ndarray:
    a = env.unwrapped.autopilot() + rng.normal(0.0, noise, 2)
    return np.clip(a, -1, 1).astype(np.float32)


def collect_chunk(env_id: str, meta: DatasetMeta, index: int, env_kwargs: dict | None = None) -> dict[str, np.ndarray]:
    """Frames of one chunk; deterministic in (meta.seed, meta.split, index)."""
    import gymnasium as gym

    import uno_gym  # noqa: F401

    ss = np.random.SeedSequence([meta.seed, SPLIT_SALT[meta.split], index])
    rng = np.random.default_rng(ss)
    env = gym.make(env_id, width=meta.width, height=meta.height, max_depth=meta.max_depth, **(env_kwargs or {}))
    fogs = meta.fog_levels
    multi_fog = meta.split == "test"
    per_state = len(fogs) if multi_fog else 1
    n = min(meta.chunk_frames, meta.frames - index * meta.chunk_frames)
    out = {
        "rgb": np.zeros((n, meta.height, meta.width, 3), np.uint8),
        "depth": np.zeros((n, meta.height, meta.width, 1), np.float16),
        "segmentation": np.zeros((n, meta.height, meta.width), np.uint8),
        "fog": np.zeros(n, np.float32),
        "state_id": np.zeros(n, np.int64),
    }
    k = 0
    state = index * meta.chunk_frames
    while k < n:
        env.reset(seed=int(rng.integers(2**31)))
        noise = float(rng.uniform(0.05, 0.35))
        done = False
        while not done and k < n:
            for _ in range(FRAME_STRIDE):
                _, _, term, trunc, _ = env.step(_noisy_autopilot(env, rng, noise))
                done = term or trunc
                if done:
                    break
            if done:
                break
            levels = fogs if multi_fog else (float(rng.choice(fogs)),)
            for fog in levels[: min(per_state, n - k)]:
                rgb, depth, seg = env.unwrapped.render_sensors(fog)
                out["rgb"][k], out["depth"][k], out["segmentation"][k] = rgb, depth, seg
                out["fog"][k], out["state_id"][k] = fog, state
                k += 1
            state += 1
    env.close()
    return out


def collect(env_id: str, out: str, frames: int, split: str, seed: int, width: int = 64, height: int = 64,
            chunk_frames: int = 240, progress: bool = True, stop_after_chunks: int | None = None) -> DatasetMeta:
    """Collect (or resume collecting) ``frames`` frames of ``split`` into ``out``."""
    import gymnasium as gym

    import uno_gym

    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; valid: {SPLITS}")
    if frames <= 0 or chunk_frames <= 0:
        raise ValueError("frames and chunk_frames must be positive")
    if env_id not in gym.registry or not env_id.startswith("uno_gym/"):
        raise ValueError(f"unknown environment {env_id!r}; valid: {list(uno_gym.envs.ENV_IDS)}")
    probe = gym.make(env_id, width=width, height=height)
    u = probe.unwrapped
    meta = DatasetMeta(
        env_id=env_id, split=split, frames=frames, chunk_frames=chunk_frames, seed=seed, width=width, height=height,
        max_depth=u.max_depth, fog_levels=SPLIT_FOGS[split], class_names=tuple(u.class_names),
        class_colors=tuple(tuple(int(x) for x in c) for c in u.class_colors), package_version=uno_gym.__version__,
    )
    probe.close()
    from .dataset import read_meta

    try:
        old = read_meta(out, split)
    except ValueError:
        old = None
    if old is not None and old != meta:
        raise ValueError(f"{out}/{split} already holds a different dataset ({old}); choose another --out")
    write_meta(out, meta)
    done = set(completed_chunks(out, split))
    todo = [i for i in range(meta.num_chunks) if i not in done]
    bar = tqdm(total=frames, initial=sum(min(chunk_frames, frames - i * chunk_frames) for i in done),
               desc=f"collect {split}", unit="frame", disable=not progress)
    for count, i in enumerate(todo):
        if stop_after_chunks is not None and count >= stop_after_chunks:
            break
        arrays = collect_chunk(env_id, meta, i)
        write_chunk(out, split, i, arrays, meta)
        bar.update(len(arrays["fog"]))
    bar.close()
    return meta


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("env_id", help="environment id, e.g. uno_gym/Drive-v0")
    p.add_argument("--out", required=True, help="dataset directory")
    p.add_argument("--frames", type=int, default=4000, help="frames in this split")
    p.add_argument("--split", choices=SPLITS, default="train", help="which split to collect")
    p.add_argument("--seed", type=int, default=0, help="base seed (each chunk derives its own)")
    p.add_argument("--width", type=int, default=64, help="frame width")
    p.add_argument("--height", type=int, default=64, help="frame height")
    p.add_argument("--chunk-frames", type=int, default=240, help="frames per HDF5 chunk (unit of resume)")


def run(args: argparse.Namespace) -> int:
    meta = collect(args.env_id, args.out, args.frames, args.split, args.seed, args.width, args.height,
                   args.chunk_frames)
    print(f"{meta.split}: {meta.frames} frames of {meta.env_id} in {args.out}/{meta.split}")
    return 0
