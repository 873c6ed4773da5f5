"""Room recipes: ``simple``, ``living``, ``office``, ``bedroom``, ``lshape``, ``default`` (a
random one of those, by seed) and ``varied`` (wider ranges of everything, lab/synth/varied.py).

Each recipe draws the room (size, shape, height), a palette of materials, and asks the builders
for items in an order that places the big furniture first; items that do not fit are skipped.
"""

from __future__ import annotations

import numpy as np

from . import builders as B
from .scene import Scene

PRESETS = ("simple", "living", "office", "bedroom", "lshape", "default", "varied")


def _seed(rng) -> int:
    return int(rng.integers(1 << 30))


def _palette(b: B.SceneBuilder, rng) -> dict[str, str]:
    """Materials for one room; returns role -> material name."""
    m = {}
    wall_colors = [(0.92, 0.9, 0.85), (0.85, 0.86, 0.88), (0.88, 0.82, 0.72), (0.75, 0.83, 0.86),
                   (0.8, 0.86, 0.76), (0.93, 0.93, 0.93)]
    wc = wall_colors[rng.integers(len(wall_colors))]
    kind = rng.random()
    if kind < 0.65:
        m["wall"] = b.material("wall",
                               {"type": "plaster", "color": wc, "amp": rng.uniform(0.05, 0.12),
                                "tile": 1.5, "seed": _seed(rng)}, roughness=0.9)
    elif kind < 0.9:  # a plain painted wall, as many real ones are
        m["wall"] = b.material("wall",
                               {"type": "plain", "color": wc, "tile": 2.0, "seed": _seed(rng)},
                               roughness=0.9)
    else:
        m["wall"] = b.material("wall", {"type": "tiles", "color": wc, "count": 8, "tile": 1.0,
                                        "seed": _seed(rng)}, roughness=0.3)
    m["ceiling"] = b.material("ceiling",
                              {"type": "plaster", "color": (0.95, 0.95, 0.94), "amp": 0.04,
                               "tile": 2.0, "seed": _seed(rng)}, roughness=0.95)
    floor = rng.integers(3)
    if floor == 0:
        c = rng.uniform([0.45, 0.3, 0.18], [0.75, 0.55, 0.35])
        m["floor"] = b.material("floor",
                                {"type": "wood", "color": tuple(c), "color2": tuple(c * 0.82),
                                 "rings": int(rng.integers(6, 14)), "tile": 1.2,
                                 "seed": _seed(rng)},
                                roughness=0.5)
    elif floor == 1:
        c = rng.uniform(0.55, 0.9, 3)
        m["floor"] = b.material("floor",
                                {"type": "tiles", "color": tuple(c), "count": 4, "tile": 1.2,
                                 "seed": _seed(rng)}, roughness=0.35)
    else:
        m["floor"] = b.material("floor",
                                {"type": "carpet", "color": tuple(rng.uniform(0.25, 0.6, 3)),
                                 "tile": 1.0, "seed": _seed(rng)}, roughness=1.0)
    wood = rng.uniform([0.35, 0.2, 0.1], [0.8, 0.6, 0.4])
    m["wood"] = b.material("wood",
                           {"type": "wood", "color": tuple(wood), "color2": tuple(wood * 0.82),
                            "rings": 12, "tile": 0.8, "seed": _seed(rng)}, roughness=0.55)
    m["white_wood"] = b.material("white_wood",
                                 {"type": "plain", "color": tuple(rng.uniform(0.75, 0.95, 3)),
                                  "amp": 0.03, "tile": 1.0, "seed": _seed(rng)}, roughness=0.6)
    m["door"] = b.material("door",
                           {"type": "wood",
                            "color": tuple(rng.uniform([0.5, 0.35, 0.2], [0.9, 0.8, 0.7])),
                            "rings": 18, "tile": 1.0, "seed": _seed(rng)}, roughness=0.6)
    m["trim"] = b.material("trim",
                           {"type": "plain", "color": (0.9, 0.9, 0.88), "tile": 1.0,
                            "seed": _seed(rng)},
                           roughness=0.5)
    m["glass"] = b.material("glass", {"type": "window", "seed": _seed(rng)},
                            emission=rng.uniform(0.8, 1.5),
                            ir_dropout=0.3)
    m["metal"] = b.material("metal",
                            {"type": "metal", "color": (0.6, 0.6, 0.62), "seed": _seed(rng)},
                            roughness=0.3)
    fc = rng.uniform(0.15, 0.75, 3)
    m["fabric"] = b.material("fabric",
                             {"type": "fabric", "color": tuple(fc), "weave": 40, "tile": 0.4,
                              "seed": _seed(rng)}, roughness=1.0)
    m["cushion"] = b.material("cushion",
                              {"type": "fabric", "color": tuple(rng.uniform(0.2, 0.9, 3)),
                               "weave": 24, "tile": 0.3, "seed": _seed(rng)}, roughness=1.0)
    m["sheet"] = b.material("sheet", {"type": "fabric", "color": tuple(rng.uniform(0.6, 0.95, 3)),
                                      "weave": 64, "tile": 0.5, "seed": _seed(rng)}, roughness=1.0)
    m["screen"] = b.material("screen", {"type": "screen", "seed": _seed(rng)}, roughness=0.15,
                             ir_dropout=0.5)
    m["whiteboard"] = b.material("whiteboard", {"type": "whiteboard", "seed": _seed(rng)},
                                 roughness=0.25)
    m["rug"] = b.material("rug",
                          {"type": "carpet", "color": tuple(rng.uniform(0.2, 0.7, 3)), "tile": 0.8,
                           "seed": _seed(rng)}, roughness=1.0)
    m["cardboard"] = b.material("cardboard",
                                {"type": "plaster", "color": (0.62, 0.47, 0.3), "amp": 0.1,
                                 "tile": 0.5, "seed": _seed(rng)}, roughness=0.9)
    m["pot"] = b.material("pot",
                          {"type": "plain",
                           "color": tuple(rng.uniform([0.5, 0.25, 0.15], [0.8, 0.5, 0.35])),
                           "amp": 0.05, "tile": 0.5, "seed": _seed(rng)}, roughness=0.7)
    m["leaves"] = b.material("leaves", {"type": "leaves", "color": (0.18, 0.42, 0.12), "tile": 0.3,
                                        "seed": _seed(rng)}, roughness=0.8)
    m["books"] = [b.material(f"book{i}",
                             {"type": "plain", "color": tuple(rng.uniform(0.1, 0.85, 3)),
                              "amp": 0.04, "seed": _seed(rng)}, roughness=0.7) for i in range(5)]
    return m


def _posters(b, rng, m, n):
    for i in range(n):
        mat = b.material(f"poster{i}", {"type": "poster", "seed": _seed(rng)}, roughness=0.6)
        w, h = rng.uniform(0.35, 0.9), rng.uniform(0.45, 1.0)
        B.wall_item(b, rng, "poster", mat, w, h, rng.uniform(1.0, 1.5), rng.uniform(0.003, 0.01))


def _frames(b, rng, m, n):
    for i in range(n):
        mat = b.material(f"picture{i}", {"type": "poster", "seed": _seed(rng)}, roughness=0.4)
        B.picture_frame(b, rng, mat, m["wood"] if rng.random() < 0.5 else m["metal"])


def _room(rng, kind: str) -> tuple[list, float]:
    if kind == "lshape":
        W, D = rng.uniform(5.0, 7.0), rng.uniform(4.5, 6.0)
        d1 = rng.uniform(2.4, max(2.4, D - 2.2))
        w2 = rng.uniform(2.4, W - 2.2)
        boxes = [(0.0, 0.0, W, d1), (0.0, d1, w2, D)]
    elif kind == "small":
        boxes = [(0.0, 0.0, rng.uniform(3.4, 4.0), rng.uniform(3.0, 3.6))]
    else:
        boxes = [(0.0, 0.0, rng.uniform(3.8, 6.0), rng.uniform(3.4, 5.0))]
    return boxes, float(rng.uniform(2.4, 3.2))


def _shell(b, rng, m, doors=1, windows=(1, 2)) -> None:
    B.room_shell(b, rng, m["wall"], m["floor"], m["ceiling"])
    for _ in range(doors):
        B.door(b, rng, m["door"], m["trim"])
    for _ in range(int(rng.integers(windows[0], windows[1] + 1))):
        B.window(b, rng, m["trim"], m["glass"], rng.uniform(40, 200))


def _simple(b, rng, m):
    _shell(b, rng, m, windows=(1, 1))
    B.single_table(b, rng, m["wood"], m["metal"])
    _posters(b, rng, m, 2)
    _frames(b, rng, m, 1)
    B.cabinet(b, rng, m["white_wood"], m["white_wood"])
    B.ball(b, rng)
    B.ceiling_lights(b, rng, rng.uniform(60, 120))


def _living(b, rng, m):
    _shell(b, rng, m)
    if rng.random() < 0.7:
        B.rug(b, rng, m["rug"])
    B.sofa(b, rng, m["fabric"], m["cushion"])
    B.wall_item(b, rng, "tv", m["screen"], rng.uniform(0.9, 1.4), rng.uniform(0.55, 0.8),
                rng.uniform(0.9, 1.2),
                rng.uniform(0.006, 0.01))
    B.cabinet(b, rng, m["wood"], m["white_wood"])
    B.shelf(b, rng, m["wood"], m["books"])
    B.single_table(b, rng, m["wood"], m["metal"], low=True)
    for _ in range(int(rng.integers(1, 3))):
        B.plant(b, rng, m["pot"], m["leaves"])
    B.floor_lamp(b, rng)
    _frames(b, rng, m, int(rng.integers(1, 4)))
    _posters(b, rng, m, int(rng.integers(1, 3)))
    B.ball(b, rng)
    if rng.random() < 0.5:
        B.chair(b, rng, m["fabric"], m["metal"])
    B.ceiling_lights(b, rng, rng.uniform(60, 160))


def _office(b, rng, m):
    _shell(b, rng, m)
    B.wall_item(b, rng, "whiteboard", m["whiteboard"], rng.uniform(1.2, 2.0), rng.uniform(0.9, 1.2),
                rng.uniform(0.9, 1.1), rng.uniform(0.008, 0.012))
    B.table_pair(b, rng, m["white_wood"], m["metal"])
    for _ in range(int(rng.integers(1, 3))):
        B.desk(b, rng, m["wood"], m["white_wood"], m["screen"])
    B.shelf(b, rng, m["white_wood"], m["books"])
    B.cabinet(b, rng, m["white_wood"], m["wood"])
    B.boxes(b, rng, [m["cardboard"], m["white_wood"]])
    for _ in range(int(rng.integers(2, 4))):
        B.chair(b, rng, m["fabric"], m["metal"])
    B.plant(b, rng, m["pot"], m["leaves"])
    _posters(b, rng, m, int(rng.integers(1, 3)))
    B.ceiling_lights(b, rng, rng.uniform(80, 180))


def _bedroom(b, rng, m):
    _shell(b, rng, m)
    if rng.random() < 0.6:
        B.rug(b, rng, m["rug"])
    B.bed(b, rng, m["wood"], m["sheet"], m["cushion"])
    for _ in range(int(rng.integers(1, 3))):
        B.cabinet(b, rng, m["white_wood"], m["wood"])
    B.shelf(b, rng, m["wood"], m["books"])
    B.desk(b, rng, m["white_wood"], m["white_wood"], m["screen"])
    B.chair(b, rng, m["fabric"], m["metal"])
    B.boxes(b, rng, [m["cardboard"]])
    B.plant(b, rng, m["pot"], m["leaves"])
    _frames(b, rng, m, int(rng.integers(1, 3)))
    _posters(b, rng, m, int(rng.integers(1, 3)))
    B.ball(b, rng)
    B.ceiling_lights(b, rng, rng.uniform(50, 120))


def _lshape(b, rng, m):
    _shell(b, rng, m, windows=(1, 3))
    B.platform(b, rng, m["wood"], m["white_wood"])
    B.table_pair(b, rng, m["wood"], m["metal"])
    B.sofa(b, rng, m["fabric"], m["cushion"])
    B.shelf(b, rng, m["wood"], m["books"])
    B.cabinet(b, rng, m["white_wood"], m["wood"])
    B.wall_item(b, rng, "tv", m["screen"], rng.uniform(0.9, 1.3), rng.uniform(0.55, 0.75),
                rng.uniform(0.9, 1.2),
                rng.uniform(0.006, 0.01))
    B.wall_item(b, rng, "whiteboard", m["whiteboard"], rng.uniform(1.0, 1.6), rng.uniform(0.8, 1.1),
                rng.uniform(0.9, 1.1), rng.uniform(0.008, 0.012))
    for _ in range(int(rng.integers(1, 3))):
        B.chair(b, rng, m["fabric"], m["metal"])
    B.boxes(b, rng, [m["cardboard"]])
    B.plant(b, rng, m["pot"], m["leaves"])
    B.floor_lamp(b, rng)
    _frames(b, rng, m, int(rng.integers(1, 3)))
    _posters(b, rng, m, int(rng.integers(1, 3)))
    B.ceiling_lights(b, rng, rng.uniform(80, 180))


_RECIPES = {"simple": ("small", _simple), "living": ("rect", _living), "office": ("rect", _office),
            "bedroom": ("rect", _bedroom), "lshape": ("lshape", _lshape)}


def build_scene(preset: str, seed: int, rng: np.random.Generator) -> Scene:
    """The scene for ``preset`` drawn with ``rng``; ``default`` picks a recipe by the rng."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose one of {', '.join(PRESETS)}")
    name = preset
    if preset == "varied":
        return _build_varied(seed, rng)
    if preset == "default":
        name = ["living", "office", "bedroom", "lshape"][int(rng.integers(4))]
    shape, recipe = _RECIPES[name]
    if preset == "default" and shape == "rect" and rng.random() < 0.3:
        shape = "lshape"
    boxes, height = _room(rng, shape)
    b = B.SceneBuilder(boxes, height, preset if preset != "default" else f"default:{name}", seed)
    m = _palette(b, rng)
    recipe(b, rng, m)
    if preset == "default" and name != "lshape" and rng.random() < 0.4:
        B.platform(b, rng, m["wood"], m["white_wood"])
    B.finish_walls(b)
    return b.scene


def _build_varied(seed: int, rng) -> Scene:
    from .varied import varied

    shape = ("small", "rect", "lshape")[int(rng.integers(3))]
    boxes, height = _room(rng, shape)
    b = B.SceneBuilder(boxes, height, "varied", seed)
    m = _palette(b, rng)
    varied(b, rng, m)
    B.finish_walls(b)
    return b.scene
