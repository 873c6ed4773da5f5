"""AirPlanes reconstruction engine.

Plain functions over arrays and dataclasses; it never imports bpy. Run it as a worker process from
the repository (or installed extension) root: ``python -m core reconstruct CAPTURE --out DIR``.

This package's ``__init__`` stays import-light (no torch) so that the Blender side can reuse the
small numpy-only modules (``core.results.ply``) inside Blender's own interpreter.
"""

__version__ = "0.1.0"
