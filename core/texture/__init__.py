"""Photo textures: each plane's own colour, baked from the keyframes that see it.

charts.py lays out one metric texture chart per plane (UVs from the plane's orthonormal basis),
views.py holds the keyframes' colour and depth, bake.py gives every texel its colour (visibility
against the keyframe depth, view weights, exposure gains, fill of unseen texels), files.py writes
and reads the images and ``textures.json`` (docs/CONTRACTS.md), result.py bakes a result folder.
"""
