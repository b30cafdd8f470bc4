"""The fast render path (``envs.render.FAST_PATH``) gives the reference path's images.

Tolerances (the fast path is in fact bit-identical; the tests allow only rounding):
RGB: |difference| <= 1 level, on at most 0.1 % of the values; depth: |difference| <= 1e-4 m;
segmentation: class ids exactly equal. Each comparison also requires the fast path to have run
(no silent fallback to the reference path), and a negative control shows the checks catch a wrong
colour, a wrong depth and a wrong class.
"""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import uno_gym  # noqa: F401
from uno_gym.envs import render as render_mod
from uno_gym.envs.render import SensorRenderer

RGB_LEVELS, RGB_FRACTION, DEPTH_M = 1, 1e-3, 1e-4


def assert_same(rgb_ref, depth_ref, seg_ref, rgb, depth, seg) -> None:
    diff = np.abs(rgb_ref.astype(np.int64) - rgb.astype(np.int64))
    assert diff.max() <= RGB_LEVELS, f"RGB differs by {diff.max()} levels"
    assert (diff > 0).mean() <= RGB_FRACTION, f"RGB differs on {(diff > 0).mean():.2%} of values"
    assert depth_ref.shape == depth.shape and np.abs(depth_ref - depth).max() <= DEPTH_M, "depth differs"
    assert seg_ref.dtype == seg.dtype and np.array_equal(seg_ref, seg), \
        f"segmentation differs on {(seg_ref != seg).sum()} px"


def reference_env(env_id: str, **kwargs) -> gym.Env:
    """An env whose renderer is on the reference path from its first frame."""
    saved = render_mod.FAST_PATH
    render_mod.FAST_PATH = False
    try:
        env = gym.make(env_id, **kwargs)
        env.reset(seed=12345)
    finally:
        render_mod.FAST_PATH = saved
    assert env.unwrapped._renderer.fast is False
    return env


def paired(env_id: str, seed: int, steps: int, **kwargs) -> tuple[int, dict]:
    """Run a reference env and a fast env in lockstep (autopilot actions); compare every observation."""
    ref, fast = reference_env(env_id, **kwargs), gym.make(env_id, **kwargs)
    try:
        compared = 0
        for k in range(steps):
            if k % 25 == 0:  # the first frame of an episode takes its own route through the renderer
                o_ref, i_ref = ref.reset(seed=seed + k)
                o_fast, i_fast = fast.reset(seed=seed + k)
                assert_same(o_ref["rgb"], o_ref["depth"], i_ref["segmentation"],
                            o_fast["rgb"], o_fast["depth"], i_fast["segmentation"])
            action = ref.unwrapped.autopilot()
            o_ref, _, term, trunc, i_ref = ref.step(action)
            o_fast, _, term_f, trunc_f, i_fast = fast.step(action)
            assert (term, trunc) == (term_f, trunc_f)
            assert_same(o_ref["rgb"], o_ref["depth"], i_ref["segmentation"],
                        o_fast["rgb"], o_fast["depth"], i_fast["segmentation"])
            compared += 1
            if term or trunc:
                break
        if fast.unwrapped._renderer.stats["fast"] == 0:
            raise AssertionError("the fast path never ran")
        return compared, dict(fast.unwrapped._renderer.stats)
    finally:
        ref.close()
        fast.close()


@pytest.mark.parametrize("condition", ["fog_0", "fog_50", "fog_100", "snow"])
@pytest.mark.parametrize("seed", [0, 3])
def test_drive_fast_path_equals_reference(condition, seed):
    compared, stats = paired("uno_gym/Drive-v0", seed, 40, condition=condition)
    assert compared >= 10
    assert stats["fast"] >= compared - 1 and stats["fallbacks"] == 0, stats  # the fast path really ran


@pytest.mark.parametrize("condition", ["fog_0", "fog_100", "snow"])
@pytest.mark.parametrize("seed", [1, 4])
def test_navigate_fast_path_equals_reference(condition, seed):
    compared, stats = paired("uno_gym/Navigate-v0", seed, 40, condition=condition)
    assert compared >= 5
    assert stats["fast"] >= compared - 1 and stats["fallbacks"] == 0, stats


def test_drive_long_episode_and_other_frame_size():
    """A whole episode at 96x80 (geoms leaving and entering view, occlusion changes, redraws)."""
    compared, stats = paired("uno_gym/Drive-v0", 7, 300, width=96, height=80, num_obstacles=5, num_pedestrians=8)
    assert compared >= 50 and stats["fallbacks"] == 0


def test_render_sensors_several_fogs_on_one_state():
    """``render_sensors`` (datasets render one state under several fog levels) matches on each level."""
    ref, fast = reference_env("uno_gym/Drive-v0"), gym.make("uno_gym/Drive-v0")
    try:
        ref.reset(seed=5)
        fast.reset(seed=5)
        for _ in range(15):
            a = ref.unwrapped.autopilot()
            ref.step(a)
            fast.step(a)
        for fog in (0.0, 25.0, 50.0, 100.0, 0.0):
            assert_same(*ref.unwrapped.render_sensors(fog), *fast.unwrapped.render_sensors(fog))
    finally:
        ref.close()
        fast.close()


def test_checks_catch_wrong_colour_depth_and_class():
    """Negative control: the comparison fails on a one-level-plus colour change, a depth shift, a class swap."""
    env = gym.make("uno_gym/Drive-v0")
    try:
        env.reset(seed=0)
        rgb, depth, seg = env.unwrapped.render_sensors(0.0)
    finally:
        env.close()
    assert_same(rgb, depth, seg, rgb.copy(), depth.copy(), seg.copy())
    bad = rgb.copy()
    bad[10:12, 10:12, 0] = np.where(bad[10:12, 10:12, 0] > 127, bad[10:12, 10:12, 0] - 2, bad[10:12, 10:12, 0] + 2)
    with pytest.raises(AssertionError, match="RGB"):
        assert_same(rgb, depth, seg, bad, depth, seg)
    with pytest.raises(AssertionError, match="depth"):
        assert_same(rgb, depth, seg, rgb, depth + 1e-3, seg)
    wrong = seg.copy()
    wrong[seg == seg.max()] = seg.min()
    with pytest.raises(AssertionError, match="segmentation"):
        assert_same(rgb, depth, seg, rgb, depth, wrong)


FAR_SCENE = """<mujoco>
  <statistic extent="1" center="0 0 0"/>
  <visual><global offwidth="64" offheight="48"/><quality shadowsize="0" offsamples="{samples}"/>
    <map znear="0.05" zfar="{zfar}"/></visual>
  <asset><texture name="sky" type="skybox" builtin="gradient" rgb1="0.5 0.6 0.9" rgb2="0.9 0.9 0.95"
    width="16" height="16"/></asset>
  <worldbody>
    <light directional="true" dir="-0.3 0.2 -1"/>
    <geom name="ground" type="plane" size="{plane} {plane} 10" rgba="0.3 0.5 0.2 1"/>
    <geom name="near" type="box" pos="6 0.5 0.4" size="0.4 0.4 0.4" rgba="0.8 0.2 0.2 1"/>
    <geom name="hidden" type="sphere" pos="14 0.5 0.5" size="0.3" rgba="0.2 0.2 0.8 1"/>
    <geom name="tower" type="box" pos="{tower} -{tower} 20" size="4 4 20" rgba="0.6 0.6 0.6 1"/>
    <camera name="cam" pos="0 0 {height}" xyaxes="0 -1 0 {pitch} 0 1" fovy="70"/>
  </worldbody>
</mujoco>"""


@pytest.mark.parametrize("height,pitch", [(1.0, 0.0), (0.6, 0.02), (2.0, -0.05)])
def test_geoms_beyond_the_skybox(height, pitch):
    """Geoms beyond the skybox (far terrain, a far tower) show in the reference segmentation where RGB
    shows sky; the fast path's ID pass of the far geoms must reproduce that exactly."""
    xml = FAR_SCENE.format(zfar=300, plane=400, tower=170, height=height, pitch=pitch, samples=0)
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    geom_class = np.array([1, 2, 3, 4])
    cam = model.camera("cam").id
    out = []
    for fast in (False, True):
        r = SensorRenderer(64, 48)
        r.fast = fast
        r.set_model(model)
        try:
            for yaw in (0.0, -0.7, 0.5, 3.0):  # the first frame of a model renders the reference segmentation
                data.cam_xmat[cam] = (np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0],
                                                [0, 0, 1]]) @ model.cam_mat0[cam].reshape(3, 3)).ravel()
                rgb, depth = r.rgb_depth(data, cam, None)
                seg = r.segmentation(data, cam, geom_class, 0)
                out.append((yaw, rgb, depth, seg))
            if fast:
                assert r.stats["fast"] >= 3 and r.stats["fallbacks"] == 0
        finally:
            r.close()
    n = len(out) // 2
    tower_behind_sky = 0
    for (_, *ref), (_, *new) in zip(out[:n], out[n:]):
        assert_same(*ref, *new)
        # the tower lies beyond the skybox: RGB shows sky there (depth at the skybox), the classes show it
        tower_behind_sky += int(((ref[2] == 4) & (ref[1] > 100.0)).sum())
    assert tower_behind_sky > 0  # the case this test is about did occur


TALL_SCENE = """<mujoco>
  <visual><global offwidth="48" offheight="48"/><quality shadowsize="0" offsamples="0"/></visual>
  <asset><texture name="sky" type="skybox" builtin="gradient" rgb1="0.5 0.6 0.9" rgb2="0.9 0.9 0.95"
    width="16" height="16"/></asset>
  <worldbody>
    <light directional="true" dir="-0.3 0.2 -1"/>
    <geom type="plane" size="30 30 1" pos="0 0 -20" rgba="0.3 0.5 0.2 1"/>
    <geom type="cylinder" size="0.3 6" pos="4 -0.8 {z}" rgba="0.8 0.2 0.2 1"/>
    <geom type="capsule" size="0.3 6" pos="4 0.8 {z}" rgba="0.2 0.8 0.2 1"/>
    <geom type="cylinder" size="0.3 6" pos="4 0 {z}" euler="90 0 0" rgba="0.2 0.2 0.8 1"/>
    <geom type="ellipsoid" size="0.3 0.3 6" pos="5 1.6 {z}" rgba="0.8 0.8 0.2 1"/>
    <geom type="box" size="0.3 0.3 6" pos="5 -1.6 {z}" rgba="0.8 0.2 0.8 1"/>
    <camera name="cam" pos="0 0 0" xyaxes="0 -1 0 0 0 1" fovy="40"/>
  </worldbody>
</mujoco>"""


@pytest.mark.parametrize("z", [-6.9, -7.2, -7.6, 6.9, 7.3])
def test_long_shapes_seen_only_by_their_ends(z):
    """Bounding boxes of tessellated shapes: cylinders, capsules, ellipsoids and boxes whose centres lie far
    out of view and whose ends reach into it must still be drawn (a box too small culls them)."""
    model = mujoco.MjModel.from_xml_string(TALL_SCENE.format(z=z))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    geom_class = np.arange(model.ngeom) + 1
    out = []
    for fast in (False, True):
        r = SensorRenderer(48, 48)
        r.fast = fast
        r.set_model(model)
        try:
            for _ in range(3):
                frame = (*r.rgb_depth(data, 0, None), r.segmentation(data, 0, geom_class, 0))
            out.append(frame)
            if fast:
                assert r.stats["fast"] == 3
        finally:
            r.close()
    assert_same(*out[0], *out[1])
    assert len(np.unique(out[0][2])) >= 3  # several of the long shapes do show


EDGE_SCENE = """<mujoco>
  <visual><global offwidth="40" offheight="40"/><quality shadowsize="0" offsamples="0"/></visual>
  <worldbody>
    <light directional="true" dir="-0.3 0.2 -1"/>
    <geom type="plane" size="30 30 1" pos="0 0 -2" rgba="0.3 0.5 0.2 1"/>
    {boxes}
    <camera name="cam" pos="0 0 0" xyaxes="0 -1 0 0 0 1" fovy="60" ipd="{ipd}"/>
  </worldbody>
</mujoco>"""


@pytest.mark.parametrize("ipd", [0.068, 0.5])
def test_boxes_at_the_image_edges(ipd):
    """Boxes just inside and just outside each image edge, near and far: the frustum test uses the camera
    mjr_render draws with (the average of the two eyes, ``ipd`` apart), not one eye."""
    rng = np.random.default_rng(int(ipd * 1000))
    boxes = []
    t = np.tan(np.radians(30))
    for _ in range(40):
        dist = rng.uniform(0.3, 8)
        side = rng.choice([-1, 1])
        across = side * dist * t + rng.uniform(-0.3, 0.3)  # about on a frustum side plane
        along = rng.uniform(-dist * t, dist * t)
        pos = (dist, across, along) if rng.random() < 0.5 else (dist, along, across)
        boxes.append(f'<geom type="box" size="0.1 0.1 0.1" pos="{pos[0]:.4f} {pos[1]:.4f} {pos[2]:.4f}" '
                     f'euler="{rng.uniform(0, 3):.3f} {rng.uniform(0, 3):.3f} 0" rgba="0.8 0.2 0.2 1"/>')
    model = mujoco.MjModel.from_xml_string(EDGE_SCENE.format(boxes="".join(boxes), ipd=ipd))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    geom_class = np.arange(model.ngeom) % 5 + 1
    out = []
    for fast in (False, True):
        r = SensorRenderer(40, 40)
        r.fast = fast
        r.set_model(model)
        try:
            for _ in range(3):
                frame = (*r.rgb_depth(data, 0, None), r.segmentation(data, 0, geom_class, 0))
            out.append(frame)
            if fast:
                assert r.stats["fast"] == 3
        finally:
            r.close()
    assert_same(*out[0], *out[1])


def test_multisampled_buffer_uses_reference_path():
    """A model with a multisampled offscreen buffer (MuJoCo's default) is rendered by the reference path."""
    model = mujoco.MjModel.from_xml_string(FAR_SCENE.format(zfar=300, plane=400, tower=170, height=1.0, pitch=0.0,
                                                            samples=4))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    r = SensorRenderer(64, 48)
    r.set_model(model)
    try:
        for _ in range(3):
            r.rgb_depth(data, 0, None)
            r.segmentation(data, 0, np.array([1, 2, 3, 4]), 0)
        assert r.fast and r.stats["fast"] == 0
    finally:
        r.close()


def test_reference_path_selectable_by_module_flag(monkeypatch):
    monkeypatch.setattr(render_mod, "FAST_PATH", False)
    r = SensorRenderer(32, 32)
    try:
        assert r.fast is False
    finally:
        r.close()
    monkeypatch.setattr(render_mod, "FAST_PATH", True)
    r = SensorRenderer(32, 32)
    try:
        assert r.fast is True
    finally:
        r.close()
