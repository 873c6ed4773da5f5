"""AirPlanes for Blender: the extension's entry point (Blender 4.2+ extension, no ``bl_info``).

Submodules are imported inside ``register`` so that importing this package outside Blender (for
example by a test runner walking up the folders) does not pull in ``bpy``.
"""


def register() -> None:
    from . import airplanes_blender, operators

    airplanes_blender.register()
    operators.register()


def unregister() -> None:
    from . import airplanes_blender, operators

    operators.unregister()
    airplanes_blender.unregister()
