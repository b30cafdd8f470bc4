"""Navigate's mapping stack: floor projection, scans, the occupancy map, planning, and the env hooks."""

from __future__ import annotations

import heapq

import gymnasium as gym
import numpy as np
import pytest

import uno_gym  # noqa: F401  (registers the envs)
from uno_gym.envs import nav_map, policy_expert
from uno_gym.envs.navigate import GRID, NavigateEnv, _rasterise
from uno_gym.wrappers import PerceptionObservation, VectorPerceptionObservation


def _dijkstra(occ: np.ndarray, goal: tuple[int, int], cost: np.ndarray) -> np.ndarray:
    dist = np.full(occ.shape, np.inf)
    dist[goal] = 0.0
    heap = [(0.0, goal)]
    while heap:
        d, (i, j) = heapq.heappop(heap)
        if d > dist[i, j]:
            continue
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                a, b = i + di, j + dj
                if (di or dj) and 0 <= a < occ.shape[0] and 0 <= b < occ.shape[1] and not occ[a, b]:
                    nd = d + np.hypot(di, dj) * cost[a, b]
                    if nd < dist[a, b]:
                        dist[a, b] = nd
                        heapq.heappush(heap, (nd, (a, b)))
    return dist


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_route_field_is_the_exact_shortest_path(seed):
    rng = np.random.default_rng(seed)
    occ = rng.random((17, 23)) < 0.3
    goal = (8, 11)
    cost = 1.0 + 3.0 * rng.random(occ.shape)
    got = nav_map.route_field(occ, goal, cost)
    occ2 = occ.copy()
    occ2[goal] = False
    want = _dijkstra(occ2, goal, cost)
    np.testing.assert_allclose(got, want)
    assert np.isinf(got[occ2]).all()


def test_dilate_matches_the_brute_force_disc():
    rng = np.random.default_rng(3)
    mask = rng.random((12, 9)) < 0.05
    got = nav_map.dilate(mask, 2.0)
    ii, jj = np.nonzero(mask)
    want = np.zeros_like(mask)
    for a in range(mask.shape[0]):
        for b in range(mask.shape[1]):
            want[a, b] = bool(len(ii)) and bool((((ii - a) ** 2 + (jj - b) ** 2) <= 4).any())
    np.testing.assert_array_equal(got, want)


def test_descend_walks_downhill_and_escapes_an_obstacle():
    occ = np.zeros((10, 10), bool)
    occ[4:6, 4:6] = True
    field = nav_map.route_field(occ, (0, 0))
    i, j = nav_map.descend(field, (9, 9), 3)
    assert (i, j) == (6, 6) and field[i, j] < field[9, 9]
    i, j = nav_map.descend(field, (5, 5), 1)  # from inside the obstacle: to the nearest free cell
    assert np.isfinite(field[i, j]) and max(abs(i - 5), abs(j - 5)) <= 1


def test_ground_points_of_a_camera_looking_straight_down():
    rays = nav_map.camera_rays((2, 2), 90.0)  # tan(45) = 1: pixel centres at +-0.5
    rot = np.diag([1.0, 1.0, 1.0])  # camera looks along -z = down; image right = +x, up = +y
    pts, down = nav_map.ground_points(rays, np.array([1.0, 2.0, 2.0]), rot)
    assert down.all()
    np.testing.assert_allclose(pts[0, 0], [0.0, 3.0], atol=1e-12)  # top-left pixel: -x, +y, 2 m down
    np.testing.assert_allclose(pts[1, 1], [2.0, 1.0], atol=1e-12)


def test_scan_stops_each_column_at_the_first_obstacle():
    # 4 rows x 2 columns; rows are floor points 1..4 m ahead (bottom row nearest)
    sem = np.zeros((3, 4, 2), np.float32)  # classes: floor, wall, other
    sem[0] = 1.0
    sem[:, 1, 0] = (0, 1, 0)  # column 0: wall at 3 m; the floor above it (4 m) is behind the wall
    sem[:, 2, 1] = (0, 0, 1)  # column 1: unknown class at 2 m ends the column unmapped
    x = np.array([4.0, 3.0, 2.0, 1.0])[:, None].repeat(2, axis=1)
    pts = np.stack([x, np.array([[0.0, 1.0]]).repeat(4, axis=0)], axis=-1)
    free, hit = nav_map.scan_cells(sem, [0], [1], pts, np.ones((4, 2), bool), np.zeros(2), max_range=10)
    assert sorted(map(tuple, free)) == [(1.0, 0.0), (1.0, 1.0), (2.0, 0.0)]
    np.testing.assert_allclose(hit, [[3.0, 0.0]])


def test_occupancy_map_accumulates_log_odds():
    m = nav_map.OccupancyMap(4.0, 1.0)
    m.update(np.array([[-1.5, -1.5]]), np.array([[0.5, 0.5]]))
    assert m.occupied()[2, 2] and not m.occupied()[0, 0] and m.occupied().sum() == 1
    for _ in range(3):  # seen free again and again: the cell clears
        m.update(np.array([[0.5, 0.5]]), np.zeros((0, 2)))
    assert not m.occupied().any()
    m.reset()
    assert (m.log_odds == 0).all()


# ---------------------------------------------------------------------- the environment's hooks
def _nav(**kw):
    return gym.make("uno_gym/Navigate-v0", width=32, height=32, **kw)


def _oracle_nav():
    return PerceptionObservation(_nav(render_rgbd=False), "oracle")


def test_oracle_map_marks_real_obstacles():
    env = _oracle_nav()
    u = env.unwrapped
    precision = []
    for seed in range(3):
        env.reset(seed=seed)
        for _ in range(40):
            *_, term, trunc, _ = env.step(policy_expert(env))
            if term or trunc:
                break
        occ = u.perceived_map.occupied()
        near_real = _rasterise(u._footprints, u._centers, GRID)
        assert occ.sum() > 10
        precision.append((occ & near_real).sum() / occ.sum())
    assert np.mean(precision) > 0.75, precision
    env.close()


def test_perceived_state_extends_the_state_and_fits_the_space():
    env = PerceptionObservation(_nav(), "oracle")
    space = env.observation_space["state"]
    assert space.shape == (len(NavigateEnv.perceived_state_names),) == (6,)
    obs, _ = env.reset(seed=4)
    for _ in range(5):
        assert space.contains(obs["state"])
        np.testing.assert_allclose(np.hypot(obs["state"][4], obs["state"][5]), 1.0, atol=1e-5)
        obs, *_ = env.step(np.array([0.2, 0.5], np.float32))
    assert env.unwrapped.perceived_map.occupied().any() or env.unwrapped.perceived_map.log_odds.min() < 0
    with pytest.raises(ValueError, match="class probabilities"):
        env.unwrapped.perceived_state(np.zeros((2, 8, 8)))
    env.close()


def test_same_seed_same_perceived_states():
    runs = []
    for _ in range(2):
        env = PerceptionObservation(_nav(), "oracle")
        obs, _ = env.reset(seed=6)
        states = [obs["state"]]
        for _ in range(8):
            obs, *_ = env.step(np.array([-0.4, 0.7], np.float32))
            states.append(obs["state"])
        runs.append(np.array(states))
        env.close()
    np.testing.assert_array_equal(*runs)


def test_policy_expert_needs_the_perceived_map():
    env = _nav(render_rgbd=False)
    env.reset(seed=0)
    with pytest.raises(RuntimeError, match="PerceptionObservation"):
        policy_expert(env)
    env.close()


def test_policy_expert_follows_the_map_the_policy_sees():
    env = _oracle_nav()
    env.reset(seed=7)
    for _ in range(3):
        obs, *_ = env.step(np.array([0.5, 0.5], np.float32))
    action = policy_expert(env)
    np.testing.assert_array_equal(action, env.unwrapped.policy_expert())
    # it steers towards the route bearing in the policy's state: the label is a function of the input
    route = np.arctan2(obs["state"][4], obs["state"][5])
    np.testing.assert_allclose(action[0], np.clip(2 * route, -1, 1), atol=1e-5)
    env.close()


def test_policy_expert_reaches_the_goal():
    env = _oracle_nav()
    wins = 0
    for seed in (10000, 10001, 10002):
        env.reset(seed=seed)
        while True:
            *_, term, trunc, info = env.step(policy_expert(env))
            if term or trunc:
                break
        wins += info["is_success"]
    assert wins >= 2
    env.close()


def test_vector_wrapper_refuses_per_env_maps():
    venv = gym.vector.SyncVectorEnv([lambda: _nav(render_rgbd=False)])
    with pytest.raises(ValueError, match="PerceptionObservation before"):
        VectorPerceptionObservation(venv, "oracle")
    venv.close()
