"""A small MJCF writer for procedurally generated scenes, recording each geom's semantic class.

Scenes are built as XML once per reset and compiled (a few ms). Every geom is added through
``SceneBuilder.geom`` with a class name, so the geom-id -> class table is exact by construction.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

# Contact bits: the ego body collides with solid scenery; scenery never collides with itself.
EGO_CONTYPE = 1
SOLID_CONAFFINITY = 1


def _fmt(v) -> str:
    if isinstance(v, str):
        return v
    arr = np.atleast_1d(np.asarray(v, dtype=float))
    return " ".join(f"{x:.4g}" for x in arr)


@dataclass
class SceneBuilder:
    """Accumulates world geoms, bodies and cameras; compiles to a model plus a class-per-geom table."""

    class_names: tuple[str, ...]
    width: int
    height: int
    world: list[str] = field(default_factory=list)
    bodies: list[str] = field(default_factory=list)
    _geom_classes: list[tuple[str, int]] = field(default_factory=list)
    _count: int = 0

    def _geom_xml(self, cls: str, solid: bool, **attrs) -> str:
        if cls not in self.class_names:
            raise ValueError(f"unknown class {cls!r}; valid: {self.class_names}")
        name = f"g{self._count}_{cls}"
        self._count += 1
        self._geom_classes.append((name, self.class_names.index(cls)))
        attrs.setdefault("contype", 0)
        attrs.setdefault("conaffinity", SOLID_CONAFFINITY if solid else 0)
        body = " ".join(f'{k}="{_fmt(v)}"' for k, v in attrs.items())
        return f'<geom name="{name}" {body}/>'

    def geom(self, cls: str, solid: bool = False, **attrs) -> None:
        """Add a static world geom of semantic class ``cls`` (``solid``: the ego collides with it)."""
        self.world.append(self._geom_xml(cls, solid, **attrs))

    def mocap(self, name: str, cls: str, pos, yaw: float = 0.0, geoms: list[dict] | None = None) -> None:
        """Add a mocap body (moved kinematically each step) carrying solid geoms of class ``cls``."""
        inner = "".join(self._geom_xml(cls, True, **g) for g in (geoms or []))
        self.bodies.append(
            f'<body name="{name}" mocap="true" pos="{_fmt(pos)}" euler="0 0 {np.degrees(yaw):.4g}">{inner}</body>'
        )

    def body_xml(self, cls: str, geoms: list[dict], solid: bool = False, contype: int = 0) -> str:
        """Geoms (as XML) for a body the subclass writes itself, e.g. the ego vehicle."""
        return "".join(self._geom_xml(cls, solid, contype=contype, **g) for g in geoms)

    def compile(self, extra_bodies: str, sky: tuple, timestep: float, extent: float,
                render_size: int | tuple[int, int] = 0) -> tuple[mujoco.MjModel, np.ndarray]:
        """Compile the scene; returns the model and ``geom_class`` (class id per geom id, -1 unknown).

        ``render_size`` (an int or (width, height)) is the largest other frame rendered from the model.
        """
        rw, rh = (render_size, render_size) if np.isscalar(render_size) else render_size
        off_w, off_h = max(self.width, int(rw)), max(self.height, int(rh))
        xml = f"""<mujoco model="uno_gym_scene">
  <compiler angle="radian"/>
  <option timestep="{timestep}" gravity="0 0 0" integrator="implicitfast"/>
  <statistic extent="{extent}" center="0 0 0"/>
  <visual>
    <global offwidth="{off_w}" offheight="{off_h}"/>
    <quality shadowsize="0" offsamples="0"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.45 0.45 0.45" specular="0 0 0"/>
    <map znear="0.01" zfar="40" fogstart="0" fogend="10"/>
    <rgba fog="0.78 0.8 0.82 1" haze="0.8 0.85 0.9 1"/>
  </visual>
  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="{_fmt(sky[0])}" rgb2="{_fmt(sky[1])}"
             width="16" height="16"/>
  </asset>
  <worldbody>
    <light directional="true" pos="0 0 50" dir="-0.3 0.2 -1" diffuse="0.55 0.55 0.55" castshadow="false"/>
    {"".join(self.world)}
    {"".join(self.bodies)}
    {extra_bodies}
  </worldbody>
</mujoco>"""
        model = mujoco.MjModel.from_xml_string(xml)
        geom_class = np.full(model.ngeom, -1, np.int64)
        for name, cid in self._geom_classes:
            geom_class[model.geom(name).id] = cid
        return model, geom_class
