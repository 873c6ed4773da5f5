"""Thin operators: argument handling and reports; the work is in ``airplanes_blender``."""

from __future__ import annotations

import bpy

from .import_result import AIRPLANES_OT_import_result
from .reconstruct import AIRPLANES_OT_cancel, AIRPLANES_OT_reconstruct

CLASSES = (AIRPLANES_OT_import_result, AIRPLANES_OT_reconstruct, AIRPLANES_OT_cancel)


def register() -> None:
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister() -> None:
    from ..airplanes_blender import reconstruction

    reconstruction.cancel_active()  # never leave a worker running behind a disabled extension
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
