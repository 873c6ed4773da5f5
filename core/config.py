"""Every parameter of one reconstruction, in one place.

Each field of :class:`ReconstructionConfig` carries its help text, unit, range and (for choices)
the label and description of each value. The worker's command line (core/cli/reconstruct.py), the
argument list the Blender side starts the worker with (:meth:`ReconstructionConfig.to_argv`), the
Blender properties (airplanes_blender/properties.py) and the stage parameter objects
(:meth:`tsdf_params`, :meth:`grouping_params`, ...) are all derived from it, so adding an option is
one field here. Defaults are the paper's values except where docs/METHOD.md says why not.

The Blender side imports this module: it imports no torch (stage parameter objects are built
by methods that import their stage lazily).
"""

from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass, field

from .depth import MAX_DEPTH_M
from .keyframes import MIN_ROTATION_DEG, MIN_TRANSLATION_M

PAPER_PLANAR_THRESHOLD = 0.25  # docs/METHOD.md, Fusion: the planar mask
# docs/METHOD.md, Grouping: the smallest plane, the paper's 100 vertices at 4 cm voxels, and on
# stereo depth 100 at its 3 cm
MIN_PLANE_AREA_M2, STEREO_MIN_PLANE_AREA_M2 = 0.16, 0.09


@dataclass(frozen=True)
class Option:
    """What a config field means: for help texts, parsing, validation and the Blender UI."""

    help: str
    label: str = ""  # the name a person reads (Blender property name); default from the field
    group: str = "reconstruction"  # argparse group and Blender panel section
    unit: str = ""  # "m", "m2", "deg", "px", "GiB", "s" or ""
    min: float | None = None
    max: float | None = None
    min_exclusive: bool = False  # ``min`` itself is not allowed (a size must be > 0)
    soft_max: float | None = None  # the UI slider's end; typing may go up to ``max``
    choices: tuple[tuple[str, str, str], ...] = ()  # (value, label, description)
    path: str = ""  # "file" or "dir" for path-valued strings
    none_means: str = ""  # for ``X | None`` fields: what leaving it unset does
    example: str = ""  # a valid non-default value of a formatted string field (tests use it)


def option(default, help: str, **meta) -> typing.Any:
    return field(default=default, metadata={"option": Option(help=help, **meta)})


def _choices(*items: tuple[str, str, str]) -> tuple[tuple[str, str, str], ...]:
    return tuple(items)


METHOD_CHOICES = _choices(
    ("airplanes", "AirPlanes",
     "2-D plane cues distilled by a per-scene MLP into 3D-consistent embeddings; RANSAC on "
     "geometry and embeddings (splits posters, doors and frames from their walls)"),
    ("geometry", "Geometry",
     "TSDF mesh + sequential RANSAC on geometry alone (the paper's geometry-only baseline)"),
    ("airplanes-fused", "Fused Embeddings",
     "per-pixel embeddings averaged in the TSDF, no per-scene MLP (the paper's ablation: faster, "
     "less consistent)"),
)
CUE_CHOICES = _choices(
    ("default", "Training-free", "colour superpixels merged by plane fit; needs no weights"),
    ("learned", "Learned", "a cue network loaded (tensors only) from --weights"),
    ("oracle", "Ground Truth", "instance masks of a synthetic scene (gt/instances), for testing"),
)
UP_CHOICES = _choices(
    ("auto", "Auto", "from the cameras and the floor"),
    ("+z", "+Z", "the capture's +Z is up"), ("-z", "-Z", "the capture's -Z is up"),
    ("+y", "+Y", "the capture's +Y is up"), ("-y", "-Y", "the capture's -Y is up (OpenCV)"),
    ("+x", "+X", "the capture's +X is up"), ("-x", "-X", "the capture's -X is up"),
)
DEPTH_CHOICES = _choices(
    ("auto", "Auto", "the capture's depth images when every frame has one, else multi-view "
                     "stereo"),
    ("sensor", "Sensor", "the capture's depth images (fails on a capture without depth)"),
    ("mvs", "Multi-view Stereo", "depth from the posed colour images alone"),
)
COMPLETION_CHOICES = _choices(
    ("auto", "Auto", "on for multi-view stereo depth (colour-only captures), off for sensor depth"),
    ("on", "On", "planar completion of multi-view stereo depth (sensor depth is used as it is)"),
    ("off", "Off", "stereo depth only where it is confident"),
)
DEVICE_CHOICES = _choices(
    ("auto", "Auto", "CUDA when torch sees a GPU, else the CPU"),
    ("cpu", "CPU", "the CPU"), ("cuda", "CUDA", "the first CUDA GPU"),
)

# The fields a person sets in the Blender panel (and tools/headless.py); every other field keeps
# its default there, and is a worker flag only.
PANEL_FIELDS = ("method", "cues", "weights", "up", "scale", "color_intrinsics", "depth",
                "planar_threshold", "voxel_size", "max_depth", "max_keyframes",
                "keyframe_translation", "keyframe_rotation", "online", "online_every",
                "texture", "texel")

METHODS = tuple(c[0] for c in METHOD_CHOICES)
CUES = tuple(c[0] for c in CUE_CHOICES)
UP_AXES = tuple(c[0] for c in UP_CHOICES)
DEPTH_SOURCES = tuple(c[0] for c in DEPTH_CHOICES)


@dataclass
class ReconstructionConfig:
    # What runs.
    method: str = option("airplanes", "how planes are found", group="method",
                         choices=METHOD_CHOICES)
    cues: str = option("default", "where the AirPlanes methods' 2-D plane cues come from",
                       label="Plane Cues", group="method", choices=CUE_CHOICES)
    weights: str = option("", "cue-network weights file for --cues learned (loaded as tensors "
                              "only)", group="method", path="file")
    instances: str = option("", "folder of ground-truth instance masks (NAME.png per frame) for "
                                "--cues oracle; default: the capture's gt/instances",
                            group="method", path="dir")
    device: str = option("auto", "where torch computes", group="method", choices=DEVICE_CHOICES)
    seed: int = option(0, "random seed of the MLP and of RANSAC", group="method", min=0)
    # The capture.
    up: str = option("auto", "world up axis of the capture", label="Up Axis", group="capture",
                     choices=UP_CHOICES)
    scale: float = option(1.0, "metres per capture unit (for captures whose poses are not "
                               "metric, such as COLMAP)", group="capture", min=0.0,
                          min_exclusive=True, soft_max=100.0)
    color_intrinsics: str = option(
        "", "the colour camera's intrinsics as FX,FY,CX,CY in pixels of the full-size colour "
            "images, replacing the capture's (depth keeps its own): 525,525,320,240 for 7-Scenes "
            "and other Kinect v1 captures, whose files give the depth camera's 585 (README, "
            "Use, Colour images only); empty: the capture's", label="Colour Intrinsics",
        group="capture", example="525,525,320,240")
    allow_outside_paths: bool = option(
        False, "let the capture's files name images outside the capture folder (absolute "
               "paths, ../); off, such a capture is refused", group="capture")
    # Keyframes (docs/METHOD.md, Keyframes).
    keyframe_translation: float = option(
        MIN_TRANSLATION_M, "camera motion that makes a new keyframe", label="Keyframe Distance",
        group="keyframes", unit="m", min=0.0, soft_max=1.0)
    keyframe_rotation: float = option(
        MIN_ROTATION_DEG, "camera rotation that makes a new keyframe", label="Keyframe Angle",
        group="keyframes", unit="deg", min=0.0, max=180.0)
    max_keyframes: int = option(0, "thin the keyframes evenly to at most this many (0: no limit)",
                                group="keyframes", min=0, soft_max=1000)
    # Depth (docs/METHOD.md, Depth).
    depth: str = option("auto", "where the fused depth comes from", group="depth",
                        choices=DEPTH_CHOICES)
    max_width: int = option(640, "working image width (height keeps the aspect ratio)",
                            group="depth", unit="px", min=16, max=8192)
    mvs_width: int = option(256, "multi-view stereo working width (height keeps the aspect "
                                 "ratio)", label="Stereo Width", group="depth", unit="px",
                            min=32, max=4096)
    depth_completion: str = option(
        "auto", "fill the stereo depth's unconfident pixels from the planes their colour segment's "
                "confident pixels support, kept where other keyframes agree", label="Planar "
        "Completion", group="depth", choices=COMPLETION_CHOICES)
    max_depth: float = option(MAX_DEPTH_M, "depth readings farther than this are ignored",
                              group="depth", unit="m", min=0.0, min_exclusive=True,
                              max=100.0, soft_max=10.0)
    min_depth_confidence: int = option(
        0, "drop depth pixels less confident than this (0 keeps all, 1 drops ARKit's low, 2 keeps "
           "only high) where the capture has confidence maps (Record3D, Polycam, ARKitScenes)",
        group="depth", min=0, max=2)
    # TSDF fusion (docs/METHOD.md, Fusion).
    voxel_size: float = option(0.04, "TSDF voxel edge; smaller keeps finer detail but needs more "
                                     "memory and time", group="fusion", unit="m", min=0.005,
                               max=1.0, soft_max=0.2)
    stereo_voxel_size: float = option(
        0.03, "TSDF voxel edge on stereo depth (--depth mvs; --voxel-size is sensor depth's): "
              "finer voxels keep the small planes and creases of the rougher stereo surface",
        group="fusion", unit="m", min=0.005, max=1.0, soft_max=0.2)
    trunc_voxels: float = option(3.0, "TSDF truncation distance, in voxels", group="fusion",
                                 min=1.0, max=50.0)
    weight_cap: float = option(100.0, "TSDF running-average weight cap (older depth fades "
                                      "after this many observations)", group="fusion",
                               min=1.0, max=1e6)
    stereo_completed_weight: float = option(
        0.5, "TSDF weight of a completed pixel against a stereo pixel's 1, on stereo depth "
             "(--depth mvs; sensor depth weighs every pixel 1)", group="fusion", min=0.0,
        max=100.0)
    stereo_weight_depth: float = option(
        2.0, "on stereo depth: a pixel farther than this weighs (this / its depth)^2 in the TSDF, "
             "at least 0.05 (stereo error grows with the square of the depth; 0: off)",
        group="fusion", unit="m", min=0.0, max=100.0)
    stereo_smoothing: float = option(
        0.7, "on stereo depth: smooth the fused TSDF by a Gaussian of this many voxels before "
             "meshing (weighted by the fusion weights; 0: off)", group="fusion", min=0.0,
        max=5.0)
    planar_threshold: float | None = option(
        None, "AirPlanes methods: voxels whose fused planar probability is below this are left "
              "out of the mesh (0 keeps everything)", group="fusion", min=0.0, max=1.0,
        none_means=f"{PAPER_PLANAR_THRESHOLD} with oracle or learned cues, 0 with the "
                   "training-free ones")
    memory_budget_gib: float = option(0.0, "refuse volumes and image stacks larger than this "
                                           "(0: half the free memory, at most 4 GiB)",
                                      group="fusion", unit="GiB", min=0.0, max=1e4)
    # Per-scene MLP (docs/METHOD.md, Embeddings).
    mlp_iterations: int = option(100, "per-scene MLP, offline schedule: optimisation steps",
                                 group="embeddings", min=1, max=100_000)
    mlp_frames: int = option(16, "per-scene MLP, offline schedule: keyframes drawn per step",
                             group="embeddings", min=1, max=10_000)
    mlp_frequencies: int = option(12, "per-scene MLP: harmonic encoding frequencies",
                                  group="embeddings", min=1, max=32)
    # Grouping (docs/METHOD.md, Grouping).
    embedding_radius: float = option(0.7, "AirPlanes RANSAC: inlier radius in embedding space",
                                     group="grouping", min=0.0, min_exclusive=True, max=10.0)
    embedding_normal_threshold: float = option(
        0.6, "AirPlanes RANSAC: inliers also need |n_seed . n| above this (0: no normal check)",
        group="grouping", min=0.0, max=1.0)
    merge_embedding_distance: float = option(
        0.2, "planes whose median embeddings are closer than this are merged", group="grouping",
        min=0.0, max=10.0)
    join_max_gap: float = option(
        3.0, "coplanar parts of a plane up to this far apart are joined when no keyframe saw "
             "their gap empty (an occluder hid it; 0: off)", group="grouping", unit="m",
        min=0.0, max=100.0, soft_max=10.0)
    join_offset: float = option(
        0.03, "occlusion join: each part's centre within this of the other part's plane",
        group="grouping", unit="m", min=0.0, max=1.0)
    join_embedding_distance: float = option(
        0.5, "occlusion join, AirPlanes: the parts' median embeddings closer than this",
        group="grouping", min=0.0, max=10.0)
    join_seen_fraction: float = option(
        0.1, "occlusion join: parts stay apart when more than this share of the points of their "
             "gap was seen empty by some keyframe", group="grouping", min=0.0, max=1.0)
    join_support_distance: float = option(
        0.03, "the floor as one plane: unlabelled vertices and rounded-corner vertices of walls "
              "and furniture sides this close to the support plane (the lowest large plane "
              "facing the cameras' up, cameras above it) join it (0: off)", group="grouping",
        unit="m", min=0.0, max=1.0)
    join_offset_spread: float = option(
        1.0, "occlusion join: its offset test widens by this times the two parts' robust "
             "spreads about their planes (rough parts fused from noisy depth; 0: a fixed "
             "--join-offset)", group="grouping", min=0.0, max=10.0)
    join_fragment_gap: float = option(
        0.12, "islands of a plane (under the minimum plane size) that holes in the mesh cut off "
              "join the nearest larger part of their plane this close, unless the keyframes saw "
              "through the gap (0: off)", group="grouping", unit="m", min=0.0, max=1.0)
    min_plane_area: float | None = option(
        None, "planes smaller than this become unlabelled, and RANSAC stops once its best plane "
              "is smaller; an area, so that another --voxel-size keeps the same smallest plane",
        group="grouping", unit="m2", min=0.0, max=100.0,
        none_means="0.16 (the paper's 100 vertices at 4 cm voxels), 0.09 on stereo depth (its "
                   "rougher, holed planes keep less of a surface's area)")
    refit_rounds: int = option(
        4, "global refit after grouping: rounds relabelling every vertex by plane distance, "
           "normal (and embedding) cost plus a smoothness cost over mesh edges (0: off)",
        group="grouping", min=0, max=100)
    refit_smoothness: float = option(
        2.0, "global refit: cost of a mesh edge whose two ends get different planes",
        group="grouping", min=0.0, max=100.0)
    color_split_delta: float = option(
        18.0, "AirPlanes methods: split off a region of a plane whose colour (CIELAB, lightness "
              "half-weighted) is farther than this from the plane's own (posters, doors, rugs), "
              "and join touching coplanar planes of one colour (0: off)",
        group="grouping", min=0.0, max=200.0)
    color_refit_weight: float = option(
        4.0, "AirPlanes methods, after the colour split: plane borders refitted with a colour "
             "cost of up to this per vertex (CIELAB distance to the plane's median colour, "
             "capped), vertices moving only between neighbouring planes (0: off)",
        group="grouping", min=0.0, max=100.0)
    color_refit_rounds: int = option(
        4, "rounds of that colour refit", group="grouping", min=1, max=100)
    color_refit_smoothness: float = option(
        1.0, "colour refit: cost of a mesh edge whose two ends get different planes",
        group="grouping", min=0.0, max=100.0)
    color_split_geometry: bool = option(
        False, "the colour split and join for geometry-only RANSAC too (it uses no images "
               "otherwise)", group="grouping")
    stereo_refit_rounds: int = option(
        0, "global refit rounds on stereo depth (--depth mvs; --refit-rounds is for sensor "
           "depth): its 2 cm distance scale and normal gate unlabel much of a stereo mesh (0: off)",
        group="grouping", min=0, max=100)
    # Online mode (docs/METHOD.md, Online).
    online: bool = option(False, "incremental: keyframes in order, planes by mean-shift, a "
                                 "partial result every --online-every keyframes (method "
                                 "airplanes only)", label="Online (live planes)", group="online")
    online_every: int = option(5, "update the planes and write a partial result every this many "
                                  "keyframes", label="Update Every", group="online", min=1,
                               max=10_000, soft_max=50)
    follow: bool = option(False, "with --online: wait for new frames in the capture folder",
                          group="online")
    idle_timeout: float = option(10.0, "with --follow: stop after this long without a new frame",
                                 group="online", unit="s", min=0.0, max=1e6)
    meanshift_bandwidth: float = option(0.25, "online: mean-shift bandwidth in embedding space",
                                        group="online", min=0.0, min_exclusive=True, max=10.0)
    online_mlp_frames: int = option(8, "online: keyframes per MLP iteration (0: the paper's "
                                       "schedule, up to 50)", group="online", min=0, max=10_000)
    online_mlp_iterations: int = option(
        10, "online: MLP iterations per keyframe (the paper's 10; 5 makes a keyframe about 1.5x "
            "faster, docs/METHOD.md, Tuning history)", group="online", min=1, max=10_000)
    meanshift_merge_distance: float = option(
        0.5, "online: merge mean-shift planes whose median embeddings are this close",
        group="online", min=0.0, max=10.0)
    # Photo textures (docs/METHOD.md, Photo textures).
    texture: bool = option(False, "bake each plane's colour from the keyframes into a PNG with "
                                  "per-plane UVs", label="Photo Texture", group="texture")
    texel: float = option(0.01, "texture resolution: metres per texel", label="Texel Size",
                          group="texture", unit="m", min=0.001, max=0.5, soft_max=0.05)

    def __post_init__(self) -> None:
        problems = [p for f in config_fields() if (p := check_value(f, getattr(self, f.name)))]
        if isinstance(self.color_intrinsics, str):
            try:
                parse_color_intrinsics(self.color_intrinsics)
            except ValueError as exc:
                problems.append(str(exc))
        if problems:
            raise ValueError("; ".join(problems))

    def planar_mask_threshold(self) -> float:
        """The planar threshold in use: the one given, else the paper's 0.25 for cues that carry
        a learned or ground-truth planar probability, and 0 (keep everything) for the
        training-free cues (docs/METHOD.md, Fusion)."""
        if self.planar_threshold is not None:
            return self.planar_threshold
        return PAPER_PLANAR_THRESHOLD if self.cues in ("oracle", "learned") else 0.0

    def memory_budget_bytes(self) -> int:
        """The memory budget every stage checks its allocations against."""
        if self.memory_budget_gib > 0:
            return int(self.memory_budget_gib * 2**30)
        from .runtime import default_memory_budget

        return default_memory_budget()

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def to_argv(self) -> list[str]:
        """The worker's flags for every field that differs from its default (floats in ``repr``
        form, so that the worker parses exactly the value given)."""
        default = ReconstructionConfig()
        argv: list[str] = []
        for f in config_fields():
            value = getattr(self, f.name)
            if value == getattr(default, f.name):
                continue
            if isinstance(value, bool):  # argparse.BooleanOptionalAction
                argv.append(cli_flag(f) if value else f"--no-{cli_flag(f)[2:]}")
            else:
                argv += [cli_flag(f), repr(value) if isinstance(value, float) else str(value)]
        return argv

    # Stage parameters (imported lazily: the Blender side imports this module without torch).
    def fusion_voxel_size(self, stereo: bool = False) -> float:
        """The TSDF voxel edge: ``stereo_voxel_size`` on stereo depth, else ``voxel_size``."""
        return self.stereo_voxel_size if stereo else self.voxel_size

    def tsdf_params(self, stereo: bool = False):
        """TSDF parameters; ``stereo``: for stereo depth (its own voxel size)."""
        from .fusion.tsdf import TSDFParams

        return TSDFParams(voxel_size=self.fusion_voxel_size(stereo),
                          trunc_voxels=self.trunc_voxels,
                          max_depth=self.max_depth, weight_cap=self.weight_cap,
                          memory_budget_bytes=self.memory_budget_bytes())

    def grouping_params(self, stereo: bool = False):
        """Grouping parameters; ``stereo``: for a mesh fused from stereo depth (the refit's
        rounds are ``stereo_refit_rounds`` then)."""
        from .planes.grouping import GroupingParams

        smallest = self.min_plane_vertices(stereo)
        return GroupingParams(seed=self.seed, embedding_radius=self.embedding_radius,
                              min_inliers=smallest, min_plane_vertices=smallest,
                              embedding_normal_threshold=self.embedding_normal_threshold,
                              merge_embedding_distance=self.merge_embedding_distance,
                              refit_rounds=self.stereo_refit_rounds if stereo
                              else self.refit_rounds,
                              refit_smoothness=self.refit_smoothness)

    def min_plane_vertices(self, stereo: bool = False) -> int:
        """The smallest plane in mesh vertices: ``min_plane_area`` over a voxel face (a fused
        plane has about one vertex per voxel face). Unset: 100 at the 4 cm default, and on
        stereo depth 100 at its 3 cm (docs/METHOD.md, Grouping)."""
        area = self.min_plane_area
        if area is None:
            area = STEREO_MIN_PLANE_AREA_M2 if stereo else MIN_PLANE_AREA_M2
        return max(1, round(area / self.fusion_voxel_size(stereo) ** 2))

    def color_split_params(self):
        """Colour split and join of planes (core/planes/appearance.py) as a
        :class:`~core.planes.appearance.ColorParams`; None when off or, unless
        ``color_split_geometry``, for geometry-only RANSAC."""
        if self.color_split_delta <= 0 or (self.method == "geometry"
                                           and not self.color_split_geometry):
            return None
        from .planes.appearance import ColorJoinParams, ColorParams, ColorSplitParams
        from .planes.refit import RefitParams

        split = ColorSplitParams(delta=self.color_split_delta)
        refit = None
        if self.color_refit_weight > 0:  # the split's colour distance (lightness weight)
            refit = RefitParams(rounds=self.color_refit_rounds,
                                smoothness=self.color_refit_smoothness,
                                color_weight=self.color_refit_weight,
                                lightness_weight=split.lightness_weight, keep_unlabelled=True,
                                parallel_dot=0.9)
        return ColorParams(split, ColorJoinParams(), refit)

    def join_params(self):
        """Occlusion-aware joining of coplanar parts (core/planes/occlusion.py); None when off."""
        if self.join_max_gap <= 0:
            return None
        from .planes.occlusion import JoinParams

        return JoinParams(max_gap=self.join_max_gap, offset=self.join_offset,
                          embedding_distance=self.join_embedding_distance,
                          max_seen_fraction=self.join_seen_fraction,
                          support_distance=self.join_support_distance,
                          offset_spread=self.join_offset_spread,
                          fragment_gap=self.join_fragment_gap)

    def mlp_params(self, device: str = "cpu"):
        """The per-scene MLP with the offline schedule."""
        from .embeddings.mlp import MLPParams

        return MLPParams(offline_iterations=self.mlp_iterations, offline_frames=self.mlp_frames,
                         n_frequencies=self.mlp_frequencies, max_depth=self.max_depth,
                         seed=self.seed, device=device)

    def online_mlp_params(self, device: str = "cpu"):
        """The per-scene MLP with the online schedule: the paper's, or ``online_mlp_frames``
        keyframes per iteration (a fifth of them the newest), ``online_mlp_iterations`` per
        keyframe."""
        mlp = self.mlp_params(device)
        if self.online_mlp_frames:
            n = max(2, self.online_mlp_frames)
            mlp.all_frames_below, mlp.recent_frames = n, max(1, n // 5)
            mlp.older_frames = n - mlp.recent_frames
        mlp.iterations_per_keyframe = self.online_mlp_iterations
        return mlp

    def airplanes_params(self, device: str = "cpu"):
        from .embeddings.airplanes import AirplanesParams

        return AirplanesParams(max_depth=self.max_depth, mlp=self.mlp_params(device))

    def online_plane_params(self):
        from .online.meanshift import MeanShiftParams
        from .online.planes import OnlinePlaneParams

        grouping = self.grouping_params()
        grouping.merge_embedding_distance = self.meanshift_merge_distance
        return OnlinePlaneParams(meanshift=MeanShiftParams(bandwidth=self.meanshift_bandwidth),
                                 grouping=grouping)


def parse_color_intrinsics(text: str) -> tuple[float, float, float, float] | None:
    """(fx, fy, cx, cy) of a --color-intrinsics value "FX,FY,CX,CY" (None when empty); a
    ValueError says what is wrong with any other."""
    if not text.strip():
        return None
    parts = text.replace(" ", "").split(",")
    try:
        values = tuple(float(v) for v in parts)
    except ValueError:
        values = ()
    if len(values) != 4 or parts.count("") or not all(map(math.isfinite, values)):
        raise ValueError(f"--color-intrinsics must be four numbers FX,FY,CX,CY (pixels), not "
                         f"{text!r}")
    if values[0] <= 0 or values[1] <= 0 or values[2] <= 0 or values[3] <= 0:
        raise ValueError(f"--color-intrinsics: focal lengths and principal point must be "
                         f"positive, got {text!r}")
    return values  # type: ignore[return-value]


def config_fields() -> tuple[dataclasses.Field, ...]:
    return dataclasses.fields(ReconstructionConfig)


def field_option(f: dataclasses.Field) -> Option:
    return f.metadata["option"]


def field_type(f: dataclasses.Field) -> type:
    """The value type of a field (``float`` for ``float | None``)."""
    hint = typing.get_type_hints(ReconstructionConfig)[f.name]
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    return args[0] if args else hint


def cli_flag(f: dataclasses.Field) -> str:
    return "--" + f.name.replace("_", "-")


def field_label(f: dataclasses.Field) -> str:
    return field_option(f).label or f.name.replace("_", " ").title()


def check_value(f: dataclasses.Field, value: object) -> str:
    """Why ``value`` is not allowed for field ``f``, or "" when it is."""
    opt, kind = field_option(f), field_type(f)
    if value is None:
        return "" if opt.none_means else f"{cli_flag(f)} needs a value"
    if kind is bool:
        return "" if isinstance(value, bool) else f"{cli_flag(f)} must be true or false"
    if kind is str:
        allowed = [c[0] for c in opt.choices]
        if not isinstance(value, str) or (allowed and value not in allowed):
            return f"{cli_flag(f)} must be one of {', '.join(allowed)}, not {value!r}"
        return ""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or (
            kind is int and not isinstance(value, int)):
        return f"{cli_flag(f)} must be {'an integer' if kind is int else 'a number'}"
    if not math.isfinite(value):
        return f"{cli_flag(f)} must be finite, not {value}"
    if opt.min is not None and (value < opt.min or (opt.min_exclusive and value == opt.min)):
        return f"{cli_flag(f)} must be {'above' if opt.min_exclusive else 'at least'} " \
               f"{opt.min:g}{_unit(opt)}, not {value:g}"
    if opt.max is not None and value > opt.max:
        return f"{cli_flag(f)} must be at most {opt.max:g}{_unit(opt)}, not {value:g}"
    return ""


def _unit(opt: Option) -> str:
    return {"m": " m", "m2": " m²", "deg": " degrees", "px": " pixels", "GiB": " GiB",
            "s": " s"}.get(opt.unit, "")


def range_text(f: dataclasses.Field) -> str:
    """The allowed values of a numeric field, for help texts: "metres, above 0"."""
    opt = field_option(f)
    parts = [_unit(opt).strip()] if opt.unit else []
    if opt.min is not None and opt.max is not None and not opt.min_exclusive:
        parts.append(f"{opt.min:g} to {opt.max:g}")
    else:
        if opt.min is not None:
            parts.append(f"{'above' if opt.min_exclusive else 'at least'} {opt.min:g}")
        if opt.max is not None:
            parts.append(f"at most {opt.max:g}")
    return ", ".join(parts)
