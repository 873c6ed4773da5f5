"""Per-scene settings (``scene.airplanes``): the capture, the worker's parameters and the state of
the last run, which the panel shows.

The worker's parameters are properties made from the fields of core/config.py (name, label,
description, default, range, choices), so the panel and the worker cannot disagree; the panel
exposes the fields in ``CONFIG_PROPERTIES`` and :meth:`AirPlanesSettings.config` turns them back
into the worker's configuration.
"""

from __future__ import annotations

import dataclasses

import bpy

from ..core.config import (
    PANEL_FIELDS,
    PAPER_PLANAR_THRESHOLD,
    ReconstructionConfig,
    config_fields,
    field_label,
    field_option,
    field_type,
)

CONFIG_PROPERTIES = PANEL_FIELDS
# Fields whose default is "unset" (None): the property holds the value used when it is set.
UNSET_VALUES = {"planar_threshold": PAPER_PLANAR_THRESHOLD}

PLANAR_MASK_ITEMS = [
    ("auto", "Auto", "0.25 (the paper's) with oracle or learned cues; off with the training-free "
                     "cues, whose planar probability also removed real planes in our tests"),
    ("custom", "Custom", "Leave out what is less likely to be planar than Planar Threshold"),
]


def _sentence(text: str) -> str:
    return text[:1].upper() + text[1:]


def config_property(f: dataclasses.Field):
    """The bpy property for config field ``f``."""
    opt, kind = field_option(f), field_type(f)
    default = getattr(ReconstructionConfig(), f.name)
    if default is None:
        default = UNSET_VALUES[f.name]
    common = dict(name=field_label(f), description=_sentence(opt.help), default=default)
    if opt.choices:
        items = [(v, label, _sentence(d)) for v, label, d in opt.choices]
        return bpy.props.EnumProperty(items=items, **common)
    if kind is bool:
        return bpy.props.BoolProperty(**common)
    if kind is str:
        subtype = {"file": "FILE_PATH", "dir": "DIR_PATH"}.get(opt.path, "NONE")
        return bpy.props.StringProperty(subtype=subtype, **common)
    limits = {}
    if opt.min is not None:
        limits["min"] = opt.min + (1e-6 if opt.min_exclusive else 0)
    if opt.max is not None:
        limits["max"] = opt.max
    if opt.soft_max is not None:
        limits["soft_max"] = opt.soft_max
    if kind is int:
        return bpy.props.IntProperty(**limits, **common)
    units = dict(subtype="DISTANCE", unit="LENGTH") if opt.unit == "m" else {}
    if opt.min is not None and opt.max is not None and (opt.min, opt.max) == (0.0, 1.0):
        units = dict(subtype="FACTOR")
    return bpy.props.FloatProperty(precision=3, **units, **limits, **common)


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
    planar_mask: bpy.props.EnumProperty(
        name="Planar Mask", items=PLANAR_MASK_ITEMS, default="auto",
        description="AirPlanes methods: leave clutter (what is unlikely to be planar) out of the "
                    "mesh")
    one_mesh: bpy.props.BoolProperty(
        name="One Mesh", default=False,
        description=("Import a result as one mesh with a material slot per plane instead of one "
                     "object per plane (the plane editing tools need one object per plane)"))

    # State of the last run, written by airplanes_blender.reconstruction.
    status: bpy.props.EnumProperty(name="Status", items=STATUS_ITEMS, default="IDLE")
    progress: bpy.props.FloatProperty(name="Progress", min=0.0, max=1.0, subtype="FACTOR")
    stage: bpy.props.StringProperty(name="Stage")
    message: bpy.props.StringProperty(name="Message")
    summary: bpy.props.StringProperty(name="Summary")
    result_dir: bpy.props.StringProperty(name="Result", subtype="DIR_PATH")

    def config(self) -> ReconstructionConfig:
        """The worker's configuration from the panel (the other fields at their defaults)."""
        values = {name: _value(getattr(self, name)) for name in CONFIG_PROPERTIES}
        values["weights"] = bpy.path.abspath(self.weights) if self.weights else ""
        values["online"] = self.online and self.method == "airplanes"
        if self.planar_mask == "auto":
            values["planar_threshold"] = None
        return ReconstructionConfig(**values)

    def set_config(self, config: ReconstructionConfig) -> None:
        """Show ``config``'s values in the panel (the inverse of :meth:`config`)."""
        for name in CONFIG_PROPERTIES:
            value = getattr(config, name)
            if value is not None:
                setattr(self, name, value)
        self.planar_mask = "auto" if config.planar_threshold is None else "custom"


def _value(v):
    # Blender stores floats in single precision: 0.04 reads back as 0.0399999991. Seven
    # significant digits give back the number that was typed.
    return float(f"{v:.7g}") if isinstance(v, float) else v


for _field in config_fields():
    if _field.name in CONFIG_PROPERTIES:
        AirPlanesSettings.__annotations__[_field.name] = config_property(_field)


def settings(context: bpy.types.Context | None = None) -> AirPlanesSettings:
    return (context or bpy.context).scene.airplanes


def register() -> None:
    bpy.utils.register_class(AirPlanesSettings)
    bpy.types.Scene.airplanes = bpy.props.PointerProperty(type=AirPlanesSettings)


def unregister() -> None:
    del bpy.types.Scene.airplanes
    bpy.utils.unregister_class(AirPlanesSettings)
