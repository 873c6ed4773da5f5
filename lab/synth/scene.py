"""A synthetic room as plain data, shared by the ray caster, the ground truth and the renderers.

World frame: metres, z up, floor at z = 0. Surfaces are of two sorts:

- :class:`Rect`: a planar parallelogram ``origin + a*u + b*v`` (a, b in [0, 1], ``u`` and ``v``
  orthogonal). Its normal ``unit(u x v)`` points to the side it is seen from; seen from the front,
  ``u`` points right and ``v`` up, so texture images come out upright. A rect belongs to one
  plane instance (``plane_id`` >= 0; several rects can share one, e.g. a wall split around a
  window) or is planar clutter that is no plane instance (``plane_id`` -1, e.g. books).
- :class:`Primitive`: a non-planar analytic surface (plane id -1) given in a local frame mapped to
  the world by ``world = centre + axes @ local``: ``ellipsoid`` (the unit sphere), ``cylinder`` and
  ``cone`` (the side ``x^2 + y^2 = r(z)^2`` for z in [0, 1] with ``r(z) = r0 + (r1 - r0) z``, over
  the angles ``theta`` in [theta0, theta1], optionally capped by discs at z = 0 and z = 1).

Texture coordinates (the same in the ray caster, the numpy shader and Cycles): a rect maps
``(a, b) -> (a * uv_scale[0], b * uv_scale[1])``; a cylinder or cone
``(theta / 2pi, z) * uv_scale``; an ellipsoid
``(longitude / 2pi, latitude / pi + 1/2) * uv_scale``. Textures repeat.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

SHAPES = ("ellipsoid", "cylinder", "cone")


@dataclass
class Rect:
    origin: np.ndarray
    u: np.ndarray
    v: np.ndarray
    plane_id: int
    kind: str
    material: str
    uv_scale: tuple[float, float] = (1.0, 1.0)

    @property
    def normal(self) -> np.ndarray:
        n = np.cross(self.u, self.v)
        return n / np.linalg.norm(n)

    @property
    def area(self) -> float:
        return float(np.linalg.norm(np.cross(self.u, self.v)))

    def corners(self) -> np.ndarray:
        o, u, v = self.origin, self.u, self.v
        return np.stack([o, o + u, o + u + v, o + v])


@dataclass
class Primitive:
    shape: str
    centre: np.ndarray
    axes: np.ndarray  # 3x3, columns are the local x, y, z axes in world units
    material: str
    kind: str
    r0: float = 1.0
    r1: float = 1.0
    caps: tuple[bool, bool] = (False, False)  # discs at z = 0 and z = 1
    theta: tuple[float, float] = (0.0, 2 * np.pi)
    uv_scale: tuple[float, float] = (1.0, 1.0)

    def bounding_corners(self) -> np.ndarray:
        """The 8 corners of a box in world space that contains the surface."""
        if self.shape == "ellipsoid":
            lo, hi = np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0])
        else:
            r = max(abs(self.r0), abs(self.r1))
            lo, hi = np.array([-r, -r, 0.0]), np.array([r, r, 1.0])
        grid = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                         for z in (lo[2], hi[2])])
        return self.centre + grid @ self.axes.T


@dataclass
class Light:
    """``kind``: ``point`` (``radius``), ``area`` (a square of side ``size`` facing ``direction``)
    or ``spot`` (``direction``, ``angle`` in radians). ``power`` in watts, ``color`` linear RGB."""

    kind: str
    position: np.ndarray
    power: float
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    direction: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, -1.0]))
    size: float = 0.1
    radius: float = 0.05
    angle: float = 1.2


@dataclass
class Material:
    """A texture recipe (see :mod:`lab.synth.textures`) and its shading parameters."""

    name: str
    texture: dict
    roughness: float = 0.7
    emission: float = 0.0  # emission strength (the texture is the emitted colour); the
    # generator rescales it by the scene's exposure, so 1 means white on screen
    ir_dropout: float = 0.0  # chance that a depth sensor returns nothing on it (dark, glossy)


@dataclass
class Scene:
    rects: list[Rect] = field(default_factory=list)
    prims: list[Primitive] = field(default_factory=list)
    lights: list[Light] = field(default_factory=list)
    materials: dict[str, Material] = field(default_factory=dict)
    plane_kinds: list[str] = field(default_factory=list)  # index = plane id
    floor_boxes: list[tuple[float, float, float, float]] = field(default_factory=list)
    height: float = 2.6
    obstacles: list[np.ndarray] = field(default_factory=list)  # (4, 2) floor footprints
    preset: str = ""
    seed: int = 0
    exposure: float = 0.0  # film exposure in stops

    @property
    def num_planes(self) -> int:
        return len(self.plane_kinds)

    @property
    def surfaces(self) -> int:
        """Surface index space: rects first, then primitives."""
        return len(self.rects) + len(self.prims)

    def surface_plane_ids(self) -> np.ndarray:
        """Plane id per surface index (-1 for primitives)."""
        return np.array([r.plane_id for r in self.rects] + [-1] * len(self.prims), dtype=np.int32)

    def surface_materials(self) -> list[str]:
        return [r.material for r in self.rects] + [p.material for p in self.prims]

    def to_dict(self) -> dict:
        """JSON-ready description (the Blender renderer and ``gt/scene.json`` read it)."""

        def arr(a):
            return np.asarray(a, dtype=np.float64).tolist()

        return {
            "preset": self.preset,
            "seed": self.seed,
            "height": self.height,
            "exposure": self.exposure,
            "floor_boxes": [list(b) for b in self.floor_boxes],
            "plane_kinds": self.plane_kinds,
            "rects": [{"origin": arr(r.origin), "u": arr(r.u), "v": arr(r.v),
                       "plane_id": r.plane_id,
                       "kind": r.kind, "material": r.material, "uv_scale": list(r.uv_scale)}
                      for r in self.rects],
            "prims": [{"shape": p.shape, "centre": arr(p.centre), "axes": arr(p.axes),
                       "material": p.material, "kind": p.kind, "r0": p.r0, "r1": p.r1,
                       "caps": list(p.caps), "theta": list(p.theta), "uv_scale": list(p.uv_scale)}
                      for p in self.prims],
            "lights": [{"kind": li.kind, "position": arr(li.position), "power": li.power,
                        "color": list(li.color), "direction": arr(li.direction), "size": li.size,
                        "radius": li.radius, "angle": li.angle} for li in self.lights],
            "materials": {m.name: {"texture": m.texture, "roughness": m.roughness,
                                   "emission": m.emission, "ir_dropout": m.ir_dropout}
                          for m in self.materials.values()},
        }
