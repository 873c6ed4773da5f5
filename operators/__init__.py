"""Thin operators: argument handling and reports; the work is in ``airplanes_blender``."""

from __future__ import annotations

import bpy

from . import edit_planes, export_planes, worker_setup
from .import_capture import AIRPLANES_OT_import_capture, file_handler_class, menu_func_import
from .import_result import AIRPLANES_OT_import_result
from .import_result import menu_func_import as menu_func_import_result
from .reconstruct import AIRPLANES_OT_cancel, AIRPLANES_OT_reconstruct

_FILE_HANDLER = file_handler_class()
CLASSES = (AIRPLANES_OT_import_result, AIRPLANES_OT_import_capture, AIRPLANES_OT_reconstruct,
           AIRPLANES_OT_cancel) + edit_planes.CLASSES + export_planes.CLASSES + (
               worker_setup.CLASSES) + (
               (_FILE_HANDLER,) if _FILE_HANDLER is not None else ())


def register() -> None:
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.TOPBAR_MT_file_import.append(menu_func_import)
    bpy.types.TOPBAR_MT_file_import.append(menu_func_import_result)
    bpy.types.TOPBAR_MT_file_export.append(export_planes.menu_func_export)


def unregister() -> None:
    from ..airplanes_blender import reconstruction

    reconstruction.cancel_active()  # never leave a worker running behind a disabled extension
    bpy.types.TOPBAR_MT_file_export.remove(export_planes.menu_func_export)
    bpy.types.TOPBAR_MT_file_import.remove(menu_func_import_result)
    bpy.types.TOPBAR_MT_file_import.remove(menu_func_import)
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
