"""The study engine: per-episode seeds, reuse derived from the condition grid, crash-safe log, resume, backends."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import gymnasium as gym
import numpy as np
import pytest
from conftest import ENV

from uno_gym import conditions as cond_lib
from uno_gym.agents.engine import plan, store, worker
from uno_gym.agents.engine.run import STUDY_SCHEDULES, EvalConfig, run_study

SMALL = {"width": 32, "height": 32, "max_episode_steps": 25}  # gym.make caps episodes: fast tests


def _cfg(root, **kw) -> EvalConfig:
    base = dict(env_id=ENV, episodes=2, conditions=("fog_0", "impulse_noise"), front_ends=("oracle", "rgb", "uno"),
                workers=1, semantic_size=16, env_kwargs=SMALL, weights=str(root / "weights"), video=False)
    return EvalConfig(**{**base, **kw})


def _pairs(results: dict) -> dict:
    return {k: v for k, v in results["pairs"].items()}


def test_reuse_is_derived_from_the_condition_grid():
    conds = (*cond_lib.names(), *STUDY_SCHEDULES, "depth_sensor_failing")
    fes = ("oracle", "rgb", "depth", "uno++")
    reuse = plan.reuse_map(conds, fes)
    first = conds[0]
    assert all(reuse[(c, "oracle")] == first for c in conds[1:])
    assert not any((c, "uno++") in reuse for c in conds)
    for c in conds:
        sched = cond_lib.resolve_schedule(c) if cond_lib.is_schedule_name(c) else ((0, cond_lib.resolve(c)),)
        touches_depth = any(x.modality == "depth" for _, x in sched)
        touches_rgb = any(x.modality == "rgb" or x.fog > 0 for _, x in sched)
        assert ((c, "depth") in reuse) == (c != first and not touches_depth), c
        assert ((c, "rgb") in reuse) == (c != first and not touches_rgb), c
    # the same depth corruption under two names would be one measurement; a different severity would not
    assert plan.input_signature("depth_shot_noise", "depth") != plan.input_signature("depth_gaussian_noise", "depth")
    tasks, reuse = plan.plan(("fog_0", "snow"), ("oracle", "depth", "rgb"), 4, 100)
    assert {(t.condition, t.front_end) for t in tasks} == {("fog_0", "oracle"), ("fog_0", "depth"), ("fog_0", "rgb"),
                                                          ("snow", "rgb")}
    assert sorted(t.seed for t in tasks if t.front_end == "rgb" and t.condition == "snow") == [100, 101, 102, 103]
    # seed-major: any prefix of the queue is a paired study over fewer seeds
    assert [t.seed for t in tasks] == sorted(t.seed for t in tasks)
    assert {(t.condition, t.front_end) for t in tasks[:4]} == {(t.condition, t.front_end) for t in tasks}


def test_fog_leaves_depth_untouched_so_reuse_is_sound():
    import uno_gym  # noqa: F401

    frames = {}
    for cond in ("fog_0", "fog_100", "snow"):
        env = gym.make(ENV, **SMALL)
        obs, _ = env.reset(seed=3, options={"condition": cond})
        frames[cond] = obs
        env.close()
    np.testing.assert_array_equal(frames["fog_0"]["depth"], frames["fog_100"]["depth"])
    np.testing.assert_array_equal(frames["fog_0"]["depth"], frames["snow"]["depth"])
    assert not np.array_equal(frames["fog_0"]["rgb"], frames["fog_100"]["rgb"])


def test_same_seed_same_scene_and_noise_whatever_the_actions():
    """What makes front-ends comparable: scene and per-step sensor noise depend on the seed alone."""
    import uno_gym  # noqa: F401

    runs = []
    for actions in (np.zeros(2), np.array([1.0, -1.0])):
        env = gym.make(ENV, condition="impulse_noise", **SMALL)
        obs, _ = env.reset(seed=7)
        record = [worker.scene_hash(env), obs["rgb"].copy()]
        for _ in range(5):
            env.step(actions)
            record.append(env.unwrapped._noise_rng.bit_generator.state["state"]["state"])
        runs.append(record)
        env.close()
    (h1, rgb1, *n1), (h2, rgb2, *n2) = runs
    assert h1 == h2
    np.testing.assert_array_equal(rgb1, rgb2)  # the first frame's noise too
    assert n1 == n2 and len(set(n1)) == 5  # the noise stream advances identically, step by step
    env = gym.make(ENV, **SMALL)
    env.reset(seed=8)
    assert worker.scene_hash(env) != h1
    env.close()


@pytest.mark.slow
def test_skipping_the_segmentation_pass_changes_nothing_for_learned_front_ends(tiny_study, tiny_policy):
    from uno_gym.agents.policy.actor import PolicyActor
    from uno_gym.agents.policy.load import load_policy
    from uno_gym.perception import load_front_end
    from uno_gym.wrappers import PerceptionObservation

    root, _, _ = tiny_study
    policy = PolicyActor(load_policy(tiny_policy))
    fe = load_front_end("uno", env="Navigate", weights=root / "weights")
    task = plan.Task("snow", "uno", 11, 0)
    records = []
    for skip in (False, True):
        env = PerceptionObservation(gym.make(ENV, **SMALL, render_segmentation=not skip), fe, (16, 16))
        env.reset(seed=0)
        if skip:
            assert not env.unwrapped.render_segmentation
        records.append(worker.run_episode(env, policy, task))
        env.close()
    assert records[0] == records[1] and records[0]["steps"] > 1


def test_log_survives_a_torn_line(tmp_path):
    log = store.EpisodeLog(tmp_path / "e.jsonl")
    log.reset()
    recs = [{"condition": "fog_0", "front_end": "rgb", "seed": s, "success": True} for s in (1, 2)]
    for r in recs:
        log.append(r)
    with open(log.path, "ab") as f:
        f.write(b'{"condition": "fog_0", "front_e')  # killed mid-write
    assert list(log.load().values()) == recs
    log.append({**recs[0], "seed": 3})
    assert sorted(k[2] for k in log.load()) == [1, 2, 3]


@pytest.mark.slow
def test_results_do_not_depend_on_workers(tiny_study, tiny_policy, tmp_path):
    root, _, _ = tiny_study
    one = run_study(_cfg(root, workers=1), tmp_path / "one", tiny_policy, progress=False)
    two = run_study(_cfg(root, workers=2), tmp_path / "two", tiny_policy, progress=False)
    assert _pairs(one) == _pairs(two)
    assert one["pairs"]["impulse_noise|oracle"]["reused_from"] == "fog_0"
    assert one["config_hash"] == two["config_hash"]  # workers is not part of the results' config


@pytest.mark.slow
def test_ray_backend_matches_local(tiny_study, tiny_policy, tmp_path):
    ray = pytest.importorskip("ray")  # the optional extra uno-gym[ray]
    root, _, _ = tiny_study
    cfg = _cfg(root, workers=2, conditions=("fog_0",), front_ends=("oracle", "uno"))
    local = run_study(cfg, tmp_path / "local", tiny_policy, progress=False)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        via_ray = run_study(cfg, tmp_path / "ray", tiny_policy, progress=False, backend="ray")
    finally:
        ray.shutdown()
    assert via_ray["pairs"] == local["pairs"] and via_ray["run"]["backend"] == "ray"


@pytest.mark.slow
def test_kill_then_resume_equals_an_uninterrupted_run(tiny_study, tiny_policy, tmp_path):
    root, _, _ = tiny_study
    cfg = _cfg(root, episodes=3, front_ends=("rgb", "uno"))
    ref = run_study(cfg, tmp_path / "ref", tiny_policy, progress=False)
    out = tmp_path / "killed"
    payload = json.dumps({**cfg.__dict__, "workers": 2})
    code = ("import json\nfrom uno_gym.agents.engine.run import EvalConfig, run_study\n"
            f"run_study(EvalConfig(**json.loads({payload!r})), {str(out)!r}, {str(tiny_policy)!r}, progress=False)\n")
    proc = subprocess.Popen([sys.executable, "-c", code], start_new_session=True,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})
    log = out / "episodes.jsonl"
    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None:
        if log.exists() and log.read_bytes().count(b"\n") >= 3:
            break
        time.sleep(0.2)
    assert proc.poll() is None, "the run ended before it could be killed"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done = log.read_bytes().count(b"\n")
    assert 3 <= done < 12
    resumed = run_study(cfg, out, tiny_policy, progress=False, resume=True)
    assert resumed["run"]["episodes_resumed"] == done and resumed["run"]["episodes_run"] == 12 - done
    assert resumed["pairs"] == ref["pairs"]


@pytest.mark.slow
def test_resume_refuses_a_different_config(tiny_study, tiny_policy, tmp_path):
    root, _, _ = tiny_study
    cfg = _cfg(root, episodes=1, conditions=("fog_0",), front_ends=("oracle",))
    run_study(cfg, tmp_path, tiny_policy, progress=False)
    again = run_study(cfg, tmp_path, tiny_policy, progress=False, resume=True)
    assert again["run"]["episodes_run"] == 0 and again["run"]["episodes_resumed"] == 1
    with pytest.raises(ValueError, match=r"different config \(differs in \['seed'\]\)"):
        run_study(_cfg(root, episodes=1, conditions=("fog_0",), front_ends=("oracle",), seed=5), tmp_path, tiny_policy,
                  progress=False, resume=True)
    res = subprocess.run([sys.executable, "-m", "uno_gym.cli", "evaluate", ENV, "--seeds", "1000", "--conditions", "fog_0",
                          "--front-ends", "oracle", "--out", str(tmp_path), "--policy", str(tiny_policy), "--resume",
                          "--no-video"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "different config" in res.stderr


@pytest.mark.slow
def test_one_run_per_output_folder(tiny_study, tiny_policy, tmp_path):
    """A second run into a folder another process is writing to is refused; a killed holder frees it."""
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time\nfrom uno_gym.agents.engine.store import OutputLock\n"
                               f"with OutputLock({str(tmp_path)!r}):\n    print('held', flush=True)\n    time.sleep(600)\n"],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(ValueError, match=rf"another run \(pid {holder.pid}\) is writing to"):
            with store.OutputLock(tmp_path):
                pass
        root, _, _ = tiny_study
        cfg = _cfg(root, episodes=1, conditions=("fog_0",), front_ends=("oracle",))
        with pytest.raises(ValueError, match="another run"):
            run_study(cfg, tmp_path, tiny_policy, progress=False)
        assert not (tmp_path / "episodes.jsonl").exists()  # refused before touching the log
    finally:
        holder.kill()
        holder.wait()
    with store.OutputLock(tmp_path):  # the kernel dropped the dead holder's lock
        with pytest.raises(ValueError, match=rf"pid {os.getpid()}"):
            with store.OutputLock(tmp_path):  # a second lock in the same process is refused too
                pass
    with store.OutputLock(tmp_path):  # released on exit
        pass


@pytest.mark.slow
def test_policy_actor_acts_exactly_as_predict(tiny_study, tiny_policy):
    """The workers' PolicyActor skips predict's per-call eval switch; its actions must be bit-identical."""
    from uno_gym.agents.policy.actor import PolicyActor
    from uno_gym.agents.policy.load import load_policy
    from uno_gym.perception import load_front_end
    from uno_gym.wrappers import PerceptionObservation

    root, _, _ = tiny_study
    model = load_policy(tiny_policy)
    actor = PolicyActor(model)
    env = PerceptionObservation(gym.make(ENV, **SMALL), load_front_end("uno", env="Navigate", weights=root / "weights"),
                                (16, 16))
    obs, _ = env.reset(seed=3)
    for _ in range(25):
        expected = model.predict(obs, deterministic=True)[0]
        model.policy.set_training_mode(True)  # predict resets it each call; the actor set it once at creation
        model.policy.set_training_mode(False)
        got = actor.act(obs)
        assert got.dtype == expected.dtype and np.array_equal(got, expected)
        batched = {k: v[None] for k, v in obs.items()}
        assert np.array_equal(actor.act(batched), model.predict(batched, deterministic=True)[0])
        obs, _, term, trunc, _ = env.step(got)
        if term or trunc:
            obs, _ = env.reset()
    env.close()
