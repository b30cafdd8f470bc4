"""Backends of the study: local processes (forkserver, or in-process for one worker) or Ray actors.

Each yields finished episode records as they come; the caller owns the log. Ray lives in ``ray_backend``,
imported only when asked for.
"""

from __future__ import annotations

import os
import signal
from collections.abc import Iterator, Sequence

from uno_gym.agents.engine.plan import Task
from uno_gym.agents.engine.worker import EpisodeWorker, WorkerSpec

BACKENDS = ("local", "ray")

_WORKER: EpisodeWorker | None = None
_WORKER_ERROR: BaseException | None = None


def _init_worker(spec: WorkerSpec) -> None:
    global _WORKER, _WORKER_ERROR
    # Ctrl-C reaches the whole process group: the parent alone handles it (terminating the pool), so workers
    # neither print a KeyboardInterrupt each nor die one by one while the parent still hands out episodes
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        _WORKER = EpisodeWorker(spec)
    except Exception as err:  # noqa: BLE001 - re-raised with the first task (a failing initializer makes Pool respawn forever)
        _WORKER_ERROR = err


def _run_task(task: Task) -> dict:
    if _WORKER is None:
        raise RuntimeError(f"worker failed to start: {_WORKER_ERROR!r}") from _WORKER_ERROR
    return _WORKER.run(task)


def run_local(spec: WorkerSpec, tasks: Sequence[Task], workers: int) -> Iterator[dict]:
    """Episode records as they finish, from ``workers`` processes (forkserver) or in-process for one worker.

    Interrupted (KeyboardInterrupt) or closed early, it stops at once: the pool is terminated (its workers are
    killed mid-episode; those episodes were never logged, so ``--resume`` runs them again).
    """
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
    ctx.set_forkserver_preload(["torch", "stable_baselines3", "uno_gym.agents.policy.load", "uno_gym.perception.loader",
                                "uno_gym.wrappers", "uno_gym.agents.engine.worker"])
    with ctx.Pool(min(workers, len(tasks)), initializer=_init_worker, initargs=(spec,)) as pool:  # exit: terminate
        yield from pool.imap_unordered(_run_task, tasks, chunksize=1)


def run_tasks(spec: WorkerSpec, tasks: Sequence[Task], workers: int, backend: str = "local",
              ray_address: str | None = None) -> Iterator[dict]:
    """Dispatch to the chosen backend (``local`` multiprocessing or ``ray``)."""
    if backend == "local":
        return run_local(spec, tasks, workers)
    if backend == "ray":
        from uno_gym.agents.engine.ray_backend import run_ray

        return run_ray(spec, tasks, workers, ray_address)
    raise ValueError(f"unknown backend {backend!r}; valid: {list(BACKENDS)}")


def default_workers() -> int:
    """All cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1
