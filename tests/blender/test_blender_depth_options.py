"""The panel's Depth and Planar Threshold settings reach the worker's command line, and the
worker's own parser accepts what the add-on sends."""

from __future__ import annotations

import bpy
import pytest


@pytest.mark.parametrize("method,depth,threshold", [("airplanes", "mvs", 0.0),
                                                    ("airplanes-fused", "sensor", 0.4),
                                                    ("geometry", "auto", 0.3)])
def test_depth_and_planar_threshold_reach_the_worker(ext, tmp_path, method, depth, threshold):
    from core.reconstruct_cli import build_parser, config_from_args

    settings = bpy.context.scene.airplanes
    assert settings.depth == "auto" and settings.planar_threshold == pytest.approx(0.25)
    settings.method, settings.depth, settings.planar_threshold = method, depth, threshold
    try:
        worker = ext("airplanes_blender.worker")
        argv = worker.reconstruct_command("/py", tmp_path / "cap", tmp_path / "out",
                                          settings.params())
    finally:
        settings.property_unset("method")
        settings.property_unset("depth")
        settings.property_unset("planar_threshold")
    assert argv[argv.index("--depth") + 1] == depth
    config = config_from_args(build_parser().parse_args(argv[4:]))
    assert config.depth == depth
    if method == "geometry":  # the planar channel is an AirPlanes-method option
        assert "--planar-threshold" not in argv
    else:
        assert config.planar_threshold == pytest.approx(threshold)
