"""Options of pairwise registration: a frozen, validated dataclass, and the named presets.

``register(source, target, seed=0)`` needs none of it; ``config=RegistrationConfig(...)`` or a
preset name (``"paper"``, ``"fgr"``, ``"voxel"``) changes what runs.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from jaxgng.registration.global_stage import GLOBAL_METHODS, RANSAC_DISTANCE
from jaxgng.registration.local_stage import ICP_SCALES, LAMBDA_GEOMETRIC, REFINEMENT, REFINEMENTS


@dataclasses.dataclass(frozen=True)
class RegistrationConfig:
    """Options of ``register`` / ``register_hypotheses`` (docs/registration.md).

    Distances are in node spacings (the larger median nearest-node distance of the two inputs),
    so one config fits 2000-node maps (spacing ~4 cm) and 1 cm voxel clouds alike.

    Attributes:
      method: the global stage: ``"ransac"`` (ours, seeded, thread-independent),
        ``"open3d_ransac"`` (Open3D's, on one thread) or ``"fgr"`` (Fast Global Registration).
      refinement: the local stage: ``"gicp_colored_icp"`` (Generalized ICP, then the paper's
        Colored ICP), ``"colored_icp"`` (the paper's alone), ``"gicp"`` or ``"point_to_plane"``.
        On xyz-only points the default runs Generalized ICP alone, and ``"colored_icp"`` is
        refused.
      refine: run the refinement (False: the global estimate, judged the same way).

      normal_neighbours: nodes per normal (30 in the paper).
      feature_neighbours: nodes per FPFH (50 in the paper).
      color_weight: factor on the rgb appended to the FPFH features (0: inert).
      mutual: keep only mutually nearest feature matches.

      max_iterations: RANSAC's most iterations (100,000).
      confidence: RANSAC's stopping confidence (0.999).
      ransac_distance: the RANSAC / FGR inlier distance, in spacings.

      icp_scales: ICP correspondence distances in spacings, coarse to fine.
      icp_iterations: ICP iterations per stage and scale (100, the paper).
      lambda_geometric: Colored ICP's weight of the geometric term (1 - weight of colour).

      spacing: override the measured spacing (same units as the points); None measures it.
      voxel_size: 0 registers the points as given (the maps); > 0 voxel-averages both inputs
        at this edge first (the voxel-only baseline of Table 6, at 0.01 m).
      threads: Open3D threads during a call; 1 makes results bit-identical for a seed, None
        leaves Open3D's setting (faster on many cores, last-bit differences).

      distinct_angle_deg, distinct_shift: ``register_hypotheses`` returns poses that differ
        pairwise by more than this rotation (degrees) or move the source's centroid apart by
        more than this many spacings.
    """

    method: str = "ransac"
    refinement: str = REFINEMENT
    refine: bool = True
    normal_neighbours: int = 30
    feature_neighbours: int = 50
    color_weight: float = 0.0
    mutual: bool = False
    max_iterations: int = 100_000
    confidence: float = 0.999
    ransac_distance: float = RANSAC_DISTANCE
    icp_scales: tuple = ICP_SCALES
    icp_iterations: int = 100
    lambda_geometric: float = LAMBDA_GEOMETRIC
    spacing: float | None = None
    voxel_size: float = 0.0
    threads: int | None = 1
    distinct_angle_deg: float = 5.0
    distinct_shift: float = 5.0

    def __post_init__(self):
        if self.method not in GLOBAL_METHODS:  # the table, read when the config is made
            raise ValueError(f"method must be one of {tuple(GLOBAL_METHODS)}; got {self.method!r}")
        if self.refinement not in REFINEMENTS:
            raise ValueError(f"refinement must be one of {REFINEMENTS}; got {self.refinement!r}")
        for name in ("refine", "mutual"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise TypeError(f"{name} must be True or False; got {getattr(self, name)!r}")
        minimum = {"normal_neighbours": 3, "feature_neighbours": 3}
        for name in ("normal_neighbours", "feature_neighbours", "max_iterations", "icp_iterations"):
            value = getattr(self, name)
            low = minimum.get(name, 1)
            if not _is_int(value) or value < low:
                raise ValueError(f"{name} must be an integer >= {low}; got {value!r}")
        if not (_is_number(self.confidence) and 0.0 < self.confidence < 1.0):
            raise ValueError(f"confidence must lie in (0, 1); got {self.confidence!r}")
        for name, low, strict in (
            ("color_weight", 0.0, False),
            ("ransac_distance", 0.0, True),
            ("voxel_size", 0.0, False),
            ("distinct_angle_deg", 0.0, True),
            ("distinct_shift", 0.0, False),
        ):
            value = getattr(self, name)
            if not (_is_number(value) and (value > low if strict else value >= low)):
                relation = ">" if strict else ">="
                raise ValueError(
                    f"{name} must be a finite number {relation} {low:g}; got {value!r}"
                )
        if not (_is_number(self.lambda_geometric) and 0.0 <= self.lambda_geometric <= 1.0):
            raise ValueError(f"lambda_geometric must lie in [0, 1]; got {self.lambda_geometric!r}")
        scales = self.icp_scales
        if isinstance(scales, (int, float)) or not scales:
            raise ValueError(f"icp_scales must be a non-empty sequence of spacings; got {scales!r}")
        scales = tuple(float(s) for s in scales)
        if not all(math.isfinite(s) and s > 0 for s in scales):
            raise ValueError(f"icp_scales must be positive spacings; got {self.icp_scales!r}")
        object.__setattr__(self, "icp_scales", scales)  # a tuple keeps the config hashable
        if self.spacing is not None and not (_is_number(self.spacing) and self.spacing > 0):
            raise ValueError(f"spacing must be a positive number or None; got {self.spacing!r}")
        if self.threads is not None and (not _is_int(self.threads) or self.threads < 1):
            raise ValueError(f"threads must be a positive integer or None; got {self.threads!r}")

    @classmethod
    def preset(cls, name: str) -> RegistrationConfig:
        """A named preset (``PRESETS``): ``"default"``, ``"paper"``, ``"fgr"`` or ``"voxel"``."""
        if name not in PRESETS:
            raise ValueError(
                f"unknown registration preset {name!r}; choose one of {tuple(PRESETS)}"
            )
        return PRESETS[name]


def _is_int(value) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def _is_number(value) -> bool:
    return (
        isinstance(value, (int, float, np.integer, np.floating))
        and not isinstance(value, (bool, np.bool_))
        and math.isfinite(value)
    )


PRESETS = {
    # the library's pipeline: our RANSAC, Generalized ICP, then Colored ICP
    "default": RegistrationConfig(),
    # section 4.1 as the paper states it: RANSAC on FPFH, then Colored ICP alone
    "paper": RegistrationConfig(refinement="colored_icp"),
    # the FGR baseline of Tables 6-7: Fast Global Registration on the same features
    "fgr": RegistrationConfig(method="fgr"),
    # the voxel-only baseline of Table 6: the 0.01 m voxel clouds instead of the maps
    "voxel": RegistrationConfig(voxel_size=0.01),
}


def resolve_config(config, options: dict, caller: str = "register") -> RegistrationConfig:
    """A ``RegistrationConfig`` from ``config`` (None, a preset name or a config) with the
    keyword ``options`` (field names, the old keyword arguments of ``register``) replacing its
    fields."""
    if config is None:
        config = RegistrationConfig()
    elif isinstance(config, str):
        config = RegistrationConfig.preset(config)
    elif not isinstance(config, RegistrationConfig):
        raise TypeError(
            f"config must be a RegistrationConfig, a preset name {tuple(PRESETS)} or None; got "
            f"{type(config).__name__}"
        )
    fields = {field.name for field in dataclasses.fields(RegistrationConfig)}
    unknown = sorted(set(options) - fields)
    if unknown:
        raise TypeError(
            f"{caller}() got unknown option(s) {unknown}; the options are the fields of "
            f"RegistrationConfig: {sorted(fields)}"
        )
    return dataclasses.replace(config, **options) if options else config
