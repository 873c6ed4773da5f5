"""Clean boundary polygons of planes (outline.py, over occupancy.py and loops.py), gap closing
between neighbouring planes (gaps.py) and the planes JSON document (export.py). numpy only: these
modules also run inside Blender's own Python."""
