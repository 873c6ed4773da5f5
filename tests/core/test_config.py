"""core/config.py is the one source of the worker's parameters: every field round-trips through
the command line, its range is checked at parse time, and the stage parameters come from it."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import pytest

from core.cli.reconstruct import parse_config
from core.config import ReconstructionConfig, cli_flag, config_fields, field_option, field_type
from tests.conftest import REPO


def _changed_value(f: dataclasses.Field, default):
    opt, kind = field_option(f), field_type(f)
    if opt.choices:
        return next(v for v, _, _ in opt.choices if v != default)
    if kind is bool:
        return not default
    if kind is str:
        return opt.example or "/some where/file.pt"
    if default is None:
        return (opt.min + opt.max) / 3
    candidate = default + (1 if kind is int else 0.1234567)
    return min(candidate, opt.max) if opt.max is not None else candidate


@pytest.mark.parametrize("f", config_fields(), ids=lambda f: f.name)
def test_every_field_round_trips_through_the_command_line(f):
    default = getattr(ReconstructionConfig(), f.name)
    value = _changed_value(f, default)
    extra = {"method": "airplanes"} if f.name == "online" else {}
    if f.name == "follow":
        extra = {"online": True}
    config = ReconstructionConfig(**{f.name: value, **extra})
    argv = config.to_argv()
    assert cli_flag(f) in argv or f"--no-{cli_flag(f)[2:]}" in argv
    _, parsed = parse_config(["capture", "--out", "out", *argv])
    assert getattr(parsed, f.name) == value
    assert dataclasses.asdict(parsed) == dataclasses.asdict(config)


def test_defaults_need_no_options():
    assert ReconstructionConfig().to_argv() == []
    _, parsed = parse_config(["capture", "--out", "out"])
    assert parsed == ReconstructionConfig()


@pytest.mark.parametrize("argv,words", [
    (["--voxel-size", "0"], "--voxel-size: at least 0.005"),
    (["--voxel-size", "1e-6"], "at least 0.005"),
    (["--max-depth", "-1"], "above 0"),
    (["--max-keyframes", "-3"], "at least 0"),
    (["--max-width", "2.5"], "an integer expected"),
    (["--keyframe-rotation", "400"], "at most 180"),
    (["--scale", "nan"], "finite"),
    (["--embedding-normal-threshold", "1.5"], "at most 1"),
])
def test_numeric_flags_are_checked_at_parse_time(argv, words):
    r = subprocess.run([sys.executable, "-m", "core", "reconstruct", "cap", "--out", "o", *argv],
                       cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 2
    assert words.split(": ")[-1] in r.stderr and argv[0] in r.stderr


def test_config_refuses_a_value_out_of_range():
    with pytest.raises(ValueError, match="--voxel-size"):
        ReconstructionConfig(voxel_size=-1.0)


def test_every_field_has_help_and_a_known_group():
    from core.cli.reconstruct import GROUPS

    for f in config_fields():
        opt = field_option(f)
        assert opt.help and opt.group in GROUPS, f.name


def test_stage_parameters_come_from_the_config():
    c = ReconstructionConfig(voxel_size=0.02, trunc_voxels=4.0, max_depth=2.0, weight_cap=50.0,
                             memory_budget_gib=1.5, seed=7, mlp_iterations=30, mlp_frames=5,
                             mlp_frequencies=6, online_mlp_frames=10,
                             meanshift_merge_distance=0.3, meanshift_bandwidth=0.2)
    t = c.tsdf_params()
    assert (t.voxel_size, t.trunc_voxels, t.max_depth, t.weight_cap) == (0.02, 4.0, 2.0, 50.0)
    assert t.memory_budget_bytes == int(1.5 * 2**30)
    m = c.mlp_params()
    assert (m.offline_iterations, m.offline_frames, m.n_frequencies, m.seed, m.max_depth) == \
        (30, 5, 6, 7, 2.0)
    o = c.online_mlp_params()
    assert (o.all_frames_below, o.recent_frames, o.older_frames) == (10, 2, 8)
    paper = ReconstructionConfig(online_mlp_frames=0).online_mlp_params()
    assert (paper.all_frames_below, paper.recent_frames, paper.older_frames) == (50, 10, 40)
    planes = c.online_plane_params()
    assert planes.grouping.merge_embedding_distance == 0.3
    assert planes.meanshift.bandwidth == 0.2 and planes.grouping.seed == 7
    assert c.airplanes_params().mlp.offline_iterations == 30
