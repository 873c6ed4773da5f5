"""Planes by colour (core/planes/appearance.py): a floor ray-cast into real depth and colour
images from six cameras, with a blue rug lying in its plane, faint wood stripes and a thin dark
shadow line. The rug must become a plane of its own, the stripes and the line must not; touching
parts of the floor of one colour are joined, the rug is not joined back; a vertex hidden behind a
box takes no colour from the view that cannot see it.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from core.fusion.meshing import mesh_edges
from core.planes.appearance import (
    ColorJoinParams,
    ColorParams,
    ColorSplitParams,
    join_by_color,
    vertex_colors,
)
from core.planes.grouping import GroupingParams, group_planes
from tests.box_room import look_at
from tests.meshes import grid

SIZE = (160, 120)
K = np.array([[110.0, 0, 79.5], [0, 110.0, 59.5], [0, 0, 1]])
EYES = [(x, y, 1.8) for x in (0.5, 2.0, 3.5) for y in (-0.6, 3.6)]
RUG = (1.0, 2.0, 1.0, 1.8)  # x0, x1, y0, y1 on the floor z = 0
FLOOR = (0.0, 4.0, 0.0, 3.0)


@dataclass
class Views:
    depths: np.ndarray
    Ks: np.ndarray
    poses: np.ndarray


def floor_color(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Wood-coloured floor, stripes 5 cm wide 12% darker, a 4 cm dark line at y = 2.5 (a shadow:
    lightness only), and the blue rug."""
    rgb = np.broadcast_to(np.array([0.62, 0.46, 0.30]), x.shape + (3,)).copy()
    rgb[(np.floor(x / 0.05) % 2) == 1] *= 0.88
    rgb[np.abs(y - 2.5) < 0.02] *= 0.6
    rug = (x > RUG[0]) & (x < RUG[1]) & (y > RUG[2]) & (y < RUG[3])
    rgb[rug] = (0.20, 0.30, 0.70)
    return rgb


def render(box=None):
    """Depth (z) and uint8 colour of the floor (and an optional box (lo, hi)) per camera."""
    u, v = np.meshgrid(np.arange(SIZE[0]), np.arange(SIZE[1]))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, float)], -1)
    depths, images, poses = [], [], []
    for eye in EYES:
        pose = look_at(eye, (2.0, 1.5, 0.0))
        d = rays @ pose[:3, :3].T
        o = pose[:3, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(d[..., 2] < 0, -o[2] / d[..., 2], np.inf)
        hit = o + t[..., None] * d
        inside = ((hit[..., 0] >= FLOOR[0]) & (hit[..., 0] <= FLOOR[1])
                  & (hit[..., 1] >= FLOOR[2]) & (hit[..., 1] <= FLOOR[3]))
        t = np.where(inside, t, np.inf)
        rgb = floor_color(hit[..., 0], hit[..., 1])
        if box is not None:
            lo, hi = (np.asarray(b, float) for b in box)
            with np.errstate(divide="ignore", invalid="ignore"):
                t1, t2 = (lo - o) / d, (hi - o) / d
            tmin = np.nanmax(np.minimum(t1, t2), axis=-1)
            tmax = np.nanmin(np.maximum(t1, t2), axis=-1)
            tb = np.where((tmax >= tmin) & (tmin > 0), tmin, np.inf)
            front = tb < t
            t = np.where(front, tb, t)
            rgb[front] = (0.9, 0.1, 0.1)
        depths.append(np.where(np.isfinite(t), t, 0.0).astype(np.float32))
        images.append(np.round(np.clip(rgb, 0, 1) * 255).astype(np.uint8))
        poses.append(pose)
    return Views(np.stack(depths), np.repeat(K[None], len(EYES), 0), np.stack(poses)), images


def floor_mesh(spacing: float = 0.04):
    nu = int(round((FLOOR[1] - FLOOR[0]) / spacing)) + 1
    nv = int(round((FLOOR[3] - FLOOR[2]) / spacing)) + 1
    v, f = grid((FLOOR[0], FLOOR[2], 0.0), (FLOOR[1] - FLOOR[0], 0, 0),
                (0, FLOOR[3] - FLOOR[2], 0), nu, nv)
    return v, f, np.tile([0.0, 0.0, 1.0], (len(v), 1))


def in_rug(pts: np.ndarray) -> np.ndarray:
    return ((pts[:, 0] > RUG[0]) & (pts[:, 0] < RUG[1]) & (pts[:, 1] > RUG[2])
            & (pts[:, 1] < RUG[3]))


def lab_of(rgb) -> np.ndarray:
    return cv2.cvtColor(np.asarray(rgb, np.float32).reshape(1, -1, 3), cv2.COLOR_RGB2LAB)[0]


def test_vertex_colors_are_the_pixels_that_see_the_vertex():
    views, images = render(box=((1.7, 1.2, 0.0), (2.3, 1.8, 0.5)))
    pts, _, _ = floor_mesh()
    lab, count = vertex_colors(pts, views, images)
    # under the box, farther than the depth tolerance from its sides: no view sees them (no red)
    under = ((pts[:, 0] > 1.82) & (pts[:, 0] < 2.18) & (pts[:, 1] > 1.32) & (pts[:, 1] < 1.68))
    assert under.sum() > 20 and (count[under] == 0).all()
    open_floor = (pts[:, 1] > 2.7) & ~((np.floor(pts[:, 0] / 0.05) % 2) == 1)
    open_floor &= np.abs(pts[:, 0] % 0.05 - 0.025) < 0.012  # well inside a light stripe
    assert open_floor.sum() > 50 and (count[open_floor] >= 1).all()
    expect = lab_of(floor_color(pts[open_floor, 0], pts[open_floor, 1]))
    assert np.median(np.linalg.norm(lab[open_floor] - expect, axis=1)) < 3.0


def test_the_rug_gets_its_own_plane_and_the_stripes_and_shadow_do_not():
    views, images = render()
    pts, faces, nrm = floor_mesh()
    edges = mesh_edges(faces)
    colors = vertex_colors(pts, views, images)
    params = GroupingParams(min_plane_vertices=50)
    plain = group_planes(pts, nrm, edges, params=params)
    assert len(np.unique(plain[plain >= 0])) == 1  # one plane: the rug lies in the floor
    labels = group_planes(pts, nrm, edges, params=params, colors=colors,
                          color_split=ColorParams(ColorSplitParams(), ColorJoinParams()))
    assert len(np.unique(labels[labels >= 0])) == 2
    rug = in_rug(pts)
    rug_label = np.bincount(labels[rug][labels[rug] >= 0]).argmax()
    mine = labels == rug_label
    iou = (mine & rug).sum() / (mine | rug).sum()
    assert iou > 0.8
    assert (labels[~rug & ~mine] >= 0).mean() > 0.99  # the rest of the floor stays one plane


def test_touching_floor_parts_of_one_colour_are_joined_the_rug_is_not():
    views, images = render()
    pts, faces, nrm = floor_mesh()
    edges = mesh_edges(faces)
    lab, count = vertex_colors(pts, views, images)
    part = np.where(pts[:, 0] < 2.5, 0, 1)
    part[in_rug(pts)] = 2
    out = join_by_color(part, pts, nrm, edges, lab, count)
    assert out[0] == out[-1] and len(np.unique(out)) == 2  # the halves, the rug apart
    assert len(np.unique(out[in_rug(pts)])) == 1 and out[in_rug(pts)][0] != out[0]
    # a band left unlabelled between the halves: joined through it, not without it
    band = part.copy()
    band[np.abs(pts[:, 0] - 2.48) < 0.01] = -1  # one column of vertices
    assert len(np.unique(join_by_color(band, pts, nrm, edges, lab, count)[band >= 0])) == 2
    alone = join_by_color(band, pts, nrm, edges, lab, count,
                          ColorJoinParams(via_unlabelled=False))
    assert len(np.unique(alone[band >= 0])) == 3
    # a step of 10 cm is not coplanar: the halves stay apart
    step = pts.copy()
    step[part == 1, 2] += 0.10
    assert len(np.unique(join_by_color(part, step, nrm, edges, lab, count))) == 3


def test_floor_parts_behind_a_bed_rejoin_by_colour_whatever_their_embeddings():
    """The occlusion join's scene (a bed across the room hides a band of floor): its two parts
    join by colour although their embeddings are far apart (the occlusion join alone keeps them
    apart then); a part of another colour does not."""
    from core.planes.appearance import rejoin_occluded_by_color
    from core.planes.occlusion import JoinParams, join_occluded_parts
    from tests.core.test_occlusion_join import BED, FLOOR_PARTS, parts_mesh
    from tests.core.test_occlusion_join import EYES as BED_EYES
    from tests.core.test_occlusion_join import render as render_depth

    views = render_depth([BED], BED_EYES)
    pts, _, nrm, part = parts_mesh(FLOOR_PARTS)
    emb = np.where(part[:, None] == 0, 0.0, 1.0) * np.ones((1, 3))
    assert len(np.unique(join_occluded_parts(part, pts, nrm, views, emb))) == 2
    count = np.full(len(pts), 3)
    same = np.tile(lab_of([0.62, 0.46, 0.30]), (len(pts), 1))
    out = rejoin_occluded_by_color(part, pts, nrm, views, same, count, JoinParams(),
                                   ColorJoinParams())
    assert len(np.unique(out)) == 1
    other = same.copy()
    other[part == 1] = lab_of([0.20, 0.30, 0.70])
    out = rejoin_occluded_by_color(part, pts, nrm, views, other, count, JoinParams(),
                                   ColorJoinParams())
    assert len(np.unique(out)) == 2


def test_a_small_floor_piece_cut_off_by_a_bed_rejoins_before_small_planes_are_dropped():
    """A floor piece of under 100 vertices behind a bed, its embeddings 0.6 from the floor's
    (one RANSAC plane at the pipeline's r_e 0.7, beyond the occlusion join's 0.5): grouping
    joins it to the floor by its colour instead of dropping it as a small plane; of another
    colour it is dropped."""
    from core.planes.occlusion import JoinParams
    from tests.core.test_occlusion_join import BED, parts_mesh
    from tests.core.test_occlusion_join import EYES as BED_EYES
    from tests.core.test_occlusion_join import render as render_depth

    views = render_depth([BED], BED_EYES)
    pts, faces, nrm, part = parts_mesh([(0.0, 1.55, 0.0, 3.0, 0.0), (2.45, 2.8, 1.0, 1.4, 0.0)])
    assert 20 < (part == 1).sum() < 100
    edges = mesh_edges(faces)
    emb = np.where(part[:, None] == 0, 0.0, 0.6 / np.sqrt(3)) * np.ones((1, 3))
    count = np.full(len(pts), 3)
    same = np.tile(lab_of([0.62, 0.46, 0.30]), (len(pts), 1))
    color = ColorParams(ColorSplitParams(), ColorJoinParams())

    def group(colors):
        return group_planes(pts, nrm, edges, "embedding", embeddings=emb,
                            params=params, views=views, join=JoinParams(), colors=colors,
                            color_split=color)

    params = GroupingParams(seed=0, embedding_radius=0.7)
    plain = group_planes(pts, nrm, edges, "embedding", embeddings=emb, params=params, views=views,
                         join=JoinParams())
    assert (plain[part == 0] >= 0).all() and (plain[part == 1] < 0).all()
    joined = group((same, count))
    assert len(np.unique(joined)) == 1 and joined[0] >= 0
    other = same.copy()
    other[part == 1] = lab_of([0.20, 0.30, 0.70])
    apart = group((other, count))
    assert (apart[part == 0] == apart[0]).all() and (apart[part == 1] < 0).all()


def test_touching_tops_of_one_height_split_where_their_colours_differ():
    """Two cabinet tops of one height side by side in one mesh (no crease between them): of two
    colours (white paint, wood) they become two planes, whatever their widths (half each
    included); of one colour they stay one plane (nothing in the images sets them apart)."""
    rng = np.random.default_rng(0)
    paint, wood = lab_of([0.85, 0.84, 0.80]), lab_of([0.60, 0.40, 0.25])
    for w1, w2, colours in ((0.8, 0.6, (paint, wood)), (0.7, 0.7, (paint, wood)),
                            (0.55, 0.9, (wood, paint)), (0.7, 0.7, (wood, wood))):
        nu, nv = int(round((w1 + w2) / 0.04)) + 1, 14
        pts, faces = grid((0.0, 0.0, 0.8), (w1 + w2, 0, 0), (0, 0.52, 0), nu, nv)
        nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
        left = pts[:, 0] < w1 - 1e-9
        lab = np.where(left[:, None], colours[0], colours[1]) + rng.normal(0, 1.5, (len(pts), 3))
        labels = group_planes(pts, nrm, mesh_edges(faces),
                              params=GroupingParams(min_plane_vertices=50),
                              colors=(lab.astype(np.float32), np.full(len(pts), 3)),
                              color_split=ColorParams(ColorSplitParams(), ColorJoinParams()))
        assert (labels >= 0).all()
        if colours[0] is colours[1]:
            assert len(np.unique(labels)) == 1
            continue
        assert len(np.unique(labels)) == 2
        for side in (left, ~left):
            mine = labels == np.bincount(labels[side]).argmax()
            assert (mine & side).sum() / (mine | side).sum() > 0.9


def test_a_rug_of_another_hue_close_to_its_floors_colour_splits_off():
    """A rug whose colour is 11 from its floor's (under delta 18: the same lightness, another
    hue) while the floor's chroma varies by under 1: the chroma test sets it apart; lightness
    stripes (12 darker) stay in the floor."""
    from core.planes.appearance import split_by_color

    pts, faces, _ = floor_mesh()
    edges = mesh_edges(faces)
    rng = np.random.default_rng(0)
    lab = np.tile(np.array([50.0, 0.0, 10.0]), (len(pts), 1))
    lab[(np.floor(pts[:, 0] / 0.05) % 2) == 1, 0] -= 12.0
    rug = in_rug(pts)
    lab[rug] = (50.0, 8.0, 2.0)
    lab += rng.normal(0, 0.4, lab.shape)
    labels = np.zeros(len(pts), np.int64)
    views = np.full(len(pts), 3)
    off = split_by_color(labels, pts, edges, lab, views, ColorSplitParams(chroma_spread=0.0))
    on = split_by_color(labels, pts, edges, lab, views, ColorSplitParams())
    assert off.max() == 0  # under delta: one plane without the chroma test
    assert on.max() == 1
    assert (on[rug] == 1).mean() > 0.75 and (on[~rug] == 0).mean() > 0.99  # less its border ring
