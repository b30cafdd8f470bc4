"""Faults on the study engine: Ray workers and nodes that die mid-study, and SIGINT followed by ``--resume``.

Every faulty run is compared with one uninterrupted local run of the same config: the episode records must be
identical (success, return, steps, deviation, scene hash per (condition, front-end, seed)), because an
episode's record depends on its seed alone, never on which worker ran it, how often, or in which order.

Scale: the shipped Navigate policy and the oracle front-end (no perception weights to train), default frames,
six episodes; each test is one or two short studies. ``FRONT_ENDS`` may list learned front-ends too.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import threading
import time

import pytest
from conftest import ENV

from uno_gym.agents.engine import ray_backend
from uno_gym.agents.engine.run import EvalConfig, run_study

pytestmark = pytest.mark.slow

EPISODES = 6
CONDITIONS = ("fog_0", "fog_100")  # the oracle's pairs under fog_100 reuse fog_0's: six episodes to run
FRONT_ENDS = ("oracle",)
SEED = EvalConfig.seed
STOP_LIMIT_S = 2.0
"""What the engine promises: SIGINT to process exit."""
STOP_MARGIN_S = 0.5
"""Slack on a shared, loaded 2-core machine for this test's own polling and the kernel reaping the child
(measured stops are 0.2-0.5 s: the engine reacts in ~30 ms, the rest is interpreter exit)."""


def _cfg(workers: int = 1) -> EvalConfig:
    """The config ``uno-gym evaluate`` builds from ``_cli_args`` (same config hash)."""
    return EvalConfig(env_id=ENV, episodes=EPISODES, conditions=CONDITIONS, front_ends=FRONT_ENDS, workers=workers,
                      video=False)


def _cli_args(out, workers: int, *extra: str) -> list[str]:
    return [sys.executable, "-m", "uno_gym.cli", "evaluate", ENV, "--seeds", f"1000-{999 + EPISODES}", "--conditions",
            ",".join(CONDITIONS), "--front-ends", ",".join(FRONT_ENDS), "--workers", str(workers), "--no-video",
            "--out", str(out), *extra]


def _log_lines(out) -> list[dict]:
    path = out / "episodes.jsonl"
    return [json.loads(line) for line in path.read_bytes().splitlines() if line.strip()] if path.exists() else []


def _by_key(records) -> dict:
    return {(r["condition"], r["front_end"], r["seed"]): r for r in records}


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """One uninterrupted local run (in-process worker); its results and its episode log."""
    out = tmp_path_factory.mktemp("reference")
    results = run_study(_cfg(), out, progress=False)
    records = _log_lines(out)
    assert len(records) == EPISODES * len(FRONT_ENDS)
    return results, _by_key(records)


def _assert_same_study(results: dict, out, reference) -> None:
    ref_results, ref_records = reference
    records = _log_lines(out)
    assert len(records) == len(ref_records), "every episode logged exactly once"
    assert _by_key(records) == ref_records
    assert results["pairs"] == ref_results["pairs"]
    assert results["config_hash"] == ref_results["config_hash"]


# ---------------------------------------------------------------------- Ray: dead actors and nodes
@pytest.fixture
def ray_mod():
    ray = pytest.importorskip("ray")  # the optional extra uno-gym[ray]
    if ray.is_initialized():
        ray.shutdown()
    yield ray
    ray.shutdown()


def test_ray_replaces_a_crashed_actor_and_retries_its_episode(reference, ray_mod, tmp_path, monkeypatch, caplog):
    """An actor process that dies mid-episode (``os._exit``, as a segfault or an OOM kill would)."""
    marker = tmp_path / "crashed"
    monkeypatch.setattr(ray_backend, "_TEST_EXIT_ON", ((CONDITIONS[0], FRONT_ENDS[0], SEED + 2), str(marker)))
    ray_mod.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    caplog.set_level(logging.WARNING, logger=ray_backend.__name__)
    results = run_study(_cfg(workers=2), tmp_path / "ray", progress=False, backend="ray")
    assert marker.exists(), "the chosen episode crashed its worker once"
    assert "requeued (retry 1 of 3)" in caplog.text
    assert results["run"]["backend"] == "ray"
    _assert_same_study(results, tmp_path / "ray", reference)


def test_ray_episode_that_keeps_killing_workers_ends_the_run(ray_mod, tmp_path, monkeypatch):
    """Bounded retries: an episode whose worker dies every time ends the run with a clear error."""
    monkeypatch.setattr(ray_backend, "RETRIES", 1)
    monkeypatch.setattr(ray_backend, "_TEST_EXIT_ON", ((CONDITIONS[0], FRONT_ENDS[0], SEED), None))  # every time
    ray_mod.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    cfg = EvalConfig(env_id=ENV, episodes=1, conditions=CONDITIONS[:1], front_ends=FRONT_ENDS, workers=1, video=False)
    with pytest.raises(RuntimeError, match=r"episode \('fog_0', 'oracle', \d+\) lost its worker 2 times"):
        run_study(cfg, tmp_path / "ray", progress=False, backend="ray")
    assert _log_lines(tmp_path / "ray") == []


def test_ray_survives_losing_a_node(reference, ray_mod, tmp_path, caplog):
    """A two-node cluster (head 1 CPU + worker node 1 CPU) loses its worker node after the first episode; a
    fresh node joins a moment later. The lost node's episode is rerun; the study equals the local one."""
    from ray.cluster_utils import Cluster

    fast_failure = {"health_check_period_ms": 200, "health_check_failure_threshold": 5,
                    "health_check_initial_delay_ms": 0}
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "_system_config": fast_failure})
    try:
        node = cluster.add_node(num_cpus=1)
        ray_mod.init(address=cluster.address, include_dashboard=False, log_to_driver=False)
        cluster.wait_for_nodes()
        out = tmp_path / "ray"
        events: list[str] = []
        actor_ready = threading.Event()

        class ReadyOnNode(logging.Handler):  # the scheduler says when an actor is up and hands it an episode
            def emit(self, record):
                if record.getMessage().endswith(f"ready on node {node.node_id}"):
                    actor_ready.set()

        handler = ReadyOnNode()
        logging.getLogger(ray_backend.__name__).addHandler(handler)
        caplog.set_level(logging.INFO, logger=ray_backend.__name__)
        outcome: dict = {}

        def study():  # in a thread: Cluster.add_node must run in the main thread (it installs signal handlers)
            try:
                outcome["results"] = run_study(_cfg(workers=2), out, progress=False, backend="ray")
            except BaseException as err:  # noqa: BLE001 - re-raised below
                outcome["error"] = err

        runner = threading.Thread(target=study, daemon=True)
        runner.start()
        try:
            if actor_ready.wait(timeout=240):
                time.sleep(0.1)  # its first episode is under way
                cluster.remove_node(node)  # the raylet and its workers go
                events.append(f"node removed after {len(_log_lines(out))} episodes")
                cluster.add_node(num_cpus=1)  # a replacement machine joins
            runner.join(timeout=300)
        finally:
            logging.getLogger(ray_backend.__name__).removeHandler(handler)
        assert not runner.is_alive(), "the study hung"
        if "error" in outcome:
            raise outcome["error"]
        results = outcome["results"]
        assert events and events[0].startswith("node removed"), events
        assert int(events[0].split()[3]) < EPISODES, "the node died mid-study"
        assert "ray backend: worker lost (" in caplog.text  # an episode in flight was lost and requeued
        _assert_same_study(results, out, reference)
    finally:
        ray_mod.shutdown()
        cluster.shutdown()


# ---------------------------------------------------------------------- SIGINT, then --resume
def _default_sigint():
    """Children of a shell started in the background inherit SIGINT ignored (Python then keeps it so)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.parametrize("backend, workers", [("local", 1), ("local", 2), ("ray", 2)])
def test_sigint_stops_within_2s_and_resume_completes_the_study(reference, tmp_path, backend, workers):
    """``uno-gym evaluate`` interrupted after its first episode, then rerun with ``--resume``."""
    if backend == "ray":
        pytest.importorskip("ray")
    out = tmp_path / "run"
    err_path = tmp_path / "stderr.txt"
    with open(err_path, "w") as err:
        proc = subprocess.Popen(_cli_args(out, workers, "--backend", backend), stdout=subprocess.DEVNULL, stderr=err,
                                preexec_fn=_default_sigint, start_new_session=True,
                                env={**os.environ, "OMP_NUM_THREADS": "1"})
    try:
        deadline = time.time() + 240
        while time.time() < deadline and proc.poll() is None and not _log_lines(out):
            time.sleep(0.02)
        assert proc.poll() is None, f"the run ended before it could be interrupted: {err_path.read_text()[-2000:]}"
        sent = time.monotonic()
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=30)
        stop_s = time.monotonic() - sent
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    stderr = err_path.read_text()
    print(f"{backend}, workers={workers}: SIGINT -> exit in {stop_s:.2f} s")
    assert rc == 130 and "interrupted:" in stderr and "--resume" in stderr, stderr[-2000:]
    assert "Traceback" not in stderr
    assert stop_s < STOP_LIMIT_S + STOP_MARGIN_S, f"stopping took {stop_s:.2f} s"
    # nothing left behind: the pool's workers and fork server, or the local Ray, are gone with the run
    deadline = time.time() + 5
    while time.time() < deadline:
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.1)
    else:
        pytest.fail("processes of the interrupted run are still alive")
    # the log is intact (whole lines only) and holds a strict part of the study
    logged = _log_lines(out)
    assert (out / "episodes.jsonl").read_bytes().endswith(b"\n")
    assert 1 <= len(logged) < EPISODES
    assert all(reference[1][k] == r for k, r in _by_key(logged).items())
    res = subprocess.run(_cli_args(out, workers, "--backend", backend, "--resume"), capture_output=True, text=True,
                         timeout=300, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert res.returncode == 0, res.stderr[-2000:]
    results = json.loads((out / "results.json").read_text())
    assert results["run"]["episodes_resumed"] == len(logged)
    assert results["run"]["episodes_run"] == EPISODES - len(logged) and results["run"]["backend"] == backend
    _assert_same_study(results, out, reference)
