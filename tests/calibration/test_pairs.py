"""jaxgng.calibration.pairs: the pairwise registrations of colourless cameras (build_map on
xyz-only clouds and maps)."""

import numpy as np
import pytest

from jaxgng import registration as reg
from jaxgng.scenes.synthetic import room_cloud
from tests.helpers import FIT_POINTS, pose_errors, rigid


@pytest.mark.xdist_group("default_fit_50k")  # the group of tests/registration/test_pipeline.py
def test_build_map_places_xyz_only_cameras(room_maps):
    """build_map on colourless clouds and maps (given, so nothing is fitted here)."""
    from jaxgng.calibration.build import build_map

    truth = rigid(40.0, [0, 0, 1], [0.3, -0.2, 0.1])  # camera 1 -> camera 0
    inverse = np.linalg.inv(truth)
    clouds = [room_cloud(FIT_POINTS, seed=seed)[:, :3] for seed in (1, 2)]
    clouds[1] = reg.transform_points(clouds[1], inverse).astype(np.float32)
    nodes = [room_maps[0][:, :3], reg.transform_points(room_maps[1][:, :3], inverse)]
    maps = [(n.astype(np.float32), np.zeros((0, 2), np.int32)) for n in nodes]
    result = build_map(clouds, seed=0, maps=maps, workers=1)
    assert result.connected == [True, True]
    rotation_error, translation_error = pose_errors(result.poses[1], truth)
    assert rotation_error < 1.0 and translation_error < 0.01, (rotation_error, translation_error)
    assert result.merged_cloud.shape[1] == 3 and result.merged_nodes.shape[1] == 3
