"""Offscreen camera rendering for the environments: RGB + metric depth + semantic class ids.

One EGL context lives for the renderer's lifetime; each new scene model only rebuilds the cheap
MuJoCo render context (a few ms), so procedurally generated scenes can be recompiled every reset.

Two render paths give the same images (see ``FAST_PATH``): the fast one (default) draws one GL pass
that carries RGB, depth and the classes, of only the geoms that can show; the reference one draws
MuJoCo's RGB-D pass and its segmentation pass of the whole scene.
"""

from __future__ import annotations

import ctypes
import os

import mujoco
import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

FAST_PATH = True
"""Default render path of new ``SensorRenderer`` objects (each one's ``fast`` attribute can override it).

True (the default): ``rgb_depth`` renders ONE GL pass that also carries the ground truth, and
``segmentation`` right after it decodes that pass instead of rendering a second one:

* the colour buffer is an RGBA32F framebuffer; RGB is rounded to 8 bits on the CPU exactly as the
  driver rounds into the RGBA8 buffer of the reference path (``rint(255 c)``), depth is the same
  DEPTH32F buffer, so RGB and depth are bit-identical to the reference path;
* each geom's alpha (which MuJoCo's fixed-function lighting passes through untouched, opaque geoms
  are drawn without blending) is set to a code of its semantic class in [0.9955, 0.999] (all >= 0.995,
  so MuJoCo still treats every geom as opaque); the class is read back from the alpha of each pixel.
  Interpolation error on alpha was measured below 600 float ulps against a code spacing of thousands;
  a pixel whose alpha is more than a quarter spacing off its code makes the frame fall back to the
  reference segmentation pass, so a decoding error cannot pass silently;
* pixels the skybox covers: in the reference pass (no skybox) they show whatever geom lies beyond the
  skybox (the far terrain); a small ID pass of only the geoms that reach beyond the skybox fills them
  (skipped when those are planes that no sky pixel's ray points down onto);
* geoms that provably draw no pixel are left out of the pass: outside the view frustum (oriented
  bounding box against the frustum planes), or hidden behind the depth of the frame (bounding box's
  nearest depth behind the farthest depth over its screen rectangle). Geoms clearly hidden in the
  previous frame are left out first; after the pass each left-out geom is checked against the new depth
  and the pass is redrawn with any that could show (``stats["redraws"]``). The order of the drawn geoms
  is kept, so depth ties resolve as before; left-out geoms have no fragment that could win a pixel.

The class table reaches the renderer with the first ``segmentation`` call of a model, so that first
frame's segmentation is a reference pass (its RGB and depth are already the fast pass's).

Known difference: the classes are those of the surface the RGB pass shows. MuJoCo's own two passes
(lit RGB, unlit ID colours) run different fixed-function vertex programs, so where two geoms meet at
equal depth along a pixel's ray they can pick different winners; the reference segmentation then
disagrees with its own RGB image there. Checked on 3593 frames (Drive and Navigate, four fog levels,
autopilot and random actions): RGB and depth bit-identical on every frame, the classes on all pixels
but one (a tree crown against a pedestrian's head, under fog 100).

False: the reference path (one MuJoCo RGB-D pass, one MuJoCo segmentation pass, full scene).
The chase camera (``rgb``) always uses the reference path. Anything the fast path does not model
(textured, reflective or transparent geoms, a plane seen from below, more classes than codes, scene
transforms, a multisampled offscreen buffer) makes that frame use the reference path.
"""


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


# ---------------------------------------------------------------------------------------------- fast path helpers
_GL_FRAMEBUFFER, _GL_RENDERBUFFER = 0x8D40, 0x8D41
_GL_COLOR_ATTACHMENT0, _GL_DEPTH_STENCIL_ATTACHMENT = 0x8CE0, 0x821A
_GL_RGBA32F, _GL_DEPTH32F_STENCIL8, _GL_FRAMEBUFFER_COMPLETE = 0x8814, 0x8CAD, 0x8CD5
_GL_RGBA, _GL_DEPTH_COMPONENT, _GL_FLOAT = 0x1908, 0x1902, 0x1406
_GL = None


def _gl_lib():
    """The few GL entry points the fast path calls, through ctypes (PyOpenGL's wrappers check and convert on every
    call, a cost the fast path's many small calls would pay each frame; ``benchmarks/render_speed.py``)."""
    global _GL
    if _GL is None:
        lib = None
        for name in ("libOpenGL.so.0", "libGL.so.1"):
            try:
                lib = ctypes.CDLL(name)
                break
            except OSError:
                continue
        if lib is None:
            raise OSError("no libOpenGL/libGL for the fast render path")
        u, i, p = ctypes.c_uint, ctypes.c_int, ctypes.c_void_p
        sig = {"glGenFramebuffers": [i, p], "glGenRenderbuffers": [i, p], "glBindFramebuffer": [u, u],
               "glBindRenderbuffer": [u, u], "glRenderbufferStorage": [u, u, i, i],
               "glFramebufferRenderbuffer": [u, u, u, u], "glCheckFramebufferStatus": [u],
               "glDrawBuffer": [u], "glReadBuffer": [u], "glReadPixels": [i, i, i, i, u, u, p],
               "glDeleteFramebuffers": [i, p], "glDeleteRenderbuffers": [i, p]}
        fns = {}
        for name, args in sig.items():
            f = getattr(lib, name)
            f.argtypes = args
            f.restype = u if name == "glCheckFramebufferStatus" else None
            fns[name] = f
        _GL = fns
    return _GL


# mjvGeom fields the fast path reads or writes: (byte offset, numpy format), per mujoco/mjvisualize.h;
# checked against the bindings' own accessors on every new scene (a mismatch disables the fast path).
_GEOM_FIELDS = {"type": (0, "<i4"), "objtype": (8, "<i4"), "objid": (12, "<i4"), "matid": (20, "<i4"),
                "segid": (36, "<i4"), "size": (40, ("<f4", 3)), "pos": (52, ("<f4", 3)), "mat": (64, ("<f4", 9)),
                "rgba": (100, ("<f4", 4)), "reflectance": (128, "<f4")}
_CULLABLE = (mujoco.mjtGeom.mjGEOM_SPHERE.value, mujoco.mjtGeom.mjGEOM_CAPSULE.value,
             mujoco.mjtGeom.mjGEOM_ELLIPSOID.value, mujoco.mjtGeom.mjGEOM_CYLINDER.value,
             mujoco.mjtGeom.mjGEOM_BOX.value)
_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], np.float64)
_CODE_LO, _CODE_HI = 0.9955, 0.999
"""Alpha codes of the classes: within MuJoCo's opaque range (>= 0.995) and clear of the skybox's 1.0."""
_OCCLUSION_MIN = 24
"""Fewest boxes in view for which the occlusion test pays (below it only frustum culling runs)."""
_MIN_SPACING = 2.0 ** -13
"""Smallest code spacing accepted (2048 float ulps near 1; alpha interpolation error measured < 600)."""


def _geom_views(scn: mujoco.MjvScene) -> tuple[np.ndarray, np.ndarray] | None:
    """(structured view, byte rows) over ``scn.geoms``' memory, or None if the layout is not the expected one."""
    if scn.maxgeom < 2:
        return None
    geoms = scn.geoms
    g0, g1 = geoms[0], geoms[1]
    itemsize = int(g1.pos.ctypes.data - g0.pos.ctypes.data)
    base = int(g0.pos.ctypes.data) - _GEOM_FIELDS["pos"][0]
    if itemsize < 132 or any(int(getattr(g0, f).ctypes.data) - base != _GEOM_FIELDS[f][0]
                             for f in ("size", "pos", "mat", "rgba")):
        return None
    dtype = np.dtype({"names": list(_GEOM_FIELDS), "formats": [v[1] for v in _GEOM_FIELDS.values()],
                      "offsets": [v[0] for v in _GEOM_FIELDS.values()], "itemsize": itemsize})
    raw = (ctypes.c_uint8 * (scn.maxgeom * itemsize)).from_address(base)
    view = np.frombuffer(raw, dtype)
    rows = np.frombuffer(raw, np.uint8).reshape(scn.maxgeom, itemsize)
    saved = (g0.type, g0.objtype, g0.objid, g0.matid, g0.segid, float(g0.reflectance))
    g0.type, g0.objtype, g0.objid, g0.matid, g0.segid, g0.reflectance = 6, 5, 12345, -7, 4321, 0.25
    ok = (view[0]["type"], view[0]["objtype"], view[0]["objid"], view[0]["matid"], view[0]["segid"],
          float(view[0]["reflectance"])) == (6, 5, 12345, -7, 4321, 0.25)
    g0.type, g0.objtype, g0.objid, g0.matid, g0.segid, g0.reflectance = saved
    return (view, rows) if ok else None


class _FloatTarget:
    """An RGBA32F + DEPTH32F_STENCIL8 framebuffer of the frame size (MuJoCo's own is RGBA8 + DEPTH32F_STENCIL8)."""

    def __init__(self, width: int, height: int) -> None:
        gl = _gl_lib()
        self.width, self.height = width, height
        ids = (ctypes.c_uint * 1)()
        gl["glGenFramebuffers"](1, ids)
        self.fbo = int(ids[0])
        gl["glBindFramebuffer"](_GL_FRAMEBUFFER, self.fbo)
        self.buffers = []
        for fmt, attach in ((_GL_RGBA32F, _GL_COLOR_ATTACHMENT0), (_GL_DEPTH32F_STENCIL8, _GL_DEPTH_STENCIL_ATTACHMENT)):
            gl["glGenRenderbuffers"](1, ids)
            rb = int(ids[0])
            self.buffers.append(rb)
            gl["glBindRenderbuffer"](_GL_RENDERBUFFER, rb)
            gl["glRenderbufferStorage"](_GL_RENDERBUFFER, fmt, width, height)
            gl["glFramebufferRenderbuffer"](_GL_FRAMEBUFFER, attach, _GL_RENDERBUFFER, rb)
        complete = gl["glCheckFramebufferStatus"](_GL_FRAMEBUFFER) == _GL_FRAMEBUFFER_COMPLETE
        gl["glBindFramebuffer"](_GL_FRAMEBUFFER, 0)
        if not complete:
            raise RuntimeError("float framebuffer incomplete")
        self.rgba = np.empty((height, width, 4), np.float32)
        self.depth = np.empty((height, width), np.float32)

    def bind(self) -> None:
        gl = _GL
        gl["glBindFramebuffer"](_GL_FRAMEBUFFER, self.fbo)
        gl["glDrawBuffer"](_GL_COLOR_ATTACHMENT0)
        gl["glReadBuffer"](_GL_COLOR_ATTACHMENT0)

    def read(self, ctx: mujoco.MjrContext, depth: bool = True) -> None:
        """Read back (bottom-up rows) into ``rgba`` and ``depth``, then bind MuJoCo's offscreen buffer again
        (mjr_render draws into whatever is bound and rebinds MuJoCo's buffer at its end)."""
        self.bind()
        _GL["glReadPixels"](0, 0, self.width, self.height, _GL_RGBA, _GL_FLOAT, self.rgba.ctypes.data)
        if depth:
            _GL["glReadPixels"](0, 0, self.width, self.height, _GL_DEPTH_COMPONENT, _GL_FLOAT, self.depth.ctypes.data)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, ctx)

    def free(self) -> None:
        ids = (ctypes.c_uint * 1)(self.fbo)
        _GL["glDeleteFramebuffers"](1, ids)
        for rb in self.buffers:
            ids[0] = rb
            _GL["glDeleteRenderbuffers"](1, ids)


class _RangeMax:
    """Max of an image over rectangles of tiles, by a sparse table (built per frame, queried for many boxes)."""

    def __init__(self, width: int, height: int) -> None:
        self.tile = tile = max(4, -(-max(width, height) // 16))
        self.ny, self.nx = -(-height // tile), -(-width // tile)
        self.pad = np.full((self.ny * tile, self.nx * tile), -np.inf, np.float32)
        self.kx_n, self.ky_n = int(self.nx).bit_length(), int(self.ny).bit_length()
        self.table = np.full((self.kx_n, self.ky_n, self.ny, self.nx), -np.inf, np.float32)
        self.cols = np.empty((self.ny * tile, self.nx), np.float32)
        self.h, self.w = height, width

    def build(self, img: np.ndarray) -> None:
        t, ny, nx, tab = self.tile, self.ny, self.nx, self.table
        self.pad[:self.h, :self.w] = img
        cols = self.cols
        np.maximum(self.pad[:, 0::t], self.pad[:, 1::t], out=cols)
        for i in range(2, t):
            np.maximum(cols, self.pad[:, i::t], out=cols)
        row0 = tab[0, 0]
        np.maximum(cols[0::t], cols[1::t], out=row0)
        for i in range(2, t):
            np.maximum(row0, cols[i::t], out=row0)
        for ky in range(1, self.ky_n):
            s = 1 << (ky - 1)
            np.maximum(tab[0, ky - 1, :ny - s], tab[0, ky - 1, s:], out=tab[0, ky, :ny - s])
        for kx in range(1, self.kx_n):
            s = 1 << (kx - 1)
            np.maximum(tab[kx - 1, :, :, :nx - s], tab[kx - 1, :, :, s:], out=tab[kx, :, :, :nx - s])

    def query(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Max over the tile rectangles [lo, hi] (inclusive (k, 2) arrays of (x, y) tile indices)."""
        k = _LOG2[hi - lo + 1]
        kx, ky = k[:, 0], k[:, 1]
        x0, y0 = lo[:, 0], lo[:, 1]
        xb, yb = hi[:, 0] - (1 << kx) + 1, hi[:, 1] - (1 << ky) + 1
        tab = self.table
        return np.maximum(np.maximum(tab[kx, ky, y0, x0], tab[kx, ky, y0, xb]),
                          np.maximum(tab[kx, ky, yb, x0], tab[kx, ky, yb, xb]))


_LOG2 = np.array([0, 0] + [int(np.floor(np.log2(v))) for v in range(2, 1025)], np.intp)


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
        self.fast = FAST_PATH
        """This renderer's path (``FAST_PATH``'s value when it was made): True fast, False reference."""
        self.cull = 2
        """Fast path's geom culling: 2 frustum and occlusion, 1 frustum only, 0 none (for measurements)."""
        self.stats = {"fast": 0, "redraws": 0, "fallbacks": 0}
        """Fast frames rendered, of them drawn twice (a left-out geom could show), segmentation fallbacks."""
        self._target: _FloatTarget | None = None
        self._views = None
        self._classes: tuple[np.ndarray, int] | None = None
        self._pending = None
        self._hidden_prev: np.ndarray | None = None
        self._fast_static = None
        self._rangemax: _RangeMax | None = None
        self._rays = None
        self._rgb_f: np.ndarray | None = None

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
        self._views = None  # the geom views of the new scene, made on first need
        self._classes = self._pending = self._hidden_prev = self._fast_static = None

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
        """One render pass read back as (RGB uint8 HxWx3, z-depth metres float32 HxW).

        Fast path (``self.fast``): the pass also carries the classes for ``segmentation`` to decode (from
        the second frame of a model on: the class table comes with the first ``segmentation`` call).
        """
        if self.fast:
            out = self._fast_rgb_depth(data, camera_id, fog_end)
            if out is not None:
                return out
        self._pending = None
        self._gl.make_current()
        self._update(data, camera_id)
        self._set_fog(fog_end)
        mujoco.mjr_render(self._rect, self._scene, self._ctx)
        mujoco.mjr_readPixels(self._rgb, self._zbuf, self._rect, self._ctx)
        return np.flipud(self._rgb).copy(), np.flipud(self._to_metres(self._zbuf))

    def rgb(self, data: mujoco.MjData, camera_id: int, fog_end: float | None) -> np.ndarray:
        """RGB only (used for the chase camera; always the reference path)."""
        self._pending = None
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
        Reuses the scene built by the preceding ``rgb_depth`` call unless ``update`` is set. After a fast
        ``rgb_depth`` (same ``geom_class`` and ``background`` as before), decodes that pass instead.
        """
        self._gl.make_current()
        pending, self._pending = self._pending, None
        if pending is not None:
            made_with = pending[5]
            if not update and made_with is not None and made_with[0] is geom_class and made_with[1] == background:
                self._pending = pending
                seg = self._fast_segmentation(background)
                self._pending = None
                if seg is not None:
                    return seg
                self.stats["fallbacks"] += 1
            update = True  # the fast pass left the scene reduced
        if self.fast:
            if self._classes is None or self._classes[0] is not geom_class or self._classes[1] != background:
                self._fast_static = None  # codes follow the class table
            self._classes = (geom_class, background)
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

    # ------------------------------------------------------------------ fast path (FAST_PATH)
    def _fast_rgb_depth(self, data: mujoco.MjData, camera_id: int,
                        fog_end: float | None) -> tuple[np.ndarray, np.ndarray] | None:
        """The one-pass render (see ``FAST_PATH``), or None where this frame needs the reference path."""
        self._gl.make_current()
        self._update(data, camera_id)
        self._set_fog(fog_end)
        scn = self._scene
        n = scn.ngeom
        st = self._fast_static
        if st is None or st["n"] != n:
            st = self._fast_static = self._make_fast_static()
        if st is False:
            return None
        view, rows = self._views
        g = view[:n]
        if g["rgba"][:, 3].min() < 0.995:
            return None  # a transparent geom: blended, its alpha cannot carry a code
        cam = mujoco.mjv_averageCamera(*scn.camera)  # what mjr_render draws with (the two eyes are ipd apart)
        hx, hy, hz = cam.pos
        head = np.array((hx, hy, hz))
        for i in st["planes"]:  # a plane seen from below is drawn transparent
            px, py, pz = g[i]["pos"]
            m = g[i]["mat"]
            if (hx - px) * m[2] + (hy - py) * m[5] + (hz - pz) * m[8] < 0:
                return None
        fx, fy, fz = cam.forward
        ux, uy, uz = cam.up
        basis = np.array(((fy * uz - fz * uy, fz * ux - fx * uz, fx * uy - fy * ux), (ux, uy, uz), (fx, fy, fz)))
        near, far = float(cam.frustum_near), float(cam.frustum_far)
        bottom, top = float(cam.frustum_bottom), float(cam.frustum_top)
        hw = float(cam.frustum_width) or 0.5 * self.width / self.height * (top - bottom)
        left, right = float(cam.frustum_center) - hw, float(cam.frustum_center) + hw
        cullable = st["cullable"]

        # padded oriented bounding boxes' corners, relative to the camera, in eye coordinates
        pos, mat = g["pos"], g["mat"]
        fixed = st["fixed"]
        if not (np.array_equal(pos[fixed], st["fixed_pos"]) and np.array_equal(mat[fixed], st["fixed_mat"])):
            st = self._fast_static = self._make_fast_static()  # a world geom moved: corners anew
            fixed = st["fixed"]
        corners = st["corners"]
        mov = st["moving"]
        corners[mov] = pos[mov][:, None, :] + np.einsum("nij,nkj->nki", mat[mov].reshape(-1, 3, 3), st["local"][mov])
        rel = corners - head
        eye = rel @ basis.T
        # outside: all 8 corners beyond one frustum plane (near, far, right, left, top, bottom)
        planes = np.array(((0, 0, -1), (0, 0, 1), (near, 0, -right), (-near, 0, left), (0, near, -top),
                           (0, -near, bottom)))
        outside = ((eye @ planes.T + (near, -far, 0, 0, 0, 0)) > 0).all(1).any(1)
        outside &= cullable
        ez = eye[..., 2]
        zmin = ez.min(1)
        proj = ~outside & cullable & (zmin > near * 1.001)
        occlusion = self.cull >= 2 and proj.sum() >= _OCCLUSION_MIN
        if self.cull < 1:
            outside[:] = False
        prev = self._hidden_prev
        omit = proj & prev if occlusion and prev is not None and len(prev) == n else None
        draw = ~outside if omit is None else ~outside & ~omit
        g["rgba"][:, 3] = st["codes"]
        orig = rows[:n].copy()
        z = self._fast_pass(orig, draw, rows)
        if occlusion:
            # screen rectangles (in tiles) of the projectable boxes, 1 px of slack
            rm = self._rangemax
            ndc = eye[proj, :, :2] / ez[proj, :, None]
            scale = np.array((self.width / (right - left), self.height / (top - bottom))) * near
            offset = np.array((left * self.width / (right - left), bottom * self.height / (top - bottom))) + 0.5
            lim = np.array((self.width - 1, self.height - 1))
            lo = np.clip(np.floor(ndc.min(1) * scale - offset) - 1, 0, lim).astype(np.intp) // rm.tile
            hi = np.clip(np.ceil(ndc.max(1) * scale - offset) + 1, 0, lim).astype(np.intp) // rm.tile
            zmin_p = zmin[proj]
            rm.build(z)
            zmax = rm.query(lo, hi)
            if omit is not None and omit.any():
                need = omit.copy()
                need[proj] &= ~(zmin_p > zmax * (1 + 1e-4) + 1e-4)
                if need.any():  # a geom left out could show: draw again with it
                    self.stats["redraws"] += 1
                    z = self._fast_pass(orig, draw | need, rows)
                    rm.build(z)
                    zmax = rm.query(lo, hi)
            # left out next frame: clearly hidden now (a tile more round the box, 5 % depth margin)
            zwide = rm.query(np.maximum(lo - 1, 0), np.minimum(hi + 1, (rm.nx - 1, rm.ny - 1)))
            hidden = np.zeros(n, bool)
            hidden[proj] = zmin_p > zwide * 1.05 + 0.2
            self._hidden_prev = hidden
        else:
            self._hidden_prev = None
        self.stats["fast"] += 1
        t = self._target
        buf = self._rgb_f
        np.multiply(t.rgba[..., :3], 255.0, out=buf)
        np.clip(buf, 0.0, 255.0, out=buf)
        rgb = np.rint(buf, out=buf).astype(np.uint8)
        alpha = t.rgba[..., 3].copy()
        # geoms that may reach beyond the skybox (a cylinder of radius 0.7 zfar round the camera): the
        # reference segmentation shows them where the skybox covers them in RGB
        reach = 0.7 * far * 0.99 * 0.7071
        far_geom = ~outside & (~cullable | (np.abs(rel) > reach).any(axis=(1, 2)))
        if far_geom.any() and not far_geom[~st["is_plane"]].any():
            # only planes reach that far: a plane can show only where a sky pixel's ray points down onto it
            # (by more than 0.02 px); else the ID pass of the far geoms would find nothing
            sky = (alpha > 0.9995) | (alpha < 0.5)
            key = (left, right, bottom, top, near)
            if self._rays is None or self._rays[0] != key:
                xs = left + (np.arange(self.width) + 0.5) / self.width * (right - left)
                ys = bottom + (np.arange(self.height) + 0.5) / self.height * (top - bottom)
                gx, gy = np.meshgrid(xs, ys)  # rows bottom-up, as read back
                d = np.stack([gx, gy, np.full_like(gx, near)], -1).reshape(-1, 3)
                self._rays = (key, d / np.linalg.norm(d, axis=-1, keepdims=True))
            margin = 0.02 * (top - bottom) / (near * self.height)
            normals = g["mat"][far_geom & st["is_plane"]][:, 2::3].astype(np.float64)  # world plane normals
            dots = self._rays[1] @ (basis @ normals.T)  # (pixels, planes): ray . normal
            if not (dots.min(1)[sky.ravel()] < margin).any():
                far_geom[:] = False
        self._pending = (alpha, st["spacing"], st["ncls"], st["lut"], orig[far_geom], st["classes"])
        return np.flipud(rgb).copy(), np.flipud(z)

    def _make_fast_static(self) -> dict | bool:
        """Per-scene constants of the fast path (geom order is fixed per model), or False if it cannot run."""
        scn = self._scene
        n = scn.ngeom
        if self._views is None:
            self._views = _geom_views(scn) or False
        if self._views is False or n == 0 or scn.enabletransform or scn.stereo or self._ctx.offSamples:
            return False  # (multisampled offscreen buffer: the reference path resolves samples)
        g = self._views[0][:n]
        if self._classes is None:  # no class table yet: one code; a segmentation call renders its own pass
            lut = np.zeros(n + 1, np.int64)
        else:
            lut = self._segment_lut(*self._classes).copy()
        ncls = int(lut.max()) + 1
        spacing = (_CODE_HI - _CODE_LO) / max(ncls - 1, 1)
        if lut.min() < 0 or spacing < _MIN_SPACING or (g["matid"] >= 0).any() or (g["reflectance"] > 0).any():
            return False
        typ = g["type"].copy()
        # a scene geom's size is the scale of MuJoCo's unit shape: the half extents of its box, except that a
        # capsule's end caps add their radius to its half length
        half = g["size"].astype(np.float64)
        cap = typ == mujoco.mjtGeom.mjGEOM_CAPSULE.value
        half[cap, 2] += half[cap, :2].max(1)
        half = half * 1.01 + 1e-3
        if self._rangemax is None:
            self._rangemax = _RangeMax(self.width, self.height)
        if self._target is None:
            self._target = _FloatTarget(self.width, self.height)
            self._rgb_f = np.empty((self.height, self.width, 3), np.float32)
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._ctx)
        objid = g["objid"]
        body = np.where((g["objtype"] == mujoco.mjtObj.mjOBJ_GEOM.value) & (objid >= 0) & (objid < self._model.ngeom),
                        self._model.geom_bodyid[np.clip(objid, 0, self._model.ngeom - 1)], -1)
        fixed = body == 0  # world geoms: their boxes' corners are computed once (and checked every frame)
        local = _CORNERS[None] * half[:, None, :]
        pos, mat = g["pos"].astype(np.float64), g["mat"].astype(np.float64)
        corners = pos[:, None, :] + np.einsum("nij,nkj->nki", mat.reshape(n, 3, 3), local)
        return {"n": n, "classes": self._classes, "cullable": np.isin(typ, _CULLABLE), "fixed": fixed,
                "moving": ~fixed, "fixed_pos": g["pos"][fixed].copy(), "fixed_mat": g["mat"][fixed].copy(),
                "corners": corners,
                "local": local,
                "planes": np.flatnonzero(typ == mujoco.mjtGeom.mjGEOM_PLANE.value),
                "is_plane": typ == mujoco.mjtGeom.mjGEOM_PLANE.value, "lut": lut, "ncls": ncls,
                "spacing": spacing, "codes": (_CODE_LO + lut[g["segid"] + 1] * spacing).astype(np.float32)}

    def _fast_pass(self, orig: np.ndarray, draw: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Draw the ``draw`` geoms (scene order kept) into the float target; z-depth in metres, rows bottom-up."""
        idx = np.flatnonzero(draw)
        rows[:len(idx)] = orig[idx]
        self._scene.ngeom = len(idx)
        self._target.bind()
        mujoco.mjr_render(self._rect, self._scene, self._ctx)
        self._target.read(self._ctx)
        return self._to_metres(self._target.depth)

    def _fast_segmentation(self, background: int) -> np.ndarray | None:
        """Classes decoded from the alpha of the last fast ``rgb_depth`` (None: a code did not decode)."""
        alpha, spacing, ncls, lut, far_rows, _ = self._pending
        a = alpha.astype(np.float64)
        sky = (a > 0.9995) | (a < 0.5)
        k = np.rint((a - _CODE_LO) / spacing)
        bad = ~sky & ((np.abs(a - (_CODE_LO + k * spacing)) > 0.25 * spacing) | (k < 0) | (k >= ncls))
        if bad.any():
            return None
        seg = np.where(sky, background, k).astype(np.int64)
        if len(far_rows) and sky.any():
            view, rows = self._views
            rows[:len(far_rows)] = far_rows
            scn = self._scene
            scn.ngeom = len(far_rows)
            flags = scn.flags
            flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = True
            flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = True
            flags[mujoco.mjtRndFlag.mjRND_FOG] = False
            try:
                self._target.bind()
                mujoco.mjr_render(self._rect, scn, self._ctx)
                self._target.read(self._ctx, depth=False)
            finally:
                flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = False
                flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = False
            ids = np.rint(self._target.rgba[..., :3] * 255.0).astype(np.int64)
            segid = ids[..., 0] + (ids[..., 1] << 8) + (ids[..., 2] << 16)
            seg = np.where(sky, lut[np.where(segid < len(lut), segid, 0)], seg)
        return np.flipud(seg)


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
            if self._target is not None:
                self._target.free()
                self._target = None
            self._gl.free()
            self._gl = None

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass
