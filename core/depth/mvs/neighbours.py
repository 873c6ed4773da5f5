"""Choosing the source views of each keyframe: view overlap and baseline, all frames at once."""

from __future__ import annotations

import numpy as np

from .params import MVSParams


def frustum_points(Ks: np.ndarray, poses: np.ndarray, size: tuple[int, int],
                   depths: np.ndarray, grid: int = 6) -> np.ndarray:
    """(R, P, 3) world points on a ``grid`` x ``grid`` pixel lattice of each of R cameras
    (``Ks`` (R, 3, 3), ``poses`` (R, 4, 4)) at each of ``depths``."""
    w, h = size
    u, v = np.meshgrid(np.linspace(0.5, w - 0.5, grid), np.linspace(0.5, h - 0.5, grid))
    pix = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], 1)  # (G, 3)
    rays = np.einsum("rij,gj->rgi", np.linalg.inv(Ks), pix)  # (R, G, 3)
    pts = (rays[:, None] * np.asarray(depths, float)[None, :, None, None]).reshape(len(Ks), -1, 3)
    return np.einsum("rij,rpj->rpi", poses[:, :3, :3], pts) + poses[:, None, :3, 3]


def view_overlap(points: np.ndarray, Ks: np.ndarray, poses: np.ndarray,
                 size: tuple[int, int]) -> np.ndarray:
    """(R, F) fraction of each reference's ``points`` (R, P, 3) that frame f sees in its image."""
    w, h = size
    world_to_cam = np.linalg.inv(poses)  # (F, 4, 4)
    cam = (np.einsum("fij,rpj->rfpi", world_to_cam[:, :3, :3], points)
           + world_to_cam[None, :, None, :3, 3])
    z = cam[..., 2]
    pix = np.einsum("fij,rfpj->rfpi", Ks, cam)
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = pix[..., 0] / z, pix[..., 1] / z
    inside = (z > 1e-3) & (u >= 0) & (u <= w) & (v >= 0) & (v <= h)
    return inside.mean(axis=2)


def select_sources(refs: np.ndarray, Ks: np.ndarray, poses: np.ndarray, size: tuple[int, int],
                   params: MVSParams, candidates: np.ndarray | None = None) -> list[np.ndarray]:
    """For each reference frame index in ``refs``, the indices of up to ``params.n_sources``
    frames among ``candidates`` (default: all) that see most of its frustum with a useful baseline.

    score = overlap * min(baseline / target, target / baseline) * exp(-angle^2 / 2 angle_scale^2)
    (best at the target baseline, falling off for shorter and longer ones and for turned views);
    frames under ``min_baseline`` or ``min_overlap`` are never chosen. Returns one index array per
    reference, best first (possibly empty).
    """
    refs = np.asarray(refs, int)
    cand = np.arange(len(poses)) if candidates is None else np.asarray(candidates, int)
    mid = np.sqrt(params.min_depth * params.max_depth)
    depths = np.clip([0.5 * mid, mid, 2 * mid], params.min_depth, params.max_depth)
    pts = frustum_points(Ks[refs], poses[refs], size, depths)
    overlap = view_overlap(pts, Ks[cand], poses[cand], size)  # (R, C)
    baseline = np.linalg.norm(poses[refs][:, None, :3, 3] - poses[cand][None, :, :3, 3], axis=-1)
    # Viewing-direction change: wide angles change the appearance more than NCC tolerates.
    cos = np.einsum("ri,ci->rc", poses[refs][:, :3, 2], poses[cand][:, :3, 2])
    angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    t = params.target_baseline
    with np.errstate(divide="ignore"):
        score = (overlap * np.minimum(baseline / t, t / baseline)
                 * np.exp(-0.5 * (angle / params.angle_scale_deg) ** 2))
    score[(baseline < params.min_baseline) | (overlap < params.min_overlap)] = 0
    score[refs[:, None] == cand[None, :]] = 0
    order = np.argsort(-score, axis=1, kind="stable")[:, :params.n_sources]
    best = np.take_along_axis(score, order, axis=1)
    return [cand[o[s > 0]] for o, s in zip(order, best)]
