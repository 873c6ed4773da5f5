"""Building blocks of a room: the shell, openings, wall items, furniture and clutter.

:class:`SceneBuilder` owns the :class:`~lab.synth.scene.Scene` under construction, hands out plane
ids, and keeps the bookkeeping that placement needs: a floor occupancy grid (what stands on the
floor) and, per wall, the rectangles already taken (openings, furniture, pictures). Every function
takes the builder and a numpy ``Generator``; a function that finds no room for its item returns
False and adds nothing, so presets can ask for more than fits.

Furniture uses a local frame on the floor: origin, local x along the wall (``u``), local y
towards the wall (``-n``), z up. A box ``[x0, x1] x [y0, y1] x [z0, z1]`` in that frame has its
front (local -y) facing the room.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .scene import Light, Material, Primitive, Rect, Scene

UP = np.array([0.0, 0.0, 1.0])
GRID = 0.05  # floor occupancy cell (m)


# --------------------------------------------------------------------------------------------
# Bookkeeping


@dataclass
class Wall:
    origin: np.ndarray  # 3D point at s = 0, z = 0
    u: np.ndarray  # unit vector along the wall (right, seen from inside)
    n: np.ndarray  # unit inward normal
    length: float
    height: float
    plane_id: int
    material: str
    openings: list[tuple[float, float, float, float]] = field(default_factory=list)
    taken: list[tuple[float, float, float, float]] = field(default_factory=list)  # s0 s1 z0 z1

    def point(self, s: float, z: float, out: float = 0.0) -> np.ndarray:
        return self.origin + s * self.u + z * UP + out * self.n

    def is_free(self, s0: float, s1: float, z0: float, z1: float, margin: float = 0.05) -> bool:
        if s0 < 0.05 or s1 > self.length - 0.05 or z0 < 0 or z1 > self.height - 0.05:
            return False
        return not any(s0 < b1 + margin and s1 > b0 - margin
                       and z0 < c1 + margin and z1 > c0 - margin
                       for b0, b1, c0, c1 in self.taken)


@dataclass
class Frame2D:
    """A furniture frame on the floor: origin (x, y), local x axis ``ex``, local y axis ``ey``."""

    origin: np.ndarray
    ex: np.ndarray
    ey: np.ndarray

    @staticmethod
    def at(x: float, y: float, yaw: float) -> "Frame2D":
        c, s = np.cos(yaw), np.sin(yaw)
        return Frame2D(np.array([x, y]), np.array([c, s]), np.array([-s, c]))

    def to_world(self, p: np.ndarray) -> np.ndarray:
        p = np.asarray(p, dtype=np.float64)
        xy = self.origin + p[..., :1] * self.ex + p[..., 1:2] * self.ey
        return np.concatenate([xy, p[..., 2:3]], axis=-1)

    def vec(self, v: np.ndarray) -> np.ndarray:
        v = np.asarray(v, dtype=np.float64)
        return np.concatenate([v[..., :1] * self.ex + v[..., 1:2] * self.ey, v[..., 2:3]], axis=-1)

    def footprint(self, x0: float, x1: float, y0: float, y1: float) -> np.ndarray:
        pts = np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]], dtype=np.float64)
        return self.to_world(pts)[:, :2]


class FloorGrid:
    """Which floor cells are inside the room and which are taken by something standing there."""

    def __init__(self, boxes: list[tuple[float, float, float, float]]):
        b = np.array(boxes)
        self.x0, self.y0 = b[:, 0].min(), b[:, 1].min()
        nx = int(np.ceil((b[:, 2].max() - self.x0) / GRID))
        ny = int(np.ceil((b[:, 3].max() - self.y0) / GRID))
        xs = self.x0 + (np.arange(nx) + 0.5) * GRID
        ys = self.y0 + (np.arange(ny) + 0.5) * GRID
        self.cx, self.cy = np.meshgrid(xs, ys, indexing="ij")
        self.inside = np.zeros((nx, ny), bool)
        for x0, y0, x1, y1 in boxes:
            self.inside |= (self.cx > x0) & (self.cx < x1) & (self.cy > y0) & (self.cy < y1)
        self.taken = np.zeros_like(self.inside)

    def cells(self, poly: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Cells whose centre lies within ``margin`` of the convex polygon ``poly`` (k, 2)."""
        inside = np.ones_like(self.inside)
        k = len(poly)
        area = sum(poly[i, 0] * poly[(i + 1) % k, 1] - poly[(i + 1) % k, 0] * poly[i, 1]
                   for i in range(k))
        sign = 1.0 if area > 0 else -1.0
        for i in range(k):
            a, b = poly[i], poly[(i + 1) % k]
            e = (b - a) / np.linalg.norm(b - a)
            # Signed distance to the left of the edge (inside for a CCW polygon).
            d = sign * (e[0] * (self.cy - a[1]) - e[1] * (self.cx - a[0]))
            inside &= d > -margin
        return inside

    def fits(self, poly: np.ndarray, margin: float = 0.05) -> bool:
        c = self.cells(poly, margin)
        return bool(c.any()) and not np.any(c & (~self.inside | self.taken))

    def take(self, poly: np.ndarray) -> None:
        self.taken |= self.cells(poly, GRID / 2)


class SceneBuilder:
    def __init__(self, floor_boxes, height: float, preset: str, seed: int):
        self.scene = Scene(floor_boxes=[tuple(map(float, b)) for b in floor_boxes],
                           height=float(height), preset=preset, seed=seed)
        self.grid = FloorGrid(floor_boxes)
        self.walls: list[Wall] = []
        self.floor_id, self.floor_mat = -1, ""

    # ---- ids, materials, surfaces
    def new_plane(self, kind: str) -> int:
        self.scene.plane_kinds.append(kind)
        return len(self.scene.plane_kinds) - 1

    def material(self, name: str, texture: dict, **kw) -> str:
        if name not in self.scene.materials:
            self.scene.materials[name] = Material(name=name, texture=texture, **kw)
        return name

    def rect(self, origin, u, v, plane_id: int, material: str) -> Rect:
        """A planar rect of plane ``plane_id`` (-1: planar clutter, not a plane instance)."""
        u, v = np.asarray(u, float), np.asarray(v, float)
        tile = self.scene.materials[material].texture.get("tile")
        scale = (np.linalg.norm(u) / tile, np.linalg.norm(v) / tile) if tile else (1.0, 1.0)
        kind = self.scene.plane_kinds[plane_id] if plane_id >= 0 else "clutter"
        r = Rect(np.asarray(origin, float), u, v, plane_id, kind, material,
                 (float(scale[0]), float(scale[1])))
        self.scene.rects.append(r)
        return r

    def prim(self, shape: str, centre, axes, material: str, kind: str, **kw) -> Primitive:
        tile = self.scene.materials[material].texture.get("tile")
        if tile and "uv_scale" not in kw:
            axes_ = np.asarray(axes, float)
            ring = 2 * np.pi * np.linalg.norm(axes_[:, 0]) * max(kw.get("r0", 1.0),
                                                                 kw.get("r1", 1.0))
            height = np.linalg.norm(axes_[:, 2]) * (2.0 if shape == "ellipsoid" else 1.0)
            kw["uv_scale"] = (max(1.0, round(ring / tile)), max(height / tile, 0.05))
        p = Primitive(shape, np.asarray(centre, float), np.asarray(axes, float), material, kind,
                      **kw)
        self.scene.prims.append(p)
        return p

    def light(self, kind: str, position, power: float, **kw) -> None:
        self.scene.lights.append(Light(kind, np.asarray(position, float), float(power), **kw))

    def box(self, frame: Frame2D, lo, hi, material: str, top_kind: str,
            side_kind: str | None = None,
            skip: tuple[str, ...] = ("bottom",), clutter: bool = False) -> dict[str, int]:
        """Add the faces of a box; every face is its own plane, or with ``clutter`` none is a plane
        instance (id -1: small things such as books). Returns face -> id."""
        (x0, y0, z0), (x1, y1, z1) = lo, hi
        dx, dy, dz = x1 - x0, y1 - y0, z1 - z0
        side_kind = side_kind or top_kind + "_side"
        faces = {
            "top": ((x0, y0, z1), (dx, 0, 0), (0, dy, 0)),
            "bottom": ((x0, y1, z0), (dx, 0, 0), (0, -dy, 0)),
            "front": ((x0, y0, z0), (dx, 0, 0), (0, 0, dz)),
            "back": ((x1, y1, z0), (-dx, 0, 0), (0, 0, dz)),
            "left": ((x0, y1, z0), (0, -dy, 0), (0, 0, dz)),
            "right": ((x1, y0, z0), (0, dy, 0), (0, 0, dz)),
        }
        ids: dict[str, int] = {}
        for name, (o, u, v) in faces.items():
            if name in skip:
                continue
            if clutter:
                pid = -1
            elif name == "top":
                pid = self.new_plane(top_kind)
            else:
                pid = self.new_plane("table_bottom" if name == "bottom" and top_kind == "table_top"
                                     else side_kind)
            self.rect(frame.to_world(np.array(o)), frame.vec(np.array(u)), frame.vec(np.array(v)),
                      pid, material)
            ids[name] = pid
        return ids

    def obstacle(self, poly: np.ndarray) -> None:
        self.grid.take(poly)
        self.scene.obstacles.append(np.asarray(poly, float))


# --------------------------------------------------------------------------------------------
# Room shell


def floor_polygon(boxes) -> np.ndarray:
    """CCW outline of a union of one or two axis-aligned boxes (rectangle or L)."""
    if len(boxes) == 1:
        x0, y0, x1, y1 = boxes[0]
        return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float)
    (ax0, ay0, ax1, ay1), (bx0, by0, bx1, by1) = boxes
    # L: box A along the bottom, box B on top of it starting at A's left edge.
    assert ax0 == bx0 and ay1 == by0 and bx1 < ax1
    return np.array([[ax0, ay0], [ax1, ay0], [ax1, ay1], [bx1, ay1], [bx1, by1], [bx0, by1]], float)


def room_shell(b: SceneBuilder, rng: np.random.Generator, wall_mat: str, floor_mat: str,
               ceiling_mat: str) -> None:
    scene = b.scene
    floor_id, ceil_id = b.new_plane("floor"), b.new_plane("ceiling")
    b.floor_id, b.floor_mat = floor_id, floor_mat
    H = scene.height
    for x0, y0, x1, y1 in scene.floor_boxes:
        b.rect((x0, y0, 0), (x1 - x0, 0, 0), (0, y1 - y0, 0), floor_id, floor_mat)
        b.rect((x0, y1, H), (x1 - x0, 0, 0), (0, y0 - y1, 0), ceil_id, ceiling_mat)
    poly = floor_polygon(scene.floor_boxes)
    for i in range(len(poly)):
        a, c = poly[i], poly[(i + 1) % len(poly)]
        L = float(np.linalg.norm(c - a))
        u = np.append((a - c) / L, 0.0)
        n = np.cross(u, UP)  # inward: u runs right as seen from inside
        b.walls.append(Wall(np.append(c, 0.0), u, n, L, H, b.new_plane("wall"), wall_mat))


def finish_walls(b: SceneBuilder) -> None:
    """Emit each wall's rects, split around its openings (all one plane id)."""
    for w in b.walls:
        ops = sorted(w.openings)
        cuts = sorted({0.0, w.length, *[o[0] for o in ops], *[o[1] for o in ops]})
        spans = []  # (s0, s1, [(z0, z1) pieces])
        for s0, s1 in zip(cuts[:-1], cuts[1:]):
            hole = next((o for o in ops if o[0] <= s0 + 1e-9 and o[1] >= s1 - 1e-9), None)
            pieces = [(0.0, w.height)] if hole is None else [(0.0, hole[2]), (hole[3], w.height)]
            spans.append((s0, s1, [p for p in pieces if p[1] - p[0] > 1e-6]))
        merged = []
        for s in spans:  # merge neighbouring full-height spans
            if merged and merged[-1][2] == s[2] and len(s[2]) == 1 and s[2][0] == (0.0, w.height):
                merged[-1] = (merged[-1][0], s[1], s[2])
            else:
                merged.append(s)
        for s0, s1, pieces in merged:
            for z0, z1 in pieces:
                b.rect(w.point(s0, z0), w.u * (s1 - s0), UP * (z1 - z0), w.plane_id, w.material)


def _reveal(b: SceneBuilder, w: Wall, s0, s1, z0, z1, depth, kind, mat, sill: bool) -> None:
    """Jambs, head (and sill) of an opening recessed ``depth`` into the wall: one plane each."""
    n, u = w.n, w.u
    b.rect(w.point(s0, z0), -depth * n, UP * (z1 - z0), b.new_plane(kind), mat)  # faces +u
    b.rect(w.point(s1, z0, -depth), depth * n, UP * (z1 - z0), b.new_plane(kind), mat)  # faces -u
    b.rect(w.point(s0, z1, -depth), u * (s1 - s0), depth * n, b.new_plane(kind), mat)  # faces down
    if sill:
        b.rect(w.point(s0, z0), u * (s1 - s0), -depth * n, b.new_plane(kind), mat)  # faces up


def _pick_wall_slot(b: SceneBuilder, rng, width, z0, z1, tries=30, walls=None, margin=0.08):
    walls = [w for w in (walls or b.walls) if w.length > width + 0.3]
    for _ in range(tries):
        if not walls:
            return None
        w = walls[rng.integers(len(walls))]
        s0 = rng.uniform(0.1, w.length - width - 0.1)
        if w.is_free(s0, s0 + width, z0, z1, margin):
            return w, s0
    return None


def door(b: SceneBuilder, rng, mat: str, frame_mat: str) -> bool:
    width, height = rng.uniform(0.8, 0.95), rng.uniform(2.0, min(2.15, b.scene.height - 0.25))
    slot = _pick_wall_slot(b, rng, width, 0.0, height)
    if slot is None:
        return False
    w, s0 = slot
    s1 = s0 + width
    handle_s = s1 - 0.08 if rng.random() < 0.5 else s0 + 0.08
    if rng.random() < 0.7:  # set into the wall, a few cm recessed, with reveals
        depth = rng.uniform(0.02, 0.06)
        w.openings.append((s0, s1, 0.0, height))
        _reveal(b, w, s0, s1, 0.0, height, depth, "door_reveal", frame_mat, sill=False)
        # The floor runs on under the recessed door (same plane as the floor).
        b.rect(w.point(s0, 0.0), w.u * width, -depth * w.n, b.floor_id, b.floor_mat)
        out = -depth
    else:  # a panel proud of the wall
        out = rng.uniform(0.01, 0.02)
    b.rect(w.point(s0, 0.0, out), w.u * width, UP * height, b.new_plane("door"), mat)
    knob = w.point(handle_s, 1.0, out + 0.05)
    b.prim("ellipsoid", knob, np.eye(3) * 0.03,
           b.material("metal", {"type": "metal", "color": (0.7, 0.7, 0.72), "seed": 5},
                      roughness=0.3), "door_handle")
    b.prim("cylinder", w.point(handle_s, 1.0, out),
           np.column_stack([w.u * 0.01, UP * 0.01, w.n * 0.05]),
           "metal", "door_handle")
    w.taken.append((s0 - 0.05, s1 + 0.05, 0.0, height + 0.05))
    # Keep the floor in front of the door clear.
    f = Frame2D(w.point(s0 + width / 2, 0)[:2], w.u[:2], -w.n[:2])
    b.grid.take(f.footprint(-width / 2 - 0.1, width / 2 + 0.1, -1.0, 0.0))
    return True


def window(b: SceneBuilder, rng, frame_mat: str, glass_mat: str, light_power: float) -> bool:
    width, height = rng.uniform(0.8, 1.8), rng.uniform(0.9, 1.4)
    z0 = rng.uniform(0.8, 1.0)
    z1 = min(z0 + height, b.scene.height - 0.25)
    slot = _pick_wall_slot(b, rng, width, z0, z1)
    if slot is None:
        return False
    w, s0 = slot
    s1 = s0 + width
    depth = rng.uniform(0.08, 0.16)
    w.openings.append((s0, s1, z0, z1))
    _reveal(b, w, s0, s1, z0, z1, depth, "window_reveal", frame_mat, sill=True)
    b.rect(w.point(s0, z0, -depth), w.u * width, UP * (z1 - z0), b.new_plane("window"), glass_mat)
    if width > 1.0:  # a mullion in front of the glass
        f = Frame2D(w.point(s0 + width / 2, 0, -depth)[:2], w.u[:2], -w.n[:2])
        b.box(f, (-0.025, -0.04, z0), (0.025, 0.0, z1), frame_mat, "window_frame", "window_frame",
              skip=("bottom", "top", "back"))
    w.taken.append((s0 - 0.05, s1 + 0.05, z0 - 0.05, z1 + 0.05))
    b.light("area", w.point((s0 + s1) / 2, (z0 + z1) / 2, 0.25), light_power,
            color=(0.85, 0.92, 1.0), direction=w.n.copy(), size=float(min(width, z1 - z0)))
    return True


def wall_item(b: SceneBuilder, rng, kind: str, mat: str, width: float, height: float,
              z0: float, proud: float, walls=None) -> Wall | None:
    """A flat item (poster, whiteboard, screen) ``proud`` metres in front of a wall."""
    slot = _pick_wall_slot(b, rng, width, z0, z0 + height, walls=walls)
    if slot is None:
        return None
    w, s0 = slot
    b.rect(w.point(s0, z0, proud), w.u * width, UP * height, b.new_plane(kind), mat)
    w.taken.append((s0, s0 + width, z0, z0 + height))
    return w


def picture_frame(b: SceneBuilder, rng, picture_mat: str, frame_mat: str) -> bool:
    width, height = rng.uniform(0.3, 0.8), rng.uniform(0.3, 0.7)
    z0 = rng.uniform(1.1, 1.6)
    slot = _pick_wall_slot(b, rng, width, z0, z0 + height)
    if slot is None:
        return False
    w, s0 = slot
    border = rng.uniform(0.03, 0.06)
    proud_frame, proud_pic = rng.uniform(0.008, 0.012), rng.uniform(0.003, 0.006)
    fid = b.new_plane("frame")
    s1, z1 = s0 + width, z0 + height
    for (a0, a1, c0, c1) in [(s0, s1, z0, z0 + border), (s0, s1, z1 - border, z1),
                             (s0, s0 + border, z0 + border, z1 - border),
                             (s1 - border, s1, z0 + border, z1 - border)]:
        b.rect(w.point(a0, c0, proud_frame), w.u * (a1 - a0), UP * (c1 - c0), fid, frame_mat)
    b.rect(w.point(s0 + border, z0 + border, proud_pic), w.u * (width - 2 * border),
           UP * (height - 2 * border), b.new_plane("picture"), picture_mat)
    w.taken.append((s0, s1, z0, z1))
    return True


# --------------------------------------------------------------------------------------------
# Furniture


def _against_wall(b: SceneBuilder, rng, width: float, depth: float, height: float, gap=0.01,
                  tries=40, walls=None) -> Frame2D | None:
    """A frame whose local x runs along a wall, local y = 0 at the wall; the item spans
    x in [-width/2, width/2], y in [-depth, 0] and fits the floor and the wall."""
    walls = [w for w in (walls or b.walls) if w.length > width + 0.2]
    for _ in range(tries):
        if not walls:
            return None
        w = walls[rng.integers(len(walls))]
        s = rng.uniform(width / 2 + 0.05, w.length - width / 2 - 0.05)
        if not w.is_free(s - width / 2, s + width / 2, 0.0, height, margin=0.02):
            continue
        f = Frame2D(w.point(s, 0, gap)[:2], w.u[:2], -w.n[:2])
        poly = f.footprint(-width / 2, width / 2, -depth, 0.0)
        if b.grid.fits(poly, margin=0.0):
            w.taken.append((s - width / 2, s + width / 2, 0.0, height))
            b.obstacle(poly)
            return f
    return None


def _free_standing(b: SceneBuilder, rng, width, depth, margin=0.5, tries=60, yaw=None):
    nx, ny = b.grid.inside.shape
    for _ in range(tries):
        x = b.grid.x0 + rng.uniform(0, nx * GRID)
        y = b.grid.y0 + rng.uniform(0, ny * GRID)
        f = Frame2D.at(x, y, rng.uniform(0, np.pi) if yaw is None else yaw)
        poly = f.footprint(-width / 2, width / 2, -depth / 2, depth / 2)
        if b.grid.fits(poly, margin=margin):
            b.obstacle(poly)
            return f
    return None


def _legs(b: SceneBuilder, f: Frame2D, x0, x1, y0, y1, height, radius, mat, inset=0.05) -> None:
    for x in (x0 + inset, x1 - inset):
        for y in (y0 + inset, y1 - inset):
            b.prim("cylinder", f.to_world(np.array([x, y, 0.0])), np.diag([radius, radius, height]),
                   mat, "leg")


def table(b: SceneBuilder, f: Frame2D, x0, x1, y0, y1, height, top_mat, leg_mat) -> None:
    t = 0.035
    b.box(f, (x0, y0, height - t), (x1, y1, height), top_mat, "table_top", "table_edge", skip=())
    _legs(b, f, x0, x1, y0, y1, height - t, 0.02, leg_mat)


def table_pair(b: SceneBuilder, rng, top_mat, leg_mat) -> bool:
    """Two tables of the same height side by side with a small gap (not touching)."""
    w, d, gap = rng.uniform(0.7, 1.2), rng.uniform(0.6, 0.9), rng.uniform(0.05, 0.2)
    f = _free_standing(b, rng, 2 * w + gap, d, margin=0.55,
                       yaw=float(rng.choice([0.0, np.pi / 2])) + rng.uniform(-0.05, 0.05))
    if f is None:
        return False
    h = rng.uniform(0.72, 0.76)
    table(b, f, -w - gap / 2, -gap / 2, -d / 2, d / 2, h, top_mat, leg_mat)
    table(b, f, gap / 2, w + gap / 2, -d / 2, d / 2, h, top_mat, leg_mat)
    for x in (-w / 2 - gap / 2, w / 2 + gap / 2):
        tabletop_clutter(b, rng, f, x, 0.0, h, w * 0.8, d * 0.8)
    return True


def single_table(b: SceneBuilder, rng, top_mat, leg_mat, low: bool = False) -> bool:
    w, d = ((rng.uniform(0.8, 1.2), rng.uniform(0.5, 0.7)) if low
            else (rng.uniform(0.8, 1.4), rng.uniform(0.6, 0.9)))
    f = _free_standing(b, rng, w, d, margin=0.55)
    if f is None:
        return False
    h = rng.uniform(0.4, 0.48) if low else rng.uniform(0.72, 0.76)
    table(b, f, -w / 2, w / 2, -d / 2, d / 2, h, top_mat, leg_mat)
    tabletop_clutter(b, rng, f, 0.0, 0.0, h, w * 0.8, d * 0.8)
    return True


def tabletop_clutter(b: SceneBuilder, rng, f: Frame2D, cx, cy, z, w, d) -> None:
    for _ in range(rng.integers(0, 3)):
        x, y = cx + rng.uniform(-w / 2, w / 2), cy + rng.uniform(-d / 2, d / 2)
        p = f.to_world(np.array([x, y, z]))
        mat = b.material(f"ceramic{rng.integers(4)}",
                         {"type": "plain", "color": tuple(rng.uniform(0.2, 0.9, 3)),
                          "seed": int(rng.integers(1 << 30))}, roughness=0.3)
        kind = rng.integers(3)
        if kind == 0:
            r = rng.uniform(0.04, 0.1)
            b.prim("ellipsoid", p + [0, 0, r], np.eye(3) * r, mat, "sphere")
        elif kind == 1:
            r, h = rng.uniform(0.03, 0.06), rng.uniform(0.08, 0.3)
            b.prim("cylinder", p, np.diag([r, r, h]), mat, "cylinder", caps=(False, True))
        else:
            r, h = rng.uniform(0.04, 0.08), rng.uniform(0.1, 0.25)
            b.prim("cone", p, np.diag([1, 1, h]), mat, "vase", r0=r * 0.6, r1=r, caps=(False, True))


def desk(b: SceneBuilder, rng, top_mat, side_mat, screen_mat) -> bool:
    w, d, h = rng.uniform(1.1, 1.6), rng.uniform(0.6, 0.75), rng.uniform(0.72, 0.76)
    f = _against_wall(b, rng, w, d, h)
    if f is None:
        return False
    t = 0.03
    b.box(f, (-w / 2, -d, h - t), (w / 2, 0, h), top_mat, "desk", "desk_edge", skip=("back",))
    for x in (-w / 2, w / 2 - 0.025):
        b.box(f, (x, -d + 0.02, 0), (x + 0.025, -0.01, h - t), side_mat, "desk_panel", "desk_panel",
              skip=("bottom", "top", "back"))
    if rng.random() < 0.6:  # drawer unit with a proud front
        dw = 0.4
        x = w / 2 - 0.025 - dw - 0.01
        b.box(f, (x, -d + 0.05, 0.0), (x + dw, -0.02, h - t - 0.05), side_mat, "cabinet",
              skip=("bottom", "back"))
        b.rect(f.to_world(np.array([x + 0.01, -d + 0.05 - 0.003, 0.05])),
               f.vec(np.array([dw - 0.02, 0, 0])),
               np.array([0, 0, h - t - 0.15]), b.new_plane("cabinet_face"), side_mat)
    # Monitor: a thin box on a stand, the screen a few mm proud of its front.
    mw, mh = rng.uniform(0.45, 0.65), rng.uniform(0.3, 0.4)
    y = -0.25
    z0 = h + 0.12
    b.box(f, (-mw / 2, y, z0), (mw / 2, y + 0.03, z0 + mh), side_mat, "monitor", skip=("bottom",))
    b.rect(f.to_world(np.array([-mw / 2 + 0.015, y - 0.003, z0 + 0.015])),
           f.vec(np.array([mw - 0.03, 0, 0])),
           np.array([0, 0, mh - 0.03]), b.new_plane("screen"), screen_mat)
    b.prim("cylinder", f.to_world(np.array([0, y + 0.015, h])), np.diag([0.02, 0.02, 0.12]),
           "metal", "stand")
    b.prim("cylinder", f.to_world(np.array([0, y + 0.015, h])), np.diag([0.1, 0.1, 0.01]), "metal",
           "stand", caps=(False, True))
    if rng.random() < 0.6:
        table_lamp(b, rng, f.to_world(np.array([-w / 2 + 0.15, -0.15, h])))
    tabletop_clutter(b, rng, f, 0.2, -d + 0.2, h, 0.3, 0.2)
    return True


def shelf(b: SceneBuilder, rng, mat, book_mats) -> bool:
    w, d, h = (rng.uniform(0.7, 1.2), rng.uniform(0.28, 0.4),
               rng.uniform(1.5, min(2.1, b.scene.height - 0.2)))
    f = _against_wall(b, rng, w, d, h)
    if f is None:
        return False
    t = 0.02
    for x in (-w / 2, w / 2 - t):
        b.box(f, (x, -d, 0), (x + t, 0, h), mat, "shelf_side", "shelf_side",
              skip=("bottom", "back"))
    b.rect(f.to_world(np.array([-w / 2 + t, -0.01, 0])), f.vec(np.array([w - 2 * t, 0, 0])),
           np.array([0, 0, h]), b.new_plane("shelf_back"), mat)
    n = int(rng.integers(3, 6))
    levels = np.linspace(0.05, h - t, n)
    for z in levels:
        b.box(f, (-w / 2 + t, -d, z), (w / 2 - t, -0.01, z + t), mat, "shelf", "shelf_edge",
              skip=("back", "left", "right"))
    for z0, z1 in zip(levels[:-1], levels[1:]):
        x = -w / 2 + t + rng.uniform(0.0, 0.1)
        while True:
            bw = rng.uniform(0.02, 0.06)
            if x + bw > w / 2 - t - 0.02 or rng.random() < 0.08:
                break
            bh = min(rng.uniform(0.15, 0.3), z1 - z0 - t - 0.02)
            bd = rng.uniform(0.15, d - 0.03)
            m = book_mats[rng.integers(len(book_mats))]
            b.box(f, (x, -0.02 - bd, z0 + t), (x + bw, -0.02, z0 + t + bh), m, "book",
                  skip=("bottom", "back"), clutter=True)
            x += bw + rng.uniform(0.0, 0.01)
    return True


def cabinet(b: SceneBuilder, rng, body_mat, face_mat) -> bool:
    w, d, h = rng.uniform(0.6, 1.6), rng.uniform(0.4, 0.6), rng.uniform(0.6, 1.0)
    f = _against_wall(b, rng, w, d, h)
    if f is None:
        return False
    b.box(f, (-w / 2, -d, 0), (w / 2, 0, h), body_mat, "cabinet", "cabinet_side",
          skip=("bottom", "back"))
    doors = int(np.clip(round(w / 0.45), 1, 3))
    dw = (w - 0.02) / doors
    for i in range(doors):
        x = -w / 2 + 0.01 + i * dw
        b.rect(f.to_world(np.array([x + 0.003, -d - 0.004, 0.06])),
               f.vec(np.array([dw - 0.006, 0, 0])),
               np.array([0, 0, h - 0.08]), b.new_plane("cabinet_face"), face_mat)
        hx = x + (dw - 0.05 if i % 2 == 0 else 0.05)
        b.prim("cylinder", f.to_world(np.array([hx, -d - 0.004, h - 0.2])),
               np.column_stack([np.append(f.ex, 0) * 0.008, np.append(f.ey, 0) * -0.03, UP * 0.12]),
               "metal", "handle")
    tabletop_clutter(b, rng, f, 0.0, -d / 2, h, w * 0.8, d * 0.6)
    if rng.random() < 0.4:
        table_lamp(b, rng, f.to_world(np.array([w / 2 - 0.15, -d / 2, h])))
    return True


def bed(b: SceneBuilder, rng, frame_mat, sheet_mat, pillow_mat) -> bool:
    w, L = rng.choice([0.9, 1.4, 1.6]) + rng.uniform(0, 0.1), rng.uniform(1.9, 2.1)
    f = _against_wall(b, rng, w, L, 1.0)
    if f is None:
        return False
    b.box(f, (-w / 2, -L, 0), (w / 2, 0, 0.3), frame_mat, "bed_frame", skip=("bottom", "back"))
    b.box(f, (-w / 2 + 0.03, -L + 0.03, 0.3), (w / 2 - 0.03, -0.03, 0.52), sheet_mat, "bed",
          "mattress_side", skip=("bottom",))
    b.box(f, (-w / 2, -0.05, 0), (w / 2, 0, rng.uniform(0.9, 1.1)), frame_mat, "headboard",
          skip=("bottom", "back"))
    n = 1 if w < 1.2 else 2
    for i in range(n):
        x = (i - (n - 1) / 2) * w / n
        p = f.to_world(np.array([x, -0.25, 0.58]))
        axes = np.column_stack([np.append(f.ex, 0) * (w / n * 0.4), np.append(f.ey, 0) * 0.17,
                                UP * 0.07])
        b.prim("ellipsoid", p, axes, pillow_mat, "pillow")
    return True


def sofa(b: SceneBuilder, rng, fabric_mat, cushion_mat) -> bool:
    w, d = rng.uniform(1.6, 2.3), rng.uniform(0.8, 0.95)
    f = _against_wall(b, rng, w, d, 0.9)
    if f is None:
        return False
    b.box(f, (-w / 2, -d, 0), (w / 2, 0, 0.42), fabric_mat, "sofa_seat", skip=("bottom", "back"))
    b.box(f, (-w / 2, -0.2, 0.42), (w / 2, 0, 0.85), fabric_mat, "sofa_back",
          skip=("bottom", "back"))
    for x in (-w / 2, w / 2 - 0.18):
        b.box(f, (x, -d, 0.42), (x + 0.18, -0.2, 0.62), fabric_mat, "sofa_arm", skip=("bottom",))
    for i in range(int(rng.integers(1, 4))):
        x = rng.uniform(-w / 2 + 0.4, w / 2 - 0.4)
        p = f.to_world(np.array([x, -0.32, 0.6]))
        axes = np.column_stack([np.append(f.ex, 0) * 0.2, np.append(f.ey, 0) * 0.08, UP * 0.18])
        b.prim("ellipsoid", p, axes, cushion_mat, "cushion")
    return True


def chair(b: SceneBuilder, rng, seat_mat, leg_mat, f: Frame2D | None = None) -> bool:
    s = rng.uniform(0.4, 0.48)
    if f is None:
        f = _free_standing(b, rng, s + 0.05, s + 0.05, margin=0.4)
        if f is None:
            return False
    h = rng.uniform(0.43, 0.47)
    b.box(f, (-s / 2, -s / 2, h - 0.03), (s / 2, s / 2, h), seat_mat, "chair_seat",
          skip=("bottom",))
    _legs(b, f, -s / 2, s / 2, -s / 2, s / 2, h - 0.03, 0.015, leg_mat, inset=0.03)
    # Curved back: a cylindrical shell behind the seat, on two posts.
    R = s * 0.9
    c = f.to_world(np.array([0.0, s / 2 - R, h + 0.12]))
    axes = np.column_stack([np.append(f.ex, 0) * R, np.append(f.ey, 0) * R, UP * 0.3])
    b.prim("cylinder", c, axes, seat_mat, "chair_back", theta=(np.pi / 2 - 0.45, np.pi / 2 + 0.45))
    for x in (-s / 2 + 0.04, s / 2 - 0.04):
        b.prim("cylinder", f.to_world(np.array([x, s / 2 - 0.03, h])),
               np.diag([0.012, 0.012, 0.45]),
               leg_mat, "chair_post")
    return True


def boxes(b: SceneBuilder, rng, mats) -> bool:
    """A small stack of boxes on the floor, each face its own plane."""
    w, d = rng.uniform(0.3, 0.6), rng.uniform(0.3, 0.5)
    f = _free_standing(b, rng, w, d, margin=0.45)
    if f is None:
        f = _against_wall(b, rng, w, d, 1.0, gap=0.05)
        if f is None:
            return False
        f = Frame2D(f.to_world(np.array([0.0, -d / 2, 0.0]))[:2], f.ex, f.ey)
    z = 0.0
    for i in range(int(rng.integers(1, 4))):
        h = rng.uniform(0.2, 0.4)
        sw, sd = w * rng.uniform(0.7, 1.0) ** i, d * rng.uniform(0.7, 1.0) ** i
        g = Frame2D.at(*f.origin,
                       float(np.arctan2(f.ex[1], f.ex[0]) + rng.uniform(-0.3, 0.3) * (i > 0)))
        b.box(g, (-sw / 2, -sd / 2, z), (sw / 2, sd / 2, z + h), mats[rng.integers(len(mats))],
              "box_face", "box_face")
        z += h
    return True


def platform(b: SceneBuilder, rng, top_mat, side_mat) -> bool:
    """A raised platform along a wall, with one or two steps in front."""
    w, d, h = rng.uniform(1.2, 2.2), rng.uniform(0.8, 1.3), rng.uniform(0.15, 0.3)
    steps = int(rng.integers(1, 3))
    tread = 0.3
    f = _against_wall(b, rng, w, d + steps * tread, h)
    if f is None:
        return False
    b.box(f, (-w / 2, -d, 0), (w / 2, 0, h), top_mat, "platform", "platform_side",
          skip=("bottom", "back"))
    for i in range(steps):
        z1 = h * (steps - i) / (steps + 1)
        y1 = -d - i * tread
        b.box(f, (-w / 2 + 0.1, y1 - tread, 0), (w / 2 - 0.1, y1, z1), top_mat, "step", "riser",
              skip=("bottom", "back"))
    return True


def rug(b: SceneBuilder, rng, mat) -> bool:
    """A rug a few mm above the floor: a separate plane just above another one."""
    w, d = rng.uniform(1.2, 2.2), rng.uniform(0.8, 1.6)
    nx, ny = b.grid.inside.shape
    for _ in range(30):
        x = b.grid.x0 + rng.uniform(0, nx * GRID)
        y = b.grid.y0 + rng.uniform(0, ny * GRID)
        f = Frame2D.at(x, y, float(rng.choice([0.0, np.pi / 2])))
        poly = f.footprint(-w / 2, w / 2, -d / 2, d / 2)
        if np.all(b.grid.inside[b.grid.cells(poly)]) and b.grid.cells(poly, 0.3).sum() and \
                np.all(b.grid.inside[b.grid.cells(poly, 0.3)]):
            t = rng.uniform(0.005, 0.012)
            b.rect(f.to_world(np.array([-w / 2, -d / 2, t])), f.vec(np.array([w, 0, 0])),
                   f.vec(np.array([0, d, 0])), b.new_plane("rug"), mat)
            return True
    return False


def floor_lamp(b: SceneBuilder, rng) -> bool:
    f = _free_standing(b, rng, 0.35, 0.35, margin=0.2)
    if f is None:
        return False
    p = f.to_world(np.array([0.0, 0.0, 0.0]))
    h = rng.uniform(1.4, 1.7)
    b.prim("cylinder", p, np.diag([0.15, 0.15, 0.03]), "metal", "lamp_base", caps=(False, True))
    b.prim("cylinder", p, np.diag([0.015, 0.015, h]), "metal", "lamp_pole")
    _shade(b, rng, p + [0, 0, h - 0.1], 0.25)
    return True


def table_lamp(b: SceneBuilder, rng, p: np.ndarray) -> None:
    b.prim("cylinder", p, np.diag([0.07, 0.07, 0.02]), "metal", "lamp_base", caps=(False, True))
    b.prim("cylinder", p, np.diag([0.01, 0.01, 0.3]), "metal", "lamp_pole")
    _shade(b, rng, p + [0, 0, 0.22], 0.18)


def _shade(b: SceneBuilder, rng, base: np.ndarray, h: float) -> None:
    mat = b.material(f"shade{rng.integers(3)}",
                     {"type": "fabric", "color": tuple(rng.uniform(0.6, 0.95, 3)),
                      "weave": 48, "tile": 0.3, "seed": int(rng.integers(1 << 30))},
                     roughness=0.9)
    r = rng.uniform(0.1, 0.16)
    b.prim("cone", base, np.diag([1.0, 1.0, h]), mat, "lamp_shade", r0=r * 1.3, r1=r * 0.8)
    b.light("point", base + [0, 0, h * 0.45], rng.uniform(15, 40), color=(1.0, 0.85, 0.65),
            radius=0.04)


def plant(b: SceneBuilder, rng, pot_mat, leaf_mat) -> bool:
    f = _free_standing(b, rng, 0.4, 0.4, margin=0.2)
    if f is None:
        f = _against_wall(b, rng, 0.45, 0.45, 1.2, gap=0.05)
        if f is None:
            return False
        f = Frame2D(f.to_world(np.array([0.0, -0.22, 0.0]))[:2], f.ex, f.ey)
    p = f.to_world(np.array([0.0, 0.0, 0.0]))
    ph, r = rng.uniform(0.25, 0.4), rng.uniform(0.12, 0.18)
    b.prim("cone", p, np.diag([1.0, 1.0, ph]), pot_mat, "pot", r0=r * 0.75, r1=r,
           caps=(False, True))
    for _ in range(int(rng.integers(5, 11))):
        c = p + [rng.uniform(-0.12, 0.12), rng.uniform(-0.12, 0.12), ph + rng.uniform(0.1, 0.6)]
        s = rng.uniform(0.07, 0.16)
        b.prim("ellipsoid", c, np.diag([s, s * rng.uniform(0.7, 1.3), s * rng.uniform(0.6, 1.2)]),
               leaf_mat, "plant")
    return True


def ball(b: SceneBuilder, rng) -> bool:
    r = rng.uniform(0.1, 0.2)
    f = _free_standing(b, rng, 2 * r, 2 * r, margin=0.2)
    if f is None:
        return False
    mat = b.material(f"ball{rng.integers(3)}",
                     {"type": "plain", "color": tuple(rng.uniform(0.1, 0.9, 3)),
                      "seed": int(rng.integers(1 << 30)), "amp": 0.05},
                     roughness=0.4)
    b.prim("ellipsoid", f.to_world(np.array([0.0, 0.0, r])), np.eye(3) * r, mat, "sphere")
    return True


def ceiling_lights(b: SceneBuilder, rng, total_power: float) -> None:
    """Area lights under the ceiling, one per floor box (and sometimes two)."""
    H = b.scene.height
    for x0, y0, x1, y1 in b.scene.floor_boxes:
        k = 1 if (x1 - x0) * (y1 - y0) < 12 or rng.random() < 0.5 else 2
        for i in range(k):
            t = (i + 0.5) / k
            long_x = (x1 - x0) >= (y1 - y0)
            x = x0 + (x1 - x0) * (t if long_x else 0.5) + rng.uniform(-0.3, 0.3)
            y = y0 + (y1 - y0) * (0.5 if long_x else t) + rng.uniform(-0.3, 0.3)
            b.light("area", (x, y, H - 0.02), total_power / k,
                    color=tuple(rng.uniform([0.95, 0.9, 0.8], 1.0)),
                    direction=np.array([0.0, 0.0, -1.0]), size=float(rng.uniform(0.3, 0.8)))
