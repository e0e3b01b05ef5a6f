"""Multi-camera calibration and map building (section 4.2): joins the GNG core and registration.

Modules: ``options`` (``MapOptions``), ``pairs`` (the all-pairs registration engine every
strategy uses), ``greedy`` (the paper's greedy merging), ``posegraph``, ``cycles``, ``joint``,
``visibility``, ``candidates`` and ``placement`` (the verified strategy), ``residuals``,
``result`` (``MultiViewResult``), ``build`` (``build_map``).
"""

from jaxgng.calibration.build import build_map
from jaxgng.calibration.options import POOLS, REFINES, REPRESENTATIONS, MapOptions
from jaxgng.calibration.pairs import color_fitness, pair_seed
from jaxgng.calibration.pairs import colour_fitness as colour_fitness  # deprecated spelling
from jaxgng.calibration.posegraph import optimise_pose_graph, refine_dense
from jaxgng.calibration.result import MultiViewResult
from jaxgng.registration import METHODS

__all__ = [
    "METHODS",
    "POOLS",
    "REFINES",
    "REPRESENTATIONS",
    "MapOptions",
    "MultiViewResult",
    "build_map",
    "color_fitness",
    "optimise_pose_graph",
    "pair_seed",
    "refine_dense",
]
