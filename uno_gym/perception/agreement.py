"""Whether a front-end's maps are a function of its input: the same frames down every arithmetic path.

A path is one way of running the networks that should not change the result: the batch size, the backend
(the eager modules or the fast path), oneDNN on or off (a machine without it, e.g. ARM, takes the plain
kernels) and the number of threads. ``path_outputs`` runs frames down each; ``compare_paths`` gives, for the
worst pair of paths, the share of pixels whose fused argmax agrees and the largest change of a probability.
Used by ``benchmarks/backend_agreement.py`` (hundreds of rendered frames) and by the tests (a few).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterable
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import torch

AGREEMENT_TARGET = 0.9999
"""Share of pixels whose fused class may not move between any two paths."""
MAX_DP_TARGET = 1e-3
"""Largest change of any class probability allowed between any two paths."""


@dataclass(frozen=True)
class Path:
    """One arithmetic path: ``backend`` ("eager" or "auto", the fast path), ``batch`` frames per call,
    ``onednn`` (torch's mkldnn kernels on or off; the fast path does not use them), ``threads``."""

    backend: str
    batch: int
    onednn: bool = True
    threads: int = 1

    @property
    def name(self) -> str:
        return f"{self.backend} b{self.batch} t{self.threads}" + ("" if self.onednn else " no-oneDNN")


def default_paths(batches: Iterable[int] = (1, 7, 64), threads: Iterable[int] = (1, 2)) -> tuple[Path, ...]:
    """Every combination of backend, batch size, oneDNN (eager only) and thread count."""
    out = []
    for t, b in itertools.product(threads, batches):
        out += [Path("eager", b, True, t), Path("eager", b, False, t), Path("auto", b, True, t)]
    return tuple(out)


SPANNING_PATHS = "eager/1,eager/7,eager/64,eager/64/no-onednn,eager/7/t2,auto/1,auto/7/t2,auto/64"
"""Fewer paths that still pair every kind of difference: batch 1, 7, 64; eager and fast; oneDNN off; 2 threads."""


def parse_paths(text: str) -> tuple[Path, ...]:
    """``"eager/1,eager/64/no-onednn,auto/7/t2"`` -> paths: backend/batch, then optional ``no-onednn`` and ``tN``."""
    out = []
    for item in (t.strip() for t in text.split(",") if t.strip()):
        backend, batch, *flags = item.split("/")
        if backend not in ("eager", "auto") or not batch.isdigit() or int(batch) < 1:
            raise ValueError(f"bad path {item!r}: backend/batch[/no-onednn][/tN], backend eager or auto, batch >= 1")
        onednn, threads = True, 1
        for flag in flags:
            if flag == "no-onednn":
                onednn = False
            elif flag.startswith("t") and flag[1:].isdigit() and int(flag[1:]) >= 1:
                threads = int(flag[1:])
            else:
                raise ValueError(f"bad path flag {flag!r} in {item!r}: valid flags are no-onednn and tN (threads)")
        out.append(Path(backend, int(batch), onednn, threads))
    return tuple(out)


@contextmanager
def _torch_state(onednn: bool, threads: int):
    """torch's oneDNN flag and thread count set for a block, restored afterwards."""
    old_onednn, old_threads = torch.backends.mkldnn.enabled, torch.get_num_threads()
    torch.backends.mkldnn.enabled = onednn
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.backends.mkldnn.enabled = old_onednn
        torch.set_num_threads(old_threads)


def run_path(predict: Callable, rgb: np.ndarray, depth: np.ndarray, path: Path) -> np.ndarray:
    """``predict(rgb, depth) -> (probs, deltas)`` over all frames, ``path.batch`` at a time -> probs (N, C, H, W)."""
    with _torch_state(path.onednn, path.threads):
        return np.concatenate([predict(rgb[i:i + path.batch], depth[i:i + path.batch])[0]
                               for i in range(0, len(rgb), path.batch)])


def path_outputs(load: Callable[[str], object], rgb: np.ndarray, depth: np.ndarray,
                 paths: Iterable[Path] = default_paths()) -> dict[Path, np.ndarray]:
    """Probabilities of every frame on every path; ``load(backend)`` builds the front-end for a backend."""
    front_ends = {}
    out = {}
    for path in paths:
        if path.backend not in front_ends:
            front_ends[path.backend] = load(path.backend)
        out[path] = run_path(front_ends[path.backend].predict, rgb, depth, path)
    return out


def compare_paths(outputs: dict[Path, np.ndarray]) -> dict:
    """The worst pair of paths: lowest argmax agreement (share of pixels) and largest |Δp|, each with its pair."""
    labels = {p: o.argmax(1) for p, o in outputs.items()}
    worst_agree, worst_dp = (1.0, None), (0.0, None)
    for a, b in itertools.combinations(outputs, 2):
        agree = float((labels[a] == labels[b]).mean())
        dp = float(np.abs(outputs[a] - outputs[b]).max())
        if agree < worst_agree[0] or worst_agree[1] is None:
            worst_agree = (agree, (a.name, b.name))
        if dp > worst_dp[0] or worst_dp[1] is None:
            worst_dp = (dp, (a.name, b.name))
    return {"paths": len(outputs), "frames": int(next(iter(outputs.values())).shape[0]),
            "argmax_agree_worst": worst_agree[0], "worst_agree_pair": list(worst_agree[1] or ()),
            "max_dp_worst": worst_dp[0], "worst_dp_pair": list(worst_dp[1] or ()),
            "meets_target": worst_agree[0] >= AGREEMENT_TARGET and worst_dp[0] <= MAX_DP_TARGET}


def rendered_frames(env_id: str, frames_per_fog: int, fogs: Iterable[float] = (0.0, 50.0, 100.0),
                    seed: int = 1000, every: int = 3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frames along autopilot episodes (sky, far field and close range alike): every ``every``-th step of
    episodes from ``seed`` on, ``frames_per_fog`` per fog level -> (rgb, depth, fog per frame)."""
    import gymnasium as gym

    import uno_gym  # noqa: F401  (registers the environments)

    rgb, depth, fog_of = [], [], []
    for fog in fogs:
        env = gym.make(env_id, fog=float(fog))
        episode_seed, taken = seed, 0
        while taken < frames_per_fog:
            obs, _ = env.reset(seed=episode_seed)
            episode_seed, step, done = episode_seed + 1, 0, False
            while not done and taken < frames_per_fog:
                if step % every == 0:
                    rgb.append(obs["rgb"])
                    depth.append(obs["depth"])
                    fog_of.append(float(fog))
                    taken += 1
                obs, _, terminated, truncated, _ = env.step(env.unwrapped.autopilot())
                step, done = step + 1, terminated or truncated
        env.close()
    return np.stack(rgb), np.stack(depth), np.asarray(fog_of)
