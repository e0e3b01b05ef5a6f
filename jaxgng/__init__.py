"""jaxgng: Fast MS-DBL-GNG topological maps of point clouds in JAX.

The core (this namespace) imports without Open3D; registration and I/O load it on first use.
Every entry point that takes a cloud also takes an ``open3d.geometry.PointCloud``.
"""

from jaxgng._compile.buckets import bucket_length, count_compilations
from jaxgng._compile.cache import enable_default as _enable_cache
from jaxgng._moved import install as _serve_old_paths
from jaxgng.analysis.assign import assign, nearest_distances, quantization_error
from jaxgng.analysis.segments import clusters, segment_colors
from jaxgng.analysis.walkable import WalkableArea, floor_frame, walkable_area
from jaxgng.calibration import MapOptions, MultiViewResult, build_map
from jaxgng.gng.cameras import camera_mesh
from jaxgng.gng.config import GNGConfig
from jaxgng.gng.distributed import fit_batch_distributed, initialize_distributed
from jaxgng.gng.fitting import FitInfo, fit, fit_batch, pad_clouds, prepare_points
from jaxgng.gng.learning import Accumulators, grow, growth_count, learn, update
from jaxgng.gng.state import GNGState, export_graph, select
from jaxgng.io import (
    Intrinsics,
    load_map,
    read_cloud,
    read_rgbd_frame,
    save_map,
    write_exports,
)
from jaxgng.registration import (
    RegistrationConfig,
    RegistrationResult,
    estimate_normals_and_features,
    refine_colored_icp,
    register,
    register_hypotheses,
    register_voxel,
)
from jaxgng.viz.open3d_graph import to_open3d

__version__ = "0.1.0"

_serve_old_paths()  # jaxgng.multiview and the other paths before the packages (jaxgng/_moved.py)
compilation_cache_dir = _enable_cache()  # None when off; see jaxgng/_compile/cache.py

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
