"""Every parameter the panel exposes reaches the worker: the settings round-trip Blender ->
the worker's argument list -> the worker's own parser -> the same configuration."""

from __future__ import annotations

import dataclasses

import bpy
import pytest


def _other_value(prop, current):
    """A valid value of the Blender property ``prop`` other than ``current``."""
    if prop.type == "ENUM":
        return next(item.identifier for item in prop.enum_items if item.identifier != current)
    if prop.type == "BOOLEAN":
        return not current
    if prop.type == "STRING":  # a formatted field (--color-intrinsics) names a valid example
        from core.config import config_fields, field_option

        f = next((f for f in config_fields() if f.name == prop.identifier), None)
        return (field_option(f).example if f is not None else "") or "/tmp/weights.pt"
    if prop.type == "INT":
        return min(current + 3, prop.hard_max)
    high = min(prop.hard_max, current * 2 if current > 0 else 0.5)
    return round(high if high != current else (prop.hard_min + current) / 2, 3)


def _reset(settings, names):
    for name in names:
        settings.property_unset(name)


def test_every_panel_parameter_round_trips_through_the_worker_command_line(ext, tmp_path):
    from core.cli.reconstruct import parse_config
    from core.config import ReconstructionConfig, config_fields

    props = ext("airplanes_blender.properties")
    worker = ext("airplanes_blender.worker")
    settings = bpy.context.scene.airplanes
    names = props.CONFIG_PROPERTIES
    assert set(names) <= {f.name for f in config_fields()}
    rna = settings.bl_rna.properties
    try:
        settings.method = "airplanes"  # online and the planar mask apply to AirPlanes only
        settings.planar_mask = "custom"
        for name in names:
            if name == "method":
                continue
            setattr(settings, name, _other_value(rna[name], getattr(settings, name)))
        config = settings.config()
        argv = worker.reconstruct_command("/py", tmp_path / "cap", tmp_path / "out", config)
    finally:
        _reset(settings, (*names, "planar_mask"))
    default = ReconstructionConfig()
    changed = {n for n in names if getattr(config, n) != getattr(default, n)}
    assert changed == set(names) - {"method"}, "every exposed setting reached the config"
    args, parsed = parse_config(argv[4:])
    assert args.capture == str(tmp_path / "cap")
    assert dataclasses.asdict(parsed) == dataclasses.asdict(config)


@pytest.mark.parametrize("method,mask", [("airplanes", "auto"), ("geometry", "custom"),
                                         ("airplanes-fused", "custom")])
def test_planar_mask_and_online_follow_the_method(ext, tmp_path, method, mask):
    settings = bpy.context.scene.airplanes
    assert settings.planar_mask == "auto" and settings.planar_threshold == pytest.approx(0.25)
    try:
        settings.method, settings.planar_mask, settings.online = method, mask, True
        settings.planar_threshold = 0.4
        config = settings.config()
    finally:
        _reset(settings, ("method", "planar_mask", "online", "planar_threshold"))
    assert config.online == (method == "airplanes")
    assert config.planar_threshold == (None if mask == "auto" else pytest.approx(0.4))


def test_default_panel_sends_no_options_and_floats_come_back_as_typed(ext, tmp_path):
    settings = bpy.context.scene.airplanes
    worker = ext("airplanes_blender.worker")
    assert worker.reconstruct_command("/py", "c", "o", settings.config()) == [
        "/py", "-m", "core", "reconstruct", "c", "--out", "o"]
    try:
        settings.voxel_size = 0.03  # single precision in Blender: 0.029999999329447746
        assert settings.config().voxel_size == 0.03
    finally:
        settings.property_unset("voxel_size")


def test_set_config_is_the_inverse_of_config(ext):
    from core.config import ReconstructionConfig

    settings = bpy.context.scene.airplanes
    wanted = ReconstructionConfig(method="airplanes-fused", cues="learned", weights="/w.pt",
                                  up="-y", scale=2.5, depth="mvs", planar_threshold=0.3,
                                  voxel_size=0.025, max_depth=4.5, max_keyframes=30,
                                  keyframe_translation=0.2, keyframe_rotation=15.0,
                                  online_every=7)
    names = ext("airplanes_blender.properties").CONFIG_PROPERTIES
    try:
        settings.set_config(wanted)
        # asdict: the extension's ReconstructionConfig is another class object than the test's
        assert dataclasses.asdict(settings.config()) == dataclasses.asdict(wanted)
        settings.set_config(ReconstructionConfig())
        assert dataclasses.asdict(settings.config()) == dataclasses.asdict(ReconstructionConfig())
    finally:
        _reset(settings, (*names, "planar_mask"))
