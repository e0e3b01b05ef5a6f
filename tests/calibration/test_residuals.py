"""jaxgng.calibration.residuals: what a calibration can be trusted for: the residuals and
overlaps that calibration.png draws."""

import math

import numpy as np
import pytest

from jaxgng.calibration.residuals import calibration_residuals
from tests.helpers import truth_result


def test_residuals_are_small_for_true_poses_and_show_a_5_cm_error(scene):
    result = truth_result(scene)
    good = calibration_residuals(result, scene["clouds"])
    assert all(r < 0.008 for r in good.residual_m), good.residual_m
    assert (
        np.allclose(np.diag(good.overlap), 1) and (good.overlap[~np.eye(4, dtype=bool)] > 0.3).all()
    )

    shifted = [p.copy() for p in result.poses]
    shifted[2][:3, 3] += 0.05 * np.array([1.0, 1.0, 1.0]) / math.sqrt(3)  # camera 2, 5 cm off
    bad = calibration_residuals(truth_result(scene, shifted), scene["clouds"])
    others = [bad.residual_m[c] for c in (0, 1, 3)]
    assert bad.residual_m[2] > 0.015 and bad.residual_m[2] > 3 * max(others), bad.residual_m
    # per point: camera 2's points lie a few cm from the others' surfaces
    seen = bad.distance[2][np.isfinite(bad.distance[2])]
    assert np.percentile(seen, 75) > 0.025

    # a camera not placed has no points, NaN overlaps, no residual
    missing = [result.poses[0], result.poses[1], None, result.poses[3]]
    partial = calibration_residuals(truth_result(scene, missing), scene["clouds"])
    assert partial.points[2] is None and partial.residual_m[2] is None
    assert np.isnan(partial.overlap[2]).all() and np.isnan(partial.overlap[:, 2]).all()
    # without clouds it compares the map nodes
    coarse = calibration_residuals(result)
    assert all(r < 0.03 for r in coarse.residual_m), coarse.residual_m
    with pytest.raises(ValueError, match="one cloud per camera"):
        calibration_residuals(result, scene["clouds"][:2])
