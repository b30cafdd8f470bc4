"""Render-pass experiments for the 64x64 ego camera on the reference path (see ``benchmarks/render_speed.py``).

Side by side, interleaved per repetition on the same Drive scene and state:

* ``gl rgb+depth`` and ``gl segmentation``: the envs' two GL passes today (``SensorRenderer``);
* ``multiRay depth+seg``: depth and segmentation from ``mujoco.mj_multiRay`` (one ray per pixel from the
  camera), instead of the GL segmentation pass (the RGB pass stays GL);
* ``gl rgb+depth, k geoms``: the same RGB-D pass drawing only k scene geoms, k = the moving ones plus
  ``--merged`` (what a merge of the static scene into few meshes would leave as draw calls): a bound on
  what merging can save per frame (a merged mesh still costs its triangles; the image is not the same).

Prints median ms and each variant's ratio to the GL pass it would replace, plus multiRay's agreement with
the GL depth and segmentation. Run: ``python benchmarks/render_variants.py [--reps 200]``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import mujoco
import numpy as np

import uno_gym  # noqa: F401


def camera_rays(model: mujoco.MjModel, data: mujoco.MjData, cam: int, w: int, h: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel unit ray directions (world frame) of a pinhole camera and the camera's forward axis."""
    fovy = np.deg2rad(model.cam_fovy[cam])
    f = 0.5 * h / np.tan(0.5 * fovy)
    xs = (np.arange(w) + 0.5 - 0.5 * w) / f
    ys = (np.arange(h) + 0.5 - 0.5 * h) / f
    gx, gy = np.meshgrid(xs, ys)
    local = np.stack([gx, -gy, -np.ones_like(gx)], -1).reshape(-1, 3)  # camera looks along -z, y up
    rot = data.cam_xmat[cam].reshape(3, 3)
    world = local @ rot.T
    return world / np.linalg.norm(world, axis=1, keepdims=True), -rot[:, 2]


def multiray(model, data, cam, w, h, geom_class, background, max_depth) -> tuple[np.ndarray, np.ndarray]:
    """(z-depth metres (H, W), class ids (H, W)) from one ray per pixel."""
    vec, fwd = camera_rays(model, data, cam, w, h)
    n = w * h
    geomid = np.empty(n, np.int32)
    dist = np.empty(n, np.float64)
    mujoco.mj_multiRay(model, data, data.cam_xpos[cam].copy(), vec.reshape(-1).copy(), None, 1, -1, geomid, dist, None,
                       n, max_depth)
    hit = geomid >= 0
    z = np.where(hit, dist * (vec @ fwd), max_depth)
    cls = np.where(hit, geom_class[np.maximum(geomid, 0)], background)
    return z.reshape(h, w).astype(np.float32), cls.reshape(h, w)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="uno_gym/Drive-v0")
    ap.add_argument("--reps", type=int, default=200)
    ap.add_argument("--merged", type=int, default=4, help="meshes a static-scene merge would leave")
    args = ap.parse_args()
    env = gym.make(args.env)
    env.reset(seed=0)
    base = env.unwrapped
    for _ in range(5):
        env.step(base.autopilot())
    r = base._bind_renderer()
    r.fast = False  # these experiments are on MuJoCo's reference passes (envs.render.FAST_PATH)
    m, d, cam = base.model, base.data, base._ego_cam
    w, h = base.width, base.height
    rgb, depth = r.rgb_depth(d, cam, None)
    seg = r.segmentation(d, cam, base.geom_class, base.background_class)
    z_ray, seg_ray = multiray(m, d, cam, w, h, base.geom_class, base.background_class, base.max_depth)
    # which geoms are static (world body) vs moving: the bound keeps every moving one plus `merged` static ones
    r._update(d, cam)
    scn = r._scene
    n_all = scn.ngeom
    static = sum(1 for i in range(n_all) if scn.geoms[i].objtype == mujoco.mjtObj.mjOBJ_GEOM
                 and m.geom_bodyid[scn.geoms[i].objid] == 0)
    keep = n_all - static + args.merged

    def gl_rgbd() -> None:
        r.rgb_depth(d, cam, None)

    def gl_seg() -> None:
        r.segmentation(d, cam, base.geom_class, base.background_class, update=True)

    def ray_seg() -> None:
        multiray(m, d, cam, w, h, base.geom_class, base.background_class, base.max_depth)

    def gl_rgbd_few() -> None:
        """The RGB-D pass drawing only the first ``keep`` scene geoms (the per-geom cost a merge removes)."""
        r._gl.make_current()
        r._update(d, cam)
        scn.ngeom = min(keep, scn.ngeom)
        mujoco.mjr_render(r._rect, scn, r._ctx)
        mujoco.mjr_readPixels(r._rgb, r._zbuf, r._rect, r._ctx)

    stages = {"gl rgb+depth": gl_rgbd, "gl segmentation": gl_seg, "multiRay depth+seg": ray_seg,
              f"gl rgb+depth, {keep} geoms": gl_rgbd_few}
    times: dict[str, list[float]] = {k: [] for k in stages}
    for i in range(args.reps + 10):
        for name, fn in stages.items():
            t = time.perf_counter()
            fn()
            if i >= 10:
                times[name].append((time.perf_counter() - t) * 1e3)
    med = {k: statistics.median(v) for k, v in times.items()}

    def ratio(a: str, b: str) -> float:
        return statistics.median(x / y for x, y in zip(times[a], times[b]))

    print(f"{args.env} {w}x{h}: {n_all} scene geoms ({static} static); {args.reps} reps, medians")
    for k, v in med.items():
        print(f"{k:>28}: {v:7.3f} ms")
    print(f"multiRay depth+seg / gl segmentation pass: {ratio('multiRay depth+seg', 'gl segmentation'):.2f}x time")
    few = f"gl rgb+depth, {keep} geoms"
    print(f"rgb+depth with {keep} of {n_all} geoms / all geoms: {ratio(few, 'gl rgb+depth'):.2f}x time "
          f"(bound for merging {static} static geoms into {args.merged} meshes)")
    seg_agree = float((seg_ray == seg).mean())
    hit = depth < base.max_depth * 0.99
    depth_err = float(np.median(np.abs(z_ray[hit] - depth[hit]))) if hit.any() else float("nan")
    print(f"multiRay vs GL: segmentation agrees on {seg_agree:.1%} of pixels; median |depth diff| {depth_err:.3f} m")
    env.close()


if __name__ == "__main__":
    main()
