"""Collect an RGB-D segmentation dataset by driving the autopilot with exploration noise.

A split is many short scenes: each resets the environment with a seed from the split's own block
(``perception_train`` / ``_val`` / ``_test`` in ``uno_gym.catalog.SEED_BLOCKS``), drives a random
warm-up and records a few frames, so frames of one scene are correlated and scenes are the unit of
the evaluation's bootstrap. Train and validation frames use fog 0 and fog 50 only (the paper's
in-distribution split); test frames render every simulator state at fog 0, 50 and 100 so the
evaluation can compare conditions on identical scenes. Resumable: rerun the same command after an
interruption.
"""

from __future__ import annotations

import argparse

import numpy as np
from tqdm import tqdm

from uno_gym import catalog
from uno_gym.catalog import TRAIN_FOGS
from uno_gym.options import add_env, add_frames, add_out

from .dataset import SPLITS, DatasetMeta, completed_chunks, write_chunk, write_meta

SPLIT_FOGS = {"train": TRAIN_FOGS, "val": TRAIN_FOGS, "test": (*TRAIN_FOGS, 100.0)}
SPLIT_SALT = {"train": 0, "val": 1, "test": 2}
FRAME_STRIDE = 3  # control steps between recorded frames (decorrelates consecutive frames)


SCENE_FRAMES = {"train": 8, "val": 4, "test": 6}
"""Default frames per scene: a short piece of one episode, so a split of a few hundred frames spans over a hundred
scenes (the test split's 6 are 2 simulator states x 3 fogs)."""
SCENES_PER_SEED = 100_000
"""Scene j of a split collected with ``--seed k`` resets with ``perception_<split>.start + SCENES_PER_SEED * k + j``."""
WARMUP_STEPS = 90
"""A scene's first frame follows 0..WARMUP_STEPS control steps (drawn per scene), so scenes do not all start at
the spawn point."""


def _noisy_autopilot(env, rng: np.random.Generator, noise: float) -> np.ndarray:
    a = env.unwrapped.autopilot() + rng.normal(0.0, noise, 2)
    return np.clip(a, -1, 1).astype(np.float32)


def scene_seed(split: str, seed: int, scene: int) -> int:
    """The episode seed of scene ``scene`` of ``split`` collected with base ``seed`` (inside the split's block)."""
    block = catalog.seed_block(f"perception_{split}")
    value = block.start + SCENES_PER_SEED * seed + scene
    if not 0 <= scene < SCENES_PER_SEED or value not in block:
        raise ValueError(f"scene {scene} of seed {seed} falls outside the {block.name} block "
                         f"{block.start}..{block.stop - 1}; use fewer scenes (< {SCENES_PER_SEED}) or a smaller --seed")
    return value


def check_scene_frames(split: str, scene_frames: int) -> int:
    """``scene_frames`` if a scene of ``split`` can hold that many frames (test: whole states at every fog)."""
    per_state = len(SPLIT_FOGS[split]) if split == "test" else 1
    if scene_frames <= 0 or scene_frames % per_state:
        raise ValueError(f"scene_frames must be a positive multiple of {per_state} for the {split} split "
                         f"(each state is rendered at {per_state} fog level(s)), got {scene_frames}")
    return scene_frames


def scene_frames(env, meta: DatasetMeta, scene: int):
    """Yield the (rgb, depth, segmentation, fog, state_id) frames of one scene; deterministic in
    (meta.seed, meta.split, scene) and independent of chunking, so a resumed collection is identical."""
    rng = np.random.default_rng(np.random.SeedSequence([meta.seed, SPLIT_SALT[meta.split], scene]))
    episode_seed = scene_seed(meta.split, meta.seed, scene)
    fogs = meta.fog_levels
    levels_per_state = len(fogs) if meta.split == "test" else 1
    states = meta.scene_frames // levels_per_state
    noise = float(rng.uniform(0.05, 0.35))
    env.reset(seed=episode_seed)

    def advance(steps: int) -> None:
        for _ in range(steps):
            _, _, term, trunc, _ = env.step(_noisy_autopilot(env, rng, noise))
            if term or trunc:  # the scene's layout stays: drive it again from its start
                env.reset(seed=episode_seed)

    advance(int(rng.integers(WARMUP_STEPS + 1)))
    for k in range(states):
        advance(FRAME_STRIDE)
        levels = fogs if levels_per_state > 1 else (float(rng.choice(fogs)),)
        for fog in levels:
            rgb, depth, seg = env.unwrapped.render_sensors(fog)
            yield rgb, depth, seg, fog, scene * states + k


def collect_chunk(env_id: str, meta: DatasetMeta, index: int, env_kwargs: dict | None = None) -> dict[str, np.ndarray]:
    """Frames of one chunk (frames index*chunk_frames onward): the scenes overlapping it, replayed from their reset."""
    import gymnasium as gym

    import uno_gym  # noqa: F401

    env = gym.make(env_id, width=meta.width, height=meta.height, max_depth=meta.max_depth, **(env_kwargs or {}))
    first = index * meta.chunk_frames
    n = min(meta.chunk_frames, meta.frames - first)
    out = {
        "rgb": np.zeros((n, meta.height, meta.width, 3), np.uint8),
        "depth": np.zeros((n, meta.height, meta.width, 1), np.float16),
        "segmentation": np.zeros((n, meta.height, meta.width), np.uint8),
        "fog": np.zeros(n, np.float32),
        "state_id": np.zeros(n, np.int64),
        "scene": np.zeros(n, np.int64),
    }
    sf = meta.scene_frames
    for scene in range(first // sf, (first + n - 1) // sf + 1):
        for pos, (rgb, depth, seg, fog, state) in enumerate(scene_frames(env, meta, scene)):
            k = scene * sf + pos - first
            if 0 <= k < n:
                out["rgb"][k], out["depth"][k], out["segmentation"][k] = rgb, depth, seg
                out["fog"][k], out["state_id"][k] = fog, state
                out["scene"][k] = scene_seed(meta.split, meta.seed, scene)
    env.close()
    return out


def collect(env_id: str, out: str, frames: int, split: str, seed: int, width: int = 64, height: int = 64,
            chunk_frames: int = 240, progress: bool = True, stop_after_chunks: int | None = None,
            scene_frames: int | None = None) -> DatasetMeta:
    """Collect (or resume collecting) ``frames`` frames of ``split`` into ``out``, ``scene_frames`` per scene
    (default ``SCENE_FRAMES[split]``), each scene reset from the split's own seed block."""
    import gymnasium as gym

    import uno_gym

    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; valid: {SPLITS}")
    if frames <= 0 or chunk_frames <= 0:
        raise ValueError("frames and chunk_frames must be positive")
    if seed < 0:
        raise ValueError(f"seed must be non-negative, got {seed}")
    per_scene = check_scene_frames(split, SCENE_FRAMES[split] if scene_frames is None else scene_frames)
    scene_seed(split, seed, -(-frames // per_scene) - 1)  # the last scene must fit the block
    if env_id not in gym.registry or not env_id.startswith("uno_gym/"):
        raise ValueError(f"unknown environment {env_id!r}; valid: {list(uno_gym.envs.ENV_IDS)}")
    probe = gym.make(env_id, width=width, height=height)
    u = probe.unwrapped
    meta = DatasetMeta(
        env_id=env_id, split=split, frames=frames, chunk_frames=chunk_frames, seed=seed, width=width, height=height,
        max_depth=u.max_depth, fog_levels=SPLIT_FOGS[split], class_names=tuple(u.class_names),
        class_colors=tuple(tuple(int(x) for x in c) for c in u.class_colors), package_version=uno_gym.__version__,
        scene_frames=per_scene,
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
    add_env(p)
    add_out(p, "dataset directory", required=True)
    p.add_argument("--frames", type=int, default=4000, help="frames in this split")
    p.add_argument("--split", choices=SPLITS, default="train", help="which split to collect")
    p.add_argument("--seed", type=int, default=0, help="base seed (each chunk derives its own)")
    add_frames(p, 64)
    p.add_argument("--chunk-frames", type=int, default=240, help="frames per HDF5 chunk (unit of resume)")
    p.add_argument("--scene-frames", type=int, default=None,
                   help=f"frames per scene (one reset each; default per split: {SCENE_FRAMES})")


def run(args: argparse.Namespace) -> int:
    meta = collect(args.env_id, args.out, args.frames, args.split, args.seed, args.width, args.height,
                   args.chunk_frames, scene_frames=args.scene_frames)
    scenes = -(-meta.frames // meta.scene_frames)
    print(f"{meta.split}: {meta.frames} frames of {meta.env_id} from {scenes} scenes in {args.out}/{meta.split}")
    return 0
