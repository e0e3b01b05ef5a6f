"""The paper's comparison methods (Tables 4 and 5), with the conventions of ``jaxgng.fit``.

GNG baselines return a ``jaxgng.GNGState`` (fixed capacity, active mask, symmetric edges), so
``jaxgng.export_graph`` and ``jaxgng.quantization_error`` serve them all; the downsamplers
return point arrays. Open3D is loaded only when a downsampler runs.
"""

from jaxgng.baselines._common import BaselineInfo
from jaxgng.baselines.dbl import dbl_gng
from jaxgng.baselines.downsample import (
    Downsampled,
    octree_downsample,
    octree_to_count,
    voxel_downsample,
    voxel_to_count,
)
from jaxgng.baselines.fast_ms_bl import fast_ms_bl_gng
from jaxgng.baselines.fcm_bl import FCMBLGNGConfig, fcm_bl_gng
from jaxgng.baselines.ms_bl import BatchGNGConfig, ms_bl_gng
from jaxgng.baselines.standard import StandardGNGConfig, standard_gng

__all__ = [
    "BaselineInfo",
    "BatchGNGConfig",
    "Downsampled",
    "FCMBLGNGConfig",
    "StandardGNGConfig",
    "dbl_gng",
    "fast_ms_bl_gng",
    "fcm_bl_gng",
    "ms_bl_gng",
    "octree_downsample",
    "octree_to_count",
    "standard_gng",
    "voxel_downsample",
    "voxel_to_count",
]
