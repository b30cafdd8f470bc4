"""Ray backend of the study engine: one actor per worker (env + front-ends + policy), the same episode queue.

``uno-gym evaluate ENV --backend ray [--ray-address ADDR]`` (``pip install 'uno-gym[ray]'``). On a cluster,
start Ray on every node (``ray start --head`` / ``ray start --address HEAD:6379``), install uno-gym the same
way on each, and pass ``--ray-address auto`` from the head node; policy and weights paths must exist on
every node (the shipped ones do). ``--workers`` sets the number of actors (default: the cluster's CPUs).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

from .plan import Task
from .worker import EpisodeWorker, WorkerSpec


def run_ray(spec: WorkerSpec, tasks: Sequence[Task], workers: int, address: str | None = None) -> Iterator[dict]:
    """Episode records as they finish on a pool of Ray actors (joins ``address``, or a local Ray)."""
    try:
        import ray
        from ray.util import ActorPool
    except ImportError as err:  # pragma: no cover - depends on the install
        raise ValueError("the ray backend needs Ray: pip install 'uno-gym[ray]'") from err
    if not tasks:
        return
    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    n = workers if workers and workers > 0 else max(1, int(ray.cluster_resources().get("CPU", 1)))
    actor_cls = ray.remote(num_cpus=1)(EpisodeWorker)
    actors = [actor_cls.remote(spec) for _ in range(min(n, len(tasks)))]
    try:
        pool = ActorPool(actors)
        yield from pool.map_unordered(lambda actor, task: actor.run.remote(task), list(tasks))
    finally:
        for a in actors:
            ray.kill(a)
