"""The study engine: episodes as units of work, handed to workers as they free up.

An episode is ``(condition, front-end, seed)`` with ``seed = base seed + k``: its scene and its per-step
sensor noise depend on that seed alone, never on the number of workers or the order they run in. Each
worker process holds its environments, the front-ends it has been asked for (one torch thread) and the
policy, and runs whole episodes; the main process only hands out tasks and appends each finished episode
to an append-only JSONL log (``fsync`` per line), so a killed run loses at most the episodes in flight
and ``--resume`` continues where it stopped.

Pairs whose input does not depend on the condition (the oracle under every condition, the depth expert
under conditions that only touch RGB, the RGB expert under depth-only ones) are derived from the
condition grid (``input_signature``), run once and reported with ``"reused_from"``.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from uno_gym import conditions as cond_lib

ORACLE = "oracle"
FRONT_END_INPUTS: dict[str, tuple[str, ...]] = {ORACLE: (), "rgb": ("rgb",), "depth": ("depth",)}
"""Which sensor streams each front-end reads (others: both); the oracle reads ground truth only."""
BACKENDS = ("local", "ray")


@dataclass(frozen=True)
class Task:
    """One episode: the unit of work."""

    condition: str
    front_end: str
    seed: int
    index: int
    """k in ``seed = base seed + k``."""

    @property
    def key(self) -> tuple[str, str, int]:
        """Identity of the episode in the log."""
        return (self.condition, self.front_end, self.seed)


@dataclass(frozen=True)
class WorkerSpec:
    """Everything a worker needs to build its env, front-ends and policy (picklable)."""

    env_id: str
    policy: str
    env_kwargs: dict = field(default_factory=dict)
    semantic_size: int = 32
    weights: str | None = None


# ---------------------------------------------------------------------- which pairs are one measurement
def front_end_inputs(front_end: str) -> tuple[str, ...]:
    """The sensor streams ``front_end`` reads: () for the oracle, ("rgb",), ("depth",) or both."""
    return FRONT_END_INPUTS.get(front_end, ("rgb", "depth"))


def _stream_view(c: cond_lib.Condition, modality: str, base_fog: float) -> tuple:
    """What one condition does to one sensor stream (fog is an RGB effect: depth is z-buffer, fog-free)."""
    corrupt = (c.corruption, c.severity) if c.modality == modality else None
    if modality == "rgb":
        fog = c.fog if c.corruption is None else base_fog
        return (round(float(fog), 6), corrupt)
    return (corrupt,)


def input_signature(condition: str, front_end: str, base_fog: float = 0.0) -> tuple:
    """What ``front_end`` sees under ``condition``, step by step, as a comparable value.

    Two conditions with equal signatures give ``front_end`` bit-identical inputs for the same seed, hence
    the same episode: it is measured once. ``base_fog``: the env's own fog (used by corruption conditions).
    """
    schedule = (cond_lib.resolve_schedule(condition) if cond_lib.is_schedule_name(condition)
                else ((0, cond_lib.resolve(condition)),))
    sig = []
    for modality in front_end_inputs(front_end):
        steps: list[tuple[int, tuple]] = []
        for start, c in schedule:
            view = _stream_view(c, modality, base_fog)
            if not steps or steps[-1][1] != view:
                steps.append((start, view))
        sig.append((modality, tuple(steps)))
    return tuple(sig)


def reuse_map(conditions: Sequence[str], front_ends: Sequence[str], base_fog: float = 0.0) -> dict[tuple[str, str], str]:
    """(condition, front-end) -> the earlier condition whose episodes it reuses (absent: measured)."""
    out: dict[tuple[str, str], str] = {}
    for fe in front_ends:
        first: dict[tuple, str] = {}
        for c in conditions:
            sig = input_signature(c, fe, base_fog)
            if sig in first:
                out[(c, fe)] = first[sig]
            else:
                first[sig] = c
    return out


def plan(conditions: Sequence[str], front_ends: Sequence[str], episodes: int, seed: int,
         base_fog: float = 0.0) -> tuple[list[Task], dict[tuple[str, str], str]]:
    """The episodes to run (reused pairs left out) and the reuse map.

    Seed-major: every pair's episode k is queued before any pair's episode k+1, so a run cut short at any
    point holds a paired, balanced study of fewer seeds rather than a complete study of some conditions.
    """
    reuse = reuse_map(conditions, front_ends, base_fog)
    tasks = [Task(c, fe, seed + k, k) for k in range(episodes) for c in conditions for fe in front_ends
             if (c, fe) not in reuse]
    return tasks, reuse


# ---------------------------------------------------------------------- one episode
def scene_hash(env: Any) -> str:
    """Short hash of the compiled scene and the initial state (equal across front-ends for one seed)."""
    base = env.unwrapped
    m, d = base.model, base.data
    h = hashlib.sha1()
    for arr in (m.geom_type, m.geom_size, m.geom_pos, m.geom_quat, m.geom_rgba, m.body_pos, m.body_quat, d.qpos):
        h.update(np.ascontiguousarray(arr).tobytes())
    return h.hexdigest()[:16]


def run_episode(env: Any, policy: Any, task: Task) -> dict:
    """Run one episode of ``task`` on a ``PerceptionObservation`` env; the per-episode record."""
    obs, _ = env.reset(seed=task.seed, options={"condition": task.condition})
    record = {"condition": task.condition, "front_end": task.front_end, "seed": task.seed, "episode": task.index,
              "scene_hash": scene_hash(env)}
    ret, steps, dev = 0.0, 0, {}
    while True:
        action, _ = policy.predict(obs, deterministic=True)
        obs, reward, term, trunc, info = env.step(action)
        ret += float(reward)
        steps += 1
        for name, v in info.get("deviation", {}).items():
            dev[name] = dev.get(name, 0.0) + float(v)
        if term or trunc:
            break
    record.update({"success": bool(info.get("is_success", False)), "collision": bool(info.get("collision", False)),
                   "return": ret, "steps": steps, "deviation": {k: v / steps for k, v in dev.items()},
                   "reused_from": None})
    return record


class EpisodeWorker:
    """Holds envs (one without RGB-D for the oracle), front-ends and the policy; runs one task at a time."""

    def __init__(self, spec: WorkerSpec) -> None:
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        import torch

        from .policy import load_policy

        torch.set_num_threads(1)
        self.spec = spec
        self.policy = load_policy(spec.policy)
        self._envs: dict[str, Any] = {}
        self._front_ends: dict[str, Any] = {}

    def _front_end(self, name: str, num_classes: int):
        if name not in self._front_ends:
            from uno_gym.perception import load_front_end
            from uno_gym.perception.frontend import OracleFrontEnd

            if name == ORACLE:
                self._front_ends[name] = OracleFrontEnd(num_classes)
            else:
                family = self.spec.env_id.split("/")[-1].split("-")[0]
                self._front_ends[name] = load_front_end(name, env=family, weights=self.spec.weights)
        return self._front_ends[name]

    def env(self, front_end: str):
        """The perception-wrapped env for ``front_end`` (built once per worker)."""
        if front_end not in self._envs:
            import gymnasium as gym

            import uno_gym  # noqa: F401  (registers the envs)
            from uno_gym.wrappers import PerceptionObservation

            kwargs = dict(self.spec.env_kwargs)
            if front_end == ORACLE:
                kwargs["render_rgbd"] = False  # ground truth only: one segmentation pass, no RGB-D
            else:
                kwargs["render_segmentation"] = False  # learned perception never reads the ground truth
            base = gym.make(self.spec.env_id, **kwargs)
            size = (self.spec.semantic_size, self.spec.semantic_size)
            self._envs[front_end] = PerceptionObservation(
                base, self._front_end(front_end, len(base.unwrapped.class_names)), size)
        return self._envs[front_end]

    def run(self, task: Task) -> dict:
        """Run one episode."""
        return run_episode(self.env(task.front_end), self.policy, task)

    def close(self) -> None:
        """Close the envs."""
        for env in self._envs.values():
            env.close()
        self._envs.clear()


# ---------------------------------------------------------------------- backends
_WORKER: EpisodeWorker | None = None
_WORKER_ERROR: BaseException | None = None


def _init_worker(spec: WorkerSpec) -> None:
    global _WORKER, _WORKER_ERROR
    try:
        _WORKER = EpisodeWorker(spec)
    except Exception as err:  # noqa: BLE001 - re-raised with the first task (a failing initializer makes Pool respawn forever)
        _WORKER_ERROR = err


def _run_task(task: Task) -> dict:
    if _WORKER is None:
        raise RuntimeError(f"worker failed to start: {_WORKER_ERROR!r}") from _WORKER_ERROR
    return _WORKER.run(task)


def run_local(spec: WorkerSpec, tasks: Sequence[Task], workers: int) -> Iterator[dict]:
    """Episode records as they finish, from ``workers`` processes (forkserver) or in-process for one worker."""
    if not tasks:
        return
    if workers <= 1:
        worker = EpisodeWorker(spec)
        try:
            for t in tasks:
                yield worker.run(t)
        finally:
            worker.close()
        return
    import multiprocessing as mp

    ctx = mp.get_context("forkserver")
    # imported once in the fork server, so each worker starts without re-importing torch, SB3, the envs
    ctx.set_forkserver_preload(["torch", "stable_baselines3", "uno_gym.agents.policy", "uno_gym.perception.loader",
                                "uno_gym.wrappers", "uno_gym.agents.engine"])
    with ctx.Pool(min(workers, len(tasks)), initializer=_init_worker, initargs=(spec,)) as pool:
        yield from pool.imap_unordered(_run_task, tasks, chunksize=1)


def run_tasks(spec: WorkerSpec, tasks: Sequence[Task], workers: int, backend: str = "local",
              ray_address: str | None = None) -> Iterator[dict]:
    """Dispatch to the chosen backend (``local`` multiprocessing or ``ray``)."""
    if backend == "local":
        return run_local(spec, tasks, workers)
    if backend == "ray":
        from .ray_backend import run_ray

        return run_ray(spec, tasks, workers, ray_address)
    raise ValueError(f"unknown backend {backend!r}; valid: {list(BACKENDS)}")


def default_workers() -> int:
    """All cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


# ---------------------------------------------------------------------- one writer per output folder
class OutputLock:
    """An exclusive ``flock`` on ``DIR/.lock`` for a run's lifetime, so two runs never append to one log.

    The kernel drops the lock when its process dies, so a killed run never leaves a stale lock behind.
    """

    def __init__(self, out_dir: str | Path) -> None:
        self.path = Path(out_dir) / ".lock"
        self._fd: int | None = None

    def __enter__(self) -> OutputLock:
        import fcntl

        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 32).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise ValueError(f"another run (pid {holder}) is writing to {self.path.parent}; "
                             "wait for it to finish, or use another --out") from None
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        self._fd = fd
        return self

    def __exit__(self, *exc: object) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing releases the flock
            self._fd = None


# ---------------------------------------------------------------------- the crash-safe log
class EpisodeLog:
    """Append-only JSONL of finished episodes, one ``fsync``ed line each; tolerant of a torn last line."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    def load(self) -> dict[tuple[str, str, int], dict]:
        """Finished episodes by (condition, front-end, seed); cuts a torn last line off the file."""
        if not self.path.exists():
            return {}
        raw = self.path.read_bytes()
        end = raw.rfind(b"\n") + 1
        if end < len(raw):  # the run died mid-write: drop the partial line
            with open(self.path, "r+b") as f:
                f.truncate(end)
        out = {}
        for line in raw[:end].splitlines():
            if line.strip():
                rec = json.loads(line)
                out[(rec["condition"], rec["front_end"], int(rec["seed"]))] = rec
        return out

    def reset(self) -> None:
        """Start an empty log."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "wb") as f:
            f.flush()
            os.fsync(f.fileno())

    def append(self, record: dict) -> None:
        """Durably append one record."""
        line = (json.dumps(record, sort_keys=True) + "\n").encode()
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, line)
            os.fsync(fd)
        finally:
            os.close(fd)


def write_json_atomic(path: str | Path, data: Any) -> None:
    """Write JSON via a temporary file and ``os.replace`` (readers never see a half-written file)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w") as f:
        json.dump(data, f, indent=2)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def config_hash(config: dict) -> str:
    """Stable hash of a JSON-able config."""
    return hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()[:16]


def file_hash(path: str | Path) -> str:
    """sha256 of a file's bytes (short)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def assemble(records: Iterable[dict], conditions: Sequence[str], front_ends: Sequence[str],
             reuse: dict[tuple[str, str], str], summarize: Callable[[list[dict]], dict]) -> dict[str, dict]:
    """``pairs["<condition>|<front-end>"]``: summary + ``episodes`` (by seed); reused pairs copy their source."""
    by_pair: dict[tuple[str, str], list[dict]] = {}
    for r in records:
        by_pair.setdefault((r["condition"], r["front_end"]), []).append(r)
    pairs: dict[str, dict] = {}
    for c in conditions:
        for fe in front_ends:
            src = reuse.get((c, fe))
            eps = sorted(by_pair.get((src or c, fe), []), key=lambda e: e["seed"])
            if not eps:
                continue
            if src is not None:
                eps = [{**e, "condition": c, "reused_from": src} for e in eps]
            pairs[f"{c}|{fe}"] = {"condition": c, "front_end": fe, "reused_from": src, **summarize(eps), "episodes": eps}
    return pairs
