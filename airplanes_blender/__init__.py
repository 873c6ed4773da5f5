"""The Blender side of AirPlanes: preferences, scene settings, the panel, the job runner and the
result importer. Operators (``operators/``) are thin wrappers over the functions here.

``ADDON_ID`` is the extension's own package (``bl_ext.<repo>.airplanes`` once installed): the key
of its preferences and of its user folder.
"""

from __future__ import annotations

ADDON_ID = __package__.rpartition(".")[0]

# Registered in this order, unregistered in reverse: the panel reads the scene settings.
_MODULES = ("preferences", "properties", "panels")


def _modules():
    import importlib

    return [importlib.import_module(f".{name}", __package__) for name in _MODULES]


def register() -> None:
    for module in _modules():
        module.register()


def unregister() -> None:
    for module in reversed(_modules()):
        module.unregister()
