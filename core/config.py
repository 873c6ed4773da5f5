"""All parameters of one reconstruction, with the paper's values as defaults (NOTES.md)."""

from __future__ import annotations

from dataclasses import asdict, dataclass

from .keyframes import MIN_ROTATION_DEG, MIN_TRANSLATION_M

# geometry: the paper's geometry-only RANSAC baseline; airplanes: 2-D cues distilled by the
# per-scene MLP, RANSAC on geometry + embeddings; airplanes-fused: the paper's ablation without
# test-time optimisation (per-pixel embeddings averaged in the TSDF instead of the MLP).
METHODS = ("airplanes", "geometry", "airplanes-fused")
CUES = ("default", "oracle", "learned")
PAPER_PLANAR_THRESHOLD = 0.25  # NOTES.md step 2
UP_AXES = ("auto", "+x", "-x", "+y", "-y", "+z", "-z")
# sensor: the capture's depth images; mvs: multi-view stereo from the colour images (core/mvs);
# auto: sensor when every frame has depth, else mvs.
DEPTH_SOURCES = ("auto", "sensor", "mvs")


@dataclass
class ReconstructionConfig:
    method: str = "airplanes"
    cues: str = "default"
    weights: str | None = None  # cue-network weights for --cues learned
    instances: str | None = None  # ground-truth instance masks folder for --cues oracle
    # Keyframes: a new one every 10 cm or 10 degrees of camera motion.
    keyframe_translation: float = MIN_TRANSLATION_M
    keyframe_rotation_deg: float = MIN_ROTATION_DEG
    max_keyframes: int | None = None
    # Working resolution: depth is resized (nearest) to this width, keeping its aspect ratio.
    max_width: int = 640
    # TSDF fusion (NOTES.md step 2).
    voxel_size: float = 0.04
    trunc_voxels: float = 3.0
    max_depth: float = 3.0
    weight_cap: float = 100.0
    memory_budget_gib: float | None = None
    # Grouping (NOTES.md step 4).
    seed: int = 0
    # Per-scene MLP, offline schedule (core/embedding_mlp.py): iterations x keyframes per step.
    mlp_iterations: int = 100
    mlp_frames: int = 16
    # Embedding grouping (NOTES.md: r_e 0.5, no normal test, merge below 0.2). Tuned on val (12
    # scenes, README): r_e 0.7 and |n_s . n| > 0.6 in the inlier test. The MLP blurs embeddings
    # across creases, so without a normal test a plane takes the band of its neighbour within r_d.
    embedding_radius: float = 0.7
    embedding_normal_threshold: float = 0.6
    merge_embedding_distance: float = 0.2
    # Harmonic encoding frequencies: the paper uses 24; 12 was better on the val split (README).
    mlp_frequencies: int = 12
    # World up axis for plane kinds and Z-up alignment: "auto" or one of +x -x +y -y +z -z.
    up: str = "auto"
    # Metres per capture unit (COLMAP and NeRF captures without depth have an arbitrary scale).
    scale: float = 1.0
    device: str = "auto"
    # Depth source and multi-view stereo working width (NOTES.md step 1: 256x192 outputs).
    depth: str = "auto"
    mvs_width: int = 256
    # AirPlanes methods: voxels whose fused planar probability is below this are left out of the
    # mesh (NOTES.md step 2); 0 keeps everything; None: planar_mask_threshold() decides.
    planar_threshold: float | None = None
    # Online mode (core/online): planes every ``online_every`` keyframes by mean-shift
    # (NOTES.md step 6); ``follow`` waits for new frames until ``idle_timeout`` s pass without one.
    online: bool = False
    online_every: int = 5
    follow: bool = False
    idle_timeout: float = 10.0
    meanshift_bandwidth: float = 0.25
    # Tuned on val (4 scenes): 8 frames per MLP iteration (the paper: up to 50) was as good or
    # better and 6x cheaper; merging mean-shift planes whose median embeddings are within 0.5
    # (r_e; RANSAC keeps the paper's 0.2) lowered VOI on every scene.
    online_mlp_frames: int | None = 8  # None: the paper's schedule (all below 50, 10 + 40)
    meanshift_merge_distance: float = 0.5

    def planar_mask_threshold(self) -> float:
        """The planar threshold in use: the one given, else the paper's 0.25 for cues that carry a
        learned or ground-truth planar probability, and 0 (keep everything) for the training-free
        cues, whose probability left out real planes on the val split (README, Benchmark)."""
        if self.planar_threshold is not None:
            return self.planar_threshold
        return PAPER_PLANAR_THRESHOLD if self.cues in ("oracle", "learned") else 0.0

    def to_dict(self) -> dict:
        return asdict(self)
