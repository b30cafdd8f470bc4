"""Offscreen camera rendering for the environments: RGB + metric depth in one pass, class ids in another.

One EGL context lives for the renderer's lifetime; each new scene model only rebuilds the cheap
MuJoCo render context (a few ms), so procedurally generated scenes can be recompiled every reset.
"""

from __future__ import annotations

import os

import mujoco
import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")


def gl_context_class() -> type:
    """The GL context class for ``MUJOCO_GL`` as it is now (default egl).

    ``mujoco.gl_context`` fixes its backend when ``mujoco`` is first imported, so ``import mujoco`` before
    ``import uno_gym`` would leave it on glfw (which needs a display); choosing here makes import order moot.
    """
    backend = os.environ.get("MUJOCO_GL", "egl").lower().strip()
    if backend == "egl":
        from mujoco.egl import GLContext
    elif backend == "osmesa":
        from mujoco.osmesa import GLContext
    else:
        from mujoco.gl_context import GLContext
    return GLContext


class SensorRenderer:
    """Renders one camera of a model to RGB (uint8), z-depth in metres (float32) and semantic ids."""

    def __init__(self, width: int, height: int, max_geom: int = 2000) -> None:
        self.width, self.height = int(width), int(height)
        self._max_geom = max_geom
        self._gl = gl_context_class()(self.width, self.height)
        self._gl.make_current()
        self._model: mujoco.MjModel | None = None
        self._ctx: mujoco.MjrContext | None = None
        self._scene: mujoco.MjvScene | None = None
        self._camera = mujoco.MjvCamera()
        self._option = mujoco.MjvOption()
        self._rect = mujoco.MjrRect(0, 0, self.width, self.height)
        self._rgb = np.empty((self.height, self.width, 3), np.uint8)
        self._zbuf = np.empty((self.height, self.width), np.float32)

    def set_model(self, model: mujoco.MjModel) -> None:
        """Bind a (new) model: rebuilds the render context and scene for it."""
        self._gl.make_current()
        if self._ctx is not None:
            self._ctx.free()
        if model.vis.global_.offwidth < self.width or model.vis.global_.offheight < self.height:
            raise ValueError(
                f"model offscreen buffer {model.vis.global_.offwidth}x{model.vis.global_.offheight} is smaller "
                f"than the requested frame {self.width}x{self.height}"
            )
        self._model = model
        self._lut_key = None  # ids of freed objects can be reused: never trust a cache across models
        self._make_context()
        self._scene = mujoco.MjvScene(model, maxgeom=self._max_geom)

    def _make_context(self) -> None:
        self._ctx = mujoco.MjrContext(self._model, mujoco.mjtFontScale.mjFONTSCALE_50.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._ctx)
        self._ctx.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR

    def _update(self, data: mujoco.MjData, camera_id: int) -> None:
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._camera.fixedcamid = camera_id
        mujoco.mjv_updateScene(
            self._model, data, self._option, None, self._camera, mujoco.mjtCatBit.mjCAT_ALL.value, self._scene
        )

    def _to_metres(self, zbuf: np.ndarray) -> np.ndarray:
        """Undo the reversed-Z perspective projection (same arithmetic as ``mujoco.Renderer``)."""
        extent = self._model.stat.extent
        znear = np.float32(self._model.vis.map.znear * extent)
        zfar = np.float32(self._model.vis.map.zfar * extent)
        c = -(zfar + znear) / (zfar - znear)
        d = -(np.float32(2) * zfar * znear) / (zfar - znear)
        c = np.float32(-0.5) * c - np.float32(0.5)
        d = np.float32(-0.5) * d
        return (d / (zbuf.astype(np.float64) + c)).astype(np.float32)

    def _set_fog(self, fog_end: float | None) -> None:
        """Linear fog from the camera to ``fog_end`` metres (``None``: no fog).

        MuJoCo bakes fog distances into the render context when it is made, so a new distance
        rebuilds the context (a few ms; fog changes only at resets and scheduled switches).
        """
        self._scene.flags[mujoco.mjtRndFlag.mjRND_FOG] = fog_end is not None
        if fog_end is not None and abs(self._ctx.fogEnd - fog_end) > 1e-3:
            vis = self._model.vis.map
            vis.fogstart = 0.0
            vis.fogend = float(fog_end) / self._model.stat.extent
            self._ctx.free()
            self._make_context()

    def rgb_depth(self, data: mujoco.MjData, camera_id: int, fog_end: float | None) -> tuple[np.ndarray, np.ndarray]:
        """One render pass read back as (RGB uint8 HxWx3, z-depth metres float32 HxW)."""
        self._gl.make_current()
        self._update(data, camera_id)
        self._set_fog(fog_end)
        mujoco.mjr_render(self._rect, self._scene, self._ctx)
        mujoco.mjr_readPixels(self._rgb, self._zbuf, self._rect, self._ctx)
        return np.flipud(self._rgb).copy(), np.flipud(self._to_metres(self._zbuf))

    def rgb(self, data: mujoco.MjData, camera_id: int, fog_end: float | None) -> np.ndarray:
        """RGB only (used for the chase camera)."""
        self._gl.make_current()
        self._update(data, camera_id)
        self._set_fog(fog_end)
        mujoco.mjr_render(self._rect, self._scene, self._ctx)
        mujoco.mjr_readPixels(self._rgb, None, self._rect, self._ctx)
        return np.flipud(self._rgb).copy()

    def segmentation(self, data: mujoco.MjData, camera_id: int, geom_class: np.ndarray, background: int,
                     update: bool = False) -> np.ndarray:
        """Per-pixel semantic class ids (int64 HxW) via MuJoCo's segment/id-colour pass.

        ``geom_class[g]`` is the class of geom ``g``; pixels hit by no geom get ``background``.
        Reuses the scene built by the preceding ``rgb_depth`` call unless ``update`` is set.
        """
        self._gl.make_current()
        if update:
            self._update(data, camera_id)
        scn = self._scene
        flags = scn.flags
        flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = True
        flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = True
        flags[mujoco.mjtRndFlag.mjRND_FOG] = False
        try:
            mujoco.mjr_render(self._rect, scn, self._ctx)
            mujoco.mjr_readPixels(self._rgb, None, self._rect, self._ctx)
        finally:
            flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = False
            flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = False
        img = self._rgb.astype(np.int32)
        segid = img[..., 0] + (img[..., 1] << 8) + (img[..., 2] << 16)
        lut = self._segment_lut(geom_class, background)
        # ids past the table (blended or stray colours) are no geom: background, never a neighbour's class
        return np.flipud(lut[np.where(segid < len(lut), segid, 0)])

    def _segment_lut(self, geom_class: np.ndarray, background: int) -> np.ndarray:
        """Segment id -> class lookup; the scene's geom order is fixed per model, so it is built once."""
        scn = self._scene
        key = (id(self._model), scn.ngeom, id(geom_class))
        if getattr(self, "_lut_key", None) != key:
            lut = np.full(scn.ngeom + 1, background, np.int64)
            for i in range(scn.ngeom):
                g = scn.geoms[i]
                if (g.segid >= 0 and g.objtype == mujoco.mjtObj.mjOBJ_GEOM and 0 <= g.objid < len(geom_class)
                        and geom_class[g.objid] >= 0):  # -1: a geom of no semantic class stays background
                    lut[g.segid + 1] = geom_class[g.objid]
            self._lut, self._lut_key = lut, key
        return self._lut

    def close(self) -> None:
        """Free GL resources."""
        if self._gl is not None:
            self._gl.make_current()
            if self._ctx is not None:
                self._ctx.free()
                self._ctx = None
            self._gl.free()
            self._gl = None

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass
