"""The smallest plane is an area (``--min-plane-area``), whatever the voxel size: 3 cm voxels put
1.8 times as many vertices on a surface as the 4 cm default."""

from __future__ import annotations

import numpy as np
import pytest

from core.cli.reconstruct import parse_config
from core.config import ReconstructionConfig
from core.planes.grouping import group_planes
from tests.core.test_grouping import build_mesh, rect


@pytest.mark.parametrize("voxel", [0.04, 0.03])
def test_a_plane_under_the_area_is_dropped_at_either_voxel_size(voxel):
    config = ReconstructionConfig(voxel_size=voxel)
    patches = [rect((0, 0, 0), (2, 0, 0), (0, 2, 0), (0, 0, 1), voxel),
               rect((3, 0, 0.5), (0.32, 0, 0), (0, 0.32, 0), (0, 0, 1), voxel),  # 0.10 m²
               rect((3, 1, 0.8), (0.5, 0, 0), (0, 0.5, 0), (0, 0, 1), voxel)]    # 0.25 m²
    mesh = build_mesh(patches, [0, 1, 2])
    labels = group_planes(mesh["points"], mesh["normals"], mesh["edges"], "geometry",
                          params=config.grouping_params())
    small, large = labels[mesh["part"] == 1], labels[mesh["part"] == 2]
    assert (small == -1).all()
    assert (large >= 0).all() and len(np.unique(large)) == 1
    assert len(np.unique(labels[labels >= 0])) == 2


def test_the_areas_set_ransac_stop_and_the_drop_in_vertices():
    _, config = parse_config(["capture", "--out", "o", "--min-plane-area", "0.32"])
    assert config.min_plane_vertices() == 200 and config.min_plane_vertices(stereo=True) == 356
    params = config.grouping_params(stereo=True)
    assert params.min_inliers == params.min_plane_vertices == 356
    default = ReconstructionConfig()
    assert default.grouping_params().min_plane_vertices == 100  # the paper's, at 4 cm
    assert default.grouping_params(stereo=True).min_plane_vertices == 100  # at 3 cm
    assert ReconstructionConfig(voxel_size=0.08).grouping_params().min_inliers == 25
