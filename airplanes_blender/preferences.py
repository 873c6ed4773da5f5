"""The extension's preferences: which Python runs the worker (see ``worker.py`` for the order)."""

from __future__ import annotations

import bpy

from . import ADDON_ID
from .worker import ENV_PYTHON, extension_root, resolve_python


class AirPlanesPreferences(bpy.types.AddonPreferences):
    bl_idname = ADDON_ID

    python_path: bpy.props.StringProperty(
        name="Worker Python",
        description=("Python interpreter that runs the reconstruction worker (needs torch, numpy, "
                     "scikit-image, scipy, OpenCV). Empty: the repository's .venv next to the "
                     f"extension, else ${ENV_PYTHON}, else Blender's own Python"),
        subtype="FILE_PATH",
        default="",
    )

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        layout.prop(self, "python_path")
        python, source = resolve_python(self.python_path)
        col = layout.column(align=True)
        col.label(text=f"In use: {python} ({source})")
        col.label(text=f"Worker folder: {extension_root()}")


def preferences(context: bpy.types.Context | None = None) -> AirPlanesPreferences | None:
    """This extension's preferences, or None when it is not enabled as an add-on."""
    addon = (context or bpy.context).preferences.addons.get(ADDON_ID)
    return None if addon is None else addon.preferences


def worker_python(context: bpy.types.Context | None = None) -> tuple[str, str]:
    """``(interpreter, where it came from)`` for the worker, preferences first."""
    prefs = preferences(context)
    configured = prefs.python_path.strip() if prefs is not None else ""
    return resolve_python(bpy.path.abspath(configured) if configured else "")


def register() -> None:
    bpy.utils.register_class(AirPlanesPreferences)


def unregister() -> None:
    bpy.utils.unregister_class(AirPlanesPreferences)
