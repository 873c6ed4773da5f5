"""Synthetic rooms with exact ground-truth planes: ``python -m lab synth OUT --seed N``.

- :mod:`.scene`: the room as plain data (planar rects with plane ids, analytic primitives, lights,
  materials), shared by every consumer so that depth, masks and ground truth agree exactly;
- :mod:`.builders`, :mod:`.presets`: the room shell, openings, wall items, furniture, clutter, and
  the recipes ``simple``, ``living``, ``office``, ``bedroom``, ``lshape``, ``default``;
- :mod:`.camera`: intrinsics and the handheld-like walk;
- :mod:`.raycast`: the analytic ray caster (z-depth, surface per pixel, normals, texture coords);
- :mod:`.noise`: the Kinect-like depth sensor model;
- :mod:`.tessellate`, :mod:`.gt`: the ground-truth mesh, plane table and visibility;
- :mod:`.textures`, :mod:`.raster`, :mod:`.render`: colour (numpy shading, or Cycles through
  ``lab.synth.blender_render`` in a subprocess: core/ never imports bpy);
- :mod:`.generate`: one scene folder, written atomically; :mod:`.cli`: the command line.
"""

from .generate import generate_scene  # noqa: F401
from .presets import PRESETS  # noqa: F401
