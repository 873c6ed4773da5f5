"""Planes on the fused mesh: sequential RANSAC grouping (grouping.py), planarization
(planarize.py), the up axis and plane kinds (kinds.py), display colours (colors.py)."""
