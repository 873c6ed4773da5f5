"""The panel's Depth and Planar Threshold settings reach the worker's command line, and the
worker's own parser accepts what the add-on sends."""

from __future__ import annotations

import bpy
import pytest


@pytest.mark.parametrize("method,depth,mask,threshold", [("airplanes", "mvs", "custom", 0.0),
                                                         ("airplanes-fused", "sensor", "custom", 0.4),
                                                         ("airplanes", "sensor", "auto", 0.4),
                                                         ("geometry", "auto", "custom", 0.3)])
def test_depth_and_planar_threshold_reach_the_worker(ext, tmp_path, method, depth, mask,
                                                     threshold):
    from core.reconstruct_cli import build_parser, config_from_args

    settings = bpy.context.scene.airplanes
    assert settings.depth == "auto" and settings.planar_mask == "auto"
    assert settings.planar_threshold == pytest.approx(0.25)
    settings.method, settings.depth = method, depth
    settings.planar_mask, settings.planar_threshold = mask, threshold
    try:
        worker = ext("airplanes_blender.worker")
        argv = worker.reconstruct_command("/py", tmp_path / "cap", tmp_path / "out",
                                          settings.params())
    finally:
        for name in ("method", "depth", "planar_mask", "planar_threshold"):
            settings.property_unset(name)
    assert argv[argv.index("--depth") + 1] == depth
    config = config_from_args(build_parser().parse_args(argv[4:]))
    assert config.depth == depth
    if method == "geometry" or mask == "auto":  # geometry: an AirPlanes-method option
        assert "--planar-threshold" not in argv
        assert config.planar_threshold is None
    else:
        assert config.planar_threshold == pytest.approx(threshold)
        assert config.planar_mask_threshold() == pytest.approx(threshold)
