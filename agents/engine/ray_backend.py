"""Ray backend of the study engine: one actor per worker (env + front-ends + policy), the same episode queue.

``uno-gym evaluate ENV --backend ray [--ray-address ADDR]`` (``pip install 'uno-gym[ray]'``). On a cluster,
start Ray on every node (``ray start --head`` / ``ray start --address HEAD:6379``), install uno-gym the same
way on each, and pass ``--ray-address auto`` from the head node; policy and weights paths must exist on
every node (the shipped ones do). ``--workers`` sets the number of actors (default: the cluster's CPUs).

Faults: an actor that dies (crash, OOM kill, its node lost) is replaced by a new one and the episode it
was running goes back to the front of the queue. An episode's record depends on its task (seed) alone, so
the retried episode is the one an uninterrupted run logs. An episode whose worker dies ``RETRIES + 1``
times ends the run with an error, as does a worker whose constructor fails (a configuration error, not a
fault). While the cluster has fewer free CPUs than ``--workers``, replacements wait for a CPU and the
live actors drain the queue; if no actor is alive and none starts for ``STALL_TIMEOUT`` seconds, the
run ends with an error. The episodes logged so far stay in the log for ``--resume``.
"""

from __future__ import annotations

import logging
import os
import time
from collections import deque
from collections.abc import Iterator, Sequence

from uno_gym.agents.engine.plan import Task
from uno_gym.agents.engine.worker import EpisodeWorker, WorkerSpec

log = logging.getLogger(__name__)

RETRIES = 3
"""Times one episode is rerun after the worker running it died, before the run gives up."""
STALL_TIMEOUT = 600.0
"""Seconds without any live actor (all dead, replacements unscheduled) before the run gives up."""
WAIT_S = 0.1
"""Poll period of the scheduler: ``ray.wait`` sees a Ctrl-C only when it returns."""

_TEST_EXIT_ON: tuple[tuple[str, str, int], str | None] | None = None
"""Test-only fault: ``(task key, marker path)``; the first actor to finish that task creates the marker and
exits the process (``os._exit``) instead of returning the record, as a crash mid-episode would (marker
``None``: every actor that runs it exits)."""


class RayEpisodeWorker(EpisodeWorker):
    """The episode worker as a Ray actor: ``ready`` to learn it started, and the test-only crash."""

    def __init__(self, spec: WorkerSpec, exit_on: tuple[tuple[str, str, int], str | None] | None = None) -> None:
        super().__init__(spec)
        self._exit_on = exit_on

    def ready(self) -> str:
        """Where the actor runs (node id), once its policy is loaded."""
        import ray

        return ray.get_runtime_context().get_node_id()

    def run(self, task: Task) -> dict:
        record = super().run(task)
        if self._exit_on is not None and tuple(task.key) == tuple(self._exit_on[0]):
            marker = self._exit_on[1]
            try:
                if marker is not None:
                    os.close(os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
            except FileExistsError:
                return record  # crashed once already: the retry goes through
            os._exit(1)
        return record


def _shutdown_local_ray(ray) -> None:
    """``ray.shutdown()`` of the local Ray this run started, without waiting out its monitor's grace period.

    Its autoscaler monitor spends its whole 1 s grace period on SIGTERM; with no autoscaling it holds
    nothing, so it is killed outright first (Ray internals, hence the fallback to a plain shutdown).
    """
    try:
        from ray._private import ray_constants
        from ray._private import worker as ray_worker

        for info in ray_worker._global_node.all_processes.get(ray_constants.PROCESS_TYPE_MONITOR, []):
            info.process.kill()
            info.process.wait(timeout=1)
    except Exception:  # noqa: BLE001 - another Ray version: the slower plain shutdown below
        pass
    ray.shutdown()


def run_ray(spec: WorkerSpec, tasks: Sequence[Task], workers: int, address: str | None = None) -> Iterator[dict]:
    """Episode records as they finish on Ray actors (joins ``address``, or a local Ray); dead actors are replaced."""
    try:
        import ray
        from ray import exceptions as rex
    except ImportError as err:  # pragma: no cover - depends on the install
        raise ValueError("the ray backend needs Ray: pip install 'uno-gym[ray]'") from err
    if not tasks:
        return
    own_ray = not ray.is_initialized()
    if own_ray:
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    # a lost worker, as opposed to an episode that raised (RayTaskError: a bug, re-raised as is)
    lost = tuple(getattr(rex, name) for name in ("RayActorError", "WorkerCrashedError", "NodeDiedError",
                                                 "ObjectLostError", "LocalRayletDiedError", "OutOfMemoryError")
                 if hasattr(rex, name))
    n = workers if workers and workers > 0 else max(1, int(ray.cluster_resources().get("CPU", 1)))
    n = min(n, len(tasks))
    actor_cls = ray.remote(num_cpus=1, max_restarts=0)(RayEpisodeWorker)
    queue: deque[Task] = deque(tasks)
    tries: dict[tuple, int] = {}
    starting: dict = {}  # ready ref -> actor
    running: dict = {}  # run ref -> (actor, task)
    idle: list = []
    actors: list = []
    start_failures = 0

    def start() -> None:
        actor = actor_cls.remote(spec, _TEST_EXIT_ON)
        actors.append(actor)
        starting[actor.ready.remote()] = actor

    def drop(actor) -> None:
        ray.kill(actor, no_restart=True)
        actors.remove(actor)

    left, last_alive = len(tasks), time.monotonic()
    try:
        for _ in range(n):
            start()
        while left:
            while idle and queue:
                actor = idle.pop()
                task = queue.popleft()
                running[actor.run.remote(task)] = (actor, task)
            done, _ = ray.wait([*starting, *running], num_returns=1, timeout=WAIT_S)
            if running or idle:
                last_alive = time.monotonic()
            elif time.monotonic() - last_alive > STALL_TIMEOUT:
                raise RuntimeError(f"ray backend: no worker alive for {STALL_TIMEOUT:.0f} s and none could start "
                                   f"(cluster CPUs: {ray.cluster_resources().get('CPU', 0)}); {left} episodes "
                                   "left: the log holds the rest, rerun with --resume")
            if not done:
                continue
            ref = done[0]
            if ref in starting:
                actor = starting.pop(ref)
                try:
                    node = ray.get(ref)
                except lost as err:
                    drop(actor)
                    if getattr(err, "actor_init_failed", False):  # its constructor raised: no retry
                        raise RuntimeError(f"ray backend: a worker failed to start: {err}") from err
                    start_failures += 1
                    if start_failures > RETRIES * n:
                        raise RuntimeError(f"ray backend: {start_failures} workers in a row died while "
                                           f"starting: {err}") from err
                    log.warning("ray backend: a worker died while starting (%s); starting another",
                                type(err).__name__)
                    if len(actors) < min(n, left):
                        start()
                    continue
                start_failures = 0
                log.info("ray backend: worker ready on node %s", node)
                idle.append(actor)
                continue
            actor, task = running.pop(ref)
            try:
                record = ray.get(ref)
            except lost as err:
                drop(actor)
                tries[task.key] = tries.get(task.key, 0) + 1
                if tries[task.key] > RETRIES:
                    raise RuntimeError(f"ray backend: episode {task.key} lost its worker {tries[task.key]} times "
                                       f"(last: {type(err).__name__}); giving up") from err
                log.warning("ray backend: worker lost (%s) running episode %s; requeued (retry %d of %d), "
                            "starting a replacement", type(err).__name__, task.key, tries[task.key], RETRIES)
                queue.appendleft(task)
                if len(actors) < min(n, left):
                    start()
                continue
            idle.append(actor)
            left -= 1
            yield record
    except (KeyboardInterrupt, GeneratorExit):  # interrupted, or closed early by the caller
        for actor in actors:  # ends the episodes in flight too
            ray.kill(actor, no_restart=True)
        actors.clear()
        if own_ray:  # the run is stopping: its own local Ray goes now (at exit, Ray sleeps 0.5 s first)
            _shutdown_local_ray(ray)
        raise
    finally:
        for actor in actors:
            ray.kill(actor, no_restart=True)
