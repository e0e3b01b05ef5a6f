"""Pairwise registration of maps or clouds (section 4.1), independent of the GNG core.

Modules: ``inputs`` (checks, Open3D conversion), ``features`` (normals, FPFH + colour),
``global_stage`` (RANSAC, FGR), ``local_stage`` (ICP variants, the verdict, ``RegistrationResult``),
``config`` (``RegistrationConfig`` and presets), ``pipeline`` (``register`` and its variants).
This namespace re-exports the layer's public names.
"""

from jaxgng._util.open3d import (
    open3d_threads,
)
from jaxgng.registration.config import (
    PRESETS,
    RegistrationConfig,
)
from jaxgng.registration.features import (
    estimate_normals_and_features,
    match_features,
)
from jaxgng.registration.global_stage import (
    GLOBAL_METHODS,
    METHODS,
    RANSAC_DISTANCE,
    GlobalMethod,
    ransac_correspondences,
    ransac_hypotheses,
    refit_on_inliers,
)
from jaxgng.registration.inputs import (
    MIN_POINTS,
    check_cloud,
    node_spacing,
    remove_outliers,
    to_point_cloud,
    transform_points,
    voxel_downsample,
)
from jaxgng.registration.local_stage import (
    EVAL_DISTANCE,
    ICP_SCALES,
    LAMBDA_GEOMETRIC,
    MAX_RMSE,
    MIN_FITNESS,
    MIN_SUPPORT,
    REFINEMENT,
    REFINEMENTS,
    RegistrationResult,
    count_support,
    evaluate,
    judge,
    refine_colored_icp,
)
from jaxgng.registration.pipeline import (
    register,
    register_hypotheses,
    register_voxel,
)

__all__ = [
    "GLOBAL_METHODS",
    "GlobalMethod",
    "EVAL_DISTANCE",
    "ICP_SCALES",
    "LAMBDA_GEOMETRIC",
    "MAX_RMSE",
    "METHODS",
    "MIN_FITNESS",
    "MIN_POINTS",
    "MIN_SUPPORT",
    "PRESETS",
    "RANSAC_DISTANCE",
    "REFINEMENT",
    "REFINEMENTS",
    "RegistrationConfig",
    "RegistrationResult",
    "check_cloud",
    "count_support",
    "estimate_normals_and_features",
    "evaluate",
    "judge",
    "match_features",
    "node_spacing",
    "open3d_threads",
    "ransac_correspondences",
    "ransac_hypotheses",
    "refit_on_inliers",
    "refine_colored_icp",
    "register",
    "register_hypotheses",
    "register_voxel",
    "remove_outliers",
    "to_point_cloud",
    "transform_points",
    "voxel_downsample",
]
