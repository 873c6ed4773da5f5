"""Per-scene settings (``scene.airplanes``): the capture, the worker's parameters and the state of
the last run, which the panel shows."""

from __future__ import annotations

import bpy

from ..core.config import PAPER_PLANAR_THRESHOLD
from .worker import ReconstructParams

_D = ReconstructParams()

METHOD_ITEMS = [
    ("airplanes", "AirPlanes",
     "2-D plane cues distilled by a per-scene MLP into 3D-consistent embeddings; RANSAC on "
     "geometry and embeddings (splits posters, doors and frames from their walls)"),
    ("geometry", "Geometry",
     "Reconstruction + sequential RANSAC on the TSDF mesh (the paper's geometry-only baseline)"),
    ("airplanes-fused", "Fused Embeddings",
     "Per-pixel embeddings averaged in the TSDF, no per-scene MLP (faster, less consistent)"),
]

CUE_ITEMS = [
    ("default", "Training-free", "Colour superpixels merged by plane fit; needs no weights"),
    ("learned", "Learned", "A cue network loaded from a weights file"),
    ("oracle", "Ground Truth", "Instance masks of a synthetic scene (gt/instances), for testing"),
]

UP_ITEMS = [(a, a if a != "auto" else "Auto", d) for a, d in [
    ("auto", "From the cameras and the floor"), ("+z", "Capture's +Z is up"),
    ("-z", "Capture's -Z is up"), ("+y", "Capture's +Y is up"), ("-y", "Capture's -Y is up (OpenCV)"),
    ("+x", "Capture's +X is up"), ("-x", "Capture's -X is up")]]

DEPTH_ITEMS = [
    ("auto", "Auto", "The capture's depth images when it has them, else multi-view stereo"),
    ("sensor", "Sensor", "The capture's depth images (fails on a capture without depth)"),
    ("mvs", "Multi-view Stereo", "Depth from the posed colour images alone (ignores depth images)"),
]

PLANAR_MASK_ITEMS = [
    ("auto", "Auto", "0.25 (the paper's) with oracle or learned cues; off with the training-free "
                     "cues, whose planar probability also removed real planes in our tests"),
    ("custom", "Custom", "Leave out what is less likely to be planar than Planar Threshold"),
]

STATUS_ITEMS = [
    ("IDLE", "Idle", "No reconstruction has run yet"),
    ("RUNNING", "Running", "The worker is running"),
    ("DONE", "Done", "The last run finished and its planes were imported"),
    ("FAILED", "Failed", "The last run failed; see its message"),
    ("CANCELLED", "Cancelled", "The last run was cancelled"),
]


class AirPlanesSettings(bpy.types.PropertyGroup):
    capture_path: bpy.props.StringProperty(
        name="Capture", subtype="DIR_PATH",
        description="Folder of the posed RGB-D capture (frame-NNNNNN.color/depth/pose files)")
    output_dir: bpy.props.StringProperty(
        name="Output", subtype="DIR_PATH",
        description=("Folder the worker writes its result into. Empty: a folder named after the "
                     "capture in the extension's user folder"))
    method: bpy.props.EnumProperty(name="Method", items=METHOD_ITEMS, default="airplanes",
                                   description="How planes are found")
    cues: bpy.props.EnumProperty(name="Plane Cues", items=CUE_ITEMS, default="default",
                                 description="Where the AirPlanes method's 2-D plane cues come from")
    up_axis: bpy.props.EnumProperty(name="Up Axis", items=UP_ITEMS, default="auto",
                                    description="Which capture axis points up (for plane kinds "
                                                "and standing the room Z-up)")
    scale: bpy.props.FloatProperty(
        name="Scale", default=1.0, min=1e-6, soft_min=0.01, soft_max=100.0,
        description="Metres per capture unit; 1 for captures with metric poses or depth")
    weights: bpy.props.StringProperty(
        name="Weights", subtype="FILE_PATH",
        description="Cue-network weights file (loaded safely, tensors only) for Learned cues")
    depth: bpy.props.EnumProperty(name="Depth", items=DEPTH_ITEMS, default=_D.depth,
                                  description="Where the depth that is fused comes from")
    planar_mask: bpy.props.EnumProperty(
        name="Planar Mask", items=PLANAR_MASK_ITEMS, default="auto",
        description="AirPlanes methods: leave clutter (what is unlikely to be planar) out of the mesh")
    planar_threshold: bpy.props.FloatProperty(
        name="Planar Threshold", default=PAPER_PLANAR_THRESHOLD, min=0.0, max=1.0,
        subtype="FACTOR",
        description=("Custom planar mask: leave out of the mesh what is less likely than this to "
                     "be planar; 0 keeps everything"))
    voxel_size: bpy.props.FloatProperty(
        name="Voxel Size", default=_D.voxel_size, min=0.005, soft_max=0.2, max=1.0, step=1,
        precision=3, subtype="DISTANCE", unit="LENGTH",
        description="TSDF voxel edge; smaller keeps finer detail but needs more memory and time")
    max_depth: bpy.props.FloatProperty(
        name="Max Depth", default=_D.max_depth, min=0.1, soft_max=10.0, max=100.0,
        subtype="DISTANCE", unit="LENGTH",
        description="Depth readings farther than this are ignored (far depth is noisy)")
    max_keyframes: bpy.props.IntProperty(
        name="Max Keyframes", default=_D.max_keyframes, min=0, soft_max=1000,
        description="Thin the keyframes evenly to at most this many (0: no limit)")
    keyframe_translation: bpy.props.FloatProperty(
        name="Keyframe Distance", default=_D.min_translation, min=0.0, soft_max=1.0,
        subtype="DISTANCE", unit="LENGTH",
        description="Camera motion that makes a new keyframe")
    keyframe_rotation: bpy.props.FloatProperty(
        name="Keyframe Angle", default=_D.min_rotation_deg, min=0.0, max=180.0,
        description="Camera rotation, in degrees, that makes a new keyframe")
    one_mesh: bpy.props.BoolProperty(
        name="One Mesh", default=False,
        description=("Import a result as one mesh with a material slot per plane instead of one "
                     "object per plane (the plane editing tools need one object per plane)"))

    online: bpy.props.BoolProperty(
        name="Online (live planes)", default=False,
        description=("AirPlanes method: process keyframes in order and show the planes growing "
                     "while the worker runs (mean-shift grouping, the paper's online variant)"))
    online_every: bpy.props.IntProperty(
        name="Update Every", default=_D.online_every, min=1, soft_max=50,
        description="Online: update the live planes every this many keyframes")

    # State of the last run, written by airplanes_blender.reconstruction.
    status: bpy.props.EnumProperty(name="Status", items=STATUS_ITEMS, default="IDLE")
    progress: bpy.props.FloatProperty(name="Progress", min=0.0, max=1.0, subtype="FACTOR")
    stage: bpy.props.StringProperty(name="Stage")
    message: bpy.props.StringProperty(name="Message")
    summary: bpy.props.StringProperty(name="Summary")
    result_dir: bpy.props.StringProperty(name="Result", subtype="DIR_PATH")

    def params(self) -> ReconstructParams:
        return ReconstructParams(
            method=self.method, cues=self.cues, weights=bpy.path.abspath(self.weights) if self.weights else "",
            voxel_size=self.voxel_size, max_depth=self.max_depth,
            max_keyframes=self.max_keyframes, min_translation=self.keyframe_translation,
            min_rotation_deg=self.keyframe_rotation, up=self.up_axis, scale=self.scale,
            online=self.online and self.method == "airplanes", online_every=self.online_every,
            depth=self.depth,
            planar_threshold=self.planar_threshold if self.planar_mask == "custom" else None)


def settings(context: bpy.types.Context | None = None) -> AirPlanesSettings:
    return (context or bpy.context).scene.airplanes


def register() -> None:
    bpy.utils.register_class(AirPlanesSettings)
    bpy.types.Scene.airplanes = bpy.props.PointerProperty(type=AirPlanesSettings)


def unregister() -> None:
    del bpy.types.Scene.airplanes
    bpy.utils.unregister_class(AirPlanesSettings)
