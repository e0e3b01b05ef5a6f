"""jaxgng: Fast MS-DBL-GNG topological maps of point clouds in JAX.

The core (this namespace) imports without Open3D; registration and I/O load it on first use.
Every entry point that takes a cloud also takes an ``open3d.geometry.PointCloud``.
"""

from jaxgng._open3d import to_open3d
from jaxgng.assignment import assign
from jaxgng.cache import enable_default as _enable_cache
from jaxgng.config import GNGConfig
from jaxgng.fitting import FitInfo, fit, fit_batch, pad_clouds, prepare_points
from jaxgng.io import (
    Intrinsics,
    load_map,
    read_cloud,
    read_rgbd_frame,
    save_map,
    write_exports,
)
from jaxgng.learning import Accumulators, grow, growth_count, learn, update
from jaxgng.multiview import MapOptions, MultiViewResult, build_map
from jaxgng.nearest import nearest_distances, quantization_error
from jaxgng.registration import (
    RegistrationConfig,
    RegistrationResult,
    estimate_normals_and_features,
    refine_colored_icp,
    register,
    register_hypotheses,
    register_voxel,
)
from jaxgng.scale import (
    bucket_length,
    camera_mesh,
    count_compilations,
    fit_batch_distributed,
    initialize_distributed,
)
from jaxgng.segments import clusters, segment_colors
from jaxgng.state import GNGState, export_graph, select
from jaxgng.walkable import WalkableArea, floor_frame, walkable_area

__version__ = "0.1.0"

compilation_cache_dir = _enable_cache()  # None when off; see jaxgng/cache.py

__all__ = [
    "Accumulators",
    "Intrinsics",
    "MapOptions",
    "MultiViewResult",
    "WalkableArea",
    "assign",
    "clusters",
    "segment_colors",
    "to_open3d",
    "bucket_length",
    "build_map",
    "camera_mesh",
    "count_compilations",
    "fit_batch_distributed",
    "initialize_distributed",
    "walkable_area",
    "floor_frame",
    "write_exports",
    "RegistrationConfig",
    "RegistrationResult",
    "estimate_normals_and_features",
    "load_map",
    "read_cloud",
    "read_rgbd_frame",
    "refine_colored_icp",
    "register",
    "register_hypotheses",
    "register_voxel",
    "save_map",
    "FitInfo",
    "GNGConfig",
    "GNGState",
    "export_graph",
    "fit",
    "fit_batch",
    "grow",
    "growth_count",
    "learn",
    "nearest_distances",
    "pad_clouds",
    "prepare_points",
    "quantization_error",
    "select",
    "update",
]
