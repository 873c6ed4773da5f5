"""Parameters of the multi-view stereo (core/depth/mvs), with the paper's sweep as defaults."""

from __future__ import annotations

from dataclasses import dataclass

DEFAULT_DEPTH_RANGE = (0.25, 5.0)  # metres, the paper's (docs/METHOD.md, Depth)


@dataclass
class MVSParams:
    n_bins: int = 64  # inverse-depth hypotheses
    min_depth: float = DEFAULT_DEPTH_RANGE[0]
    max_depth: float = DEFAULT_DEPTH_RANGE[1]
    fine_bins: int = 9  # refinement sweep: per-pixel hypotheses (0: none)
    # Coarse-to-fine: the first sweep on coarse_scale x coarse_scale pooled images (1: full
    # size), the refinement at full size over +-fine_span coarse bins (docs/METHOD.md, Depth).
    coarse_scale: int = 2
    fine_span: float = 1.5
    # Further full-size refinements (fine2_rounds of them; fine2_bins 0: none), each over
    # +-fine2_span coarse bins around the previous one's depth with the same windows: a finer
    # step (far depth spans few bins), and windows that follow the corrected surface.
    fine2_bins: int = 5
    fine2_span: float = 0.375  # one step of the first refinement (1.5 coarse bins * 2 / 8)
    fine2_rounds: int = 2
    coarse_ncc_radius: int = 2  # the coarse sweep's NCC window radius (0: ncc_radius)
    n_sources: int = 6  # source views per keyframe (4-8; the paper's tuples are 1 + 7)
    target_baseline: float = 0.15  # metres; smaller and larger baselines score lower
    angle_scale_deg: float = 15.0  # sources turned by this much from the keyframe score 0.61x
    min_baseline: float = 0.02  # metres; closer frames are not used as sources
    min_overlap: float = 0.5  # fraction of the keyframe's frustum a source must see
    ncc_radius: int = 4  # matching window (2r+1)^2
    guide_radius: int = 9  # guided-filter aggregation window
    guide_eps: float = 1e-3  # guided-filter regulariser on grey variance (images in [0, 1])
    # The full-size refinement sweep's windows (0: ncc_radius, guide_radius). Smaller
    # ones (2, 2) smear less across edges on the synthetic rooms but keep less stereo on
    # RedKitchen's real images (docs/METHOD.md, Depth), so the default is the base sizes.
    fine_ncc_radius: int = 0
    fine_guide_radius: int = 0
    # The further refinements' windows (0: the first refinement's). Small ones stop the smear
    # across creases (a floor's edge taking the wall's depth); the confidence stays the first
    # refinement's, whose wide windows keep the stereo of real, noisy images.
    fine2_ncc_radius: int = 2
    fine2_guide_radius: int = 2
    # Photometric confidence: aggregated 1-NCC at the minimum, margin to the best cost outside
    # +-2 bins, and the reference window's grey standard deviation.
    max_cost: float = 0.9
    min_margin: float = 0.05
    min_texture: float = 0.004  # one 8-bit grey level
    # Geometric consistency with neighbouring keyframes' depth maps.
    consistency_views: int = 4
    consistency_min: int = 1  # keyframes that must agree
    consistency_pixels: float = 1.5  # reprojection error, pixels
    consistency_rel_depth: float = 0.02  # relative depth difference
    memory_budget_bytes: int | None = None  # None: core.runtime.default_memory_budget()
    # Depth bins per sweep chunk at most (fewer when the budget says so): the same result in any
    # chunking; small chunks keep the temporaries under glibc's mmap threshold (no page faults
    # per chunk: the RedKitchen sweep 20% fewer CPU seconds than in one 64-bin chunk).
    max_chunk_bins: int = 16
    # torch threads during the sweep on the CPU (None: unchanged). One: two threads wait on each
    # other when other work shares the cores (docs/METHOD.md, Tuning history).
    cpu_threads: int | None = 1

    def check(self) -> "MVSParams":
        if not 0 < self.min_depth < self.max_depth:
            raise ValueError("MVS depth range must be 0 < min < max, got "
                             f"{self.min_depth}-{self.max_depth}")
        if self.n_bins < 3:
            raise ValueError(f"MVS needs at least 3 depth bins, got {self.n_bins}")
        if self.n_sources < 1:
            raise ValueError(f"MVS needs at least one source view, got {self.n_sources}")
        return self
