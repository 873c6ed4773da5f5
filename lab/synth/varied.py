"""The ``varied`` preset: rooms drawn from wider ranges than the five tuned recipes, so that a
choice made on ``val`` can be checked on rooms it was not made on (splits ``val2`` / ``test2``).

What varies beyond the recipes: wall finish (paint, plaster, wallpaper stripes, tiles) and
floor (wood, tiles, carpet, with or without a rug); clutter density (how many items the room
asks for); proud planes at offsets from 3 mm to 3 cm (posters, whiteboards, screens, frames, a
proud door); two touching cabinets of one height; light (window daylight from dim to strong,
ceiling lamps, floor lamps); and the camera path (:func:`camera_style`: walk-throughs at standing
height, low close-ups pitched down, fast turns). Old presets draw nothing new, so their scenes and
cached splits stay as they were.
"""

from __future__ import annotations

import numpy as np

from . import builders as B

CAMERA_STYLES = ("walk", "closeup", "turns")


def camera_style(rng: np.random.Generator) -> dict:
    """Keyword arguments of :func:`lab.synth.camera.camera_path` for one drawn path style."""
    style = CAMERA_STYLES[int(rng.integers(len(CAMERA_STYLES)))]
    if style == "closeup":
        return {"clearance": 0.4, "height": (1.1, 1.3), "pitch": (-38.0, -22.0), "sway": 20.0}
    if style == "turns":
        return {"height": (1.3, 1.7), "pitch": (-18.0, -6.0), "sway": 60.0}
    return {"height": (1.4, 1.75), "pitch": (-16.0, -8.0), "sway": 25.0}


def wall_material(b: B.SceneBuilder, rng: np.random.Generator, color, seed: int) -> str:
    """Paint, plaster, striped wallpaper or tiles, as material ``varied_wall``."""
    name, kind = "varied_wall", int(rng.integers(4))
    if kind == 0:
        return b.material(name, {"type": "plain", "color": color, "tile": 2.0, "seed": seed},
                          roughness=0.9)
    if kind == 1:
        return b.material(name, {"type": "plaster", "color": color,
                                   "amp": rng.uniform(0.05, 0.15), "tile": 1.5, "seed": seed},
                          roughness=0.9)
    if kind == 2:
        c2 = tuple(np.clip(np.asarray(color) * rng.uniform(0.7, 0.92), 0, 1))
        return b.material(name, {"type": "wallpaper", "color": color, "color2": c2,
                                   "stripes": int(rng.integers(6, 20)), "tile": 1.0,
                                   "seed": seed}, roughness=0.8)
    return b.material(name, {"type": "tiles", "color": color,
                             "count": int(rng.integers(4, 10)), "tile": 1.0, "seed": seed},
                      roughness=0.3)


def cabinet_row(b: B.SceneBuilder, rng: np.random.Generator, body_mats, face_mat) -> bool:
    """Two touching cabinets of one height against a wall, each its own top plane; their bodies
    may differ in colour (a colour boundary runs between the tops) or not (then nothing does:
    the tops are flush, with no crease; only the front panels' 2 cm gap shows)."""
    w1, w2 = rng.uniform(0.5, 1.0), rng.uniform(0.5, 1.0)
    d, h = rng.uniform(0.4, 0.6), rng.uniform(0.7, 0.95)
    f = B._against_wall(b, rng, w1 + w2, d, h)
    if f is None:
        return False
    mats = (body_mats[0], body_mats[1] if rng.random() < 0.6 else body_mats[0])
    x0 = -(w1 + w2) / 2
    for (a, c), mat in zip(((x0, x0 + w1), (x0 + w1, x0 + w1 + w2)), mats):
        b.box(f, (a, -d, 0), (c, 0, h), mat, "cabinet", "cabinet_side", skip=("bottom", "back"))
        b.rect(f.to_world(np.array([a + 0.01, -d - 0.004, 0.06])),
               f.vec(np.array([c - a - 0.02, 0, 0])), np.array([0, 0, h - 0.08]),
               b.new_plane("cabinet_face"), face_mat)
    return True


def _proud_items(b, rng, m, density: float) -> None:
    for i in range(int(rng.integers(1, 4) * density + 0.5)):
        mat = b.material(f"poster{i}", {"type": "poster", "seed": int(rng.integers(1 << 30))},
                         roughness=0.6)
        B.wall_item(b, rng, "poster", mat, rng.uniform(0.3, 1.0), rng.uniform(0.4, 1.1),
                    rng.uniform(0.9, 1.5), rng.uniform(0.003, 0.03))
    if rng.random() < 0.5:
        B.wall_item(b, rng, "whiteboard", m["whiteboard"], rng.uniform(1.0, 2.0),
                    rng.uniform(0.8, 1.2), rng.uniform(0.85, 1.1), rng.uniform(0.005, 0.03))
    if rng.random() < 0.5:
        B.wall_item(b, rng, "tv", m["screen"], rng.uniform(0.8, 1.4), rng.uniform(0.5, 0.8),
                    rng.uniform(0.9, 1.2), rng.uniform(0.005, 0.05))
    for i in range(int(rng.integers(0, 3) * density + 0.5)):
        mat = b.material(f"picture{i}", {"type": "poster", "seed": int(rng.integers(1 << 30))},
                         roughness=0.4)
        B.picture_frame(b, rng, mat, m["wood"] if rng.random() < 0.5 else m["metal"])


def _furniture(b, rng, m, density: float) -> None:
    pool = [
        lambda: B.sofa(b, rng, m["fabric"], m["cushion"]),
        lambda: B.bed(b, rng, m["wood"], m["sheet"], m["cushion"]),
        lambda: B.desk(b, rng, m["wood"], m["white_wood"], m["screen"]),
        lambda: B.shelf(b, rng, m["wood"], m["books"]),
        lambda: B.cabinet(b, rng, m["white_wood"], m["wood"]),
        lambda: B.table_pair(b, rng, m["white_wood"], m["metal"]),
        lambda: B.single_table(b, rng, m["wood"], m["metal"], low=rng.random() < 0.4),
        lambda: B.platform(b, rng, m["wood"], m["white_wood"]),
    ]
    n = int(np.clip(round(rng.uniform(2, 5) * density), 1, len(pool)))
    for k in rng.choice(len(pool), n, replace=False):
        pool[int(k)]()
    cabinet_row(b, rng, (m["white_wood"], m["wood"]), m["white_wood"])
    small = [lambda: B.chair(b, rng, m["fabric"], m["metal"]),
             lambda: B.boxes(b, rng, [m["cardboard"], m["white_wood"]]),
             lambda: B.plant(b, rng, m["pot"], m["leaves"]),
             lambda: B.ball(b, rng), lambda: B.floor_lamp(b, rng)]
    for _ in range(int(rng.integers(2, 6) * density + 0.5)):
        small[int(rng.integers(len(small)))]()


def varied(b: B.SceneBuilder, rng: np.random.Generator, m: dict) -> None:
    """The ``varied`` recipe (module doc); ``m`` is the palette, its wall material redrawn."""
    wc = tuple(rng.uniform([0.55, 0.5, 0.45], [0.95, 0.95, 0.95]))
    m["wall"] = wall_material(b, rng, wc, int(rng.integers(1 << 30)))
    density = float(rng.uniform(0.5, 1.6))
    B.room_shell(b, rng, m["wall"], m["floor"], m["ceiling"])
    if rng.random() < 0.3:  # a proud door panel (the recipes mostly recess theirs)
        w = B.wall_item(b, rng, "door", m["door"], rng.uniform(0.8, 0.95), 2.0, 0.0,
                        rng.uniform(0.01, 0.03))
        if w is None:
            B.door(b, rng, m["door"], m["trim"])
    else:
        B.door(b, rng, m["door"], m["trim"])
    for _ in range(int(rng.integers(0, 4))):
        daylight = float(np.exp(rng.uniform(np.log(20), np.log(400))))  # dim to strong
        B.window(b, rng, m["trim"], m["glass"], daylight)
    if rng.random() < 0.6:
        B.rug(b, rng, m["rug"])
    _furniture(b, rng, m, density)
    _proud_items(b, rng, m, density)
    B.ceiling_lights(b, rng, float(rng.uniform(20, 200)))
