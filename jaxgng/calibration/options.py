"""The options of multi-camera map building: a frozen, validated ``MapOptions`` with presets.

``build_map(clouds, seed=0)`` is the simple call; everything that chooses *how* (the strategy,
the maps, the registrations, the dense stage, the execution) is one hashable ``MapOptions``,
like ``GNGConfig`` for the maps. The baselines of Table 7 are named presets.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxgng._util.renamed import renamed_fields, warn_renamed
from jaxgng.calibration.candidates import VerificationConfig
from jaxgng.calibration.greedy import SCORES
from jaxgng.calibration.joint import JointConfig
from jaxgng.gng.config import GNGConfig
from jaxgng.registration import GLOBAL_METHODS

REFINES = ("verified", "joint", "cycles", "greedy", "posegraph")
REPRESENTATIONS = ("gng", "voxel")
POOLS = ("thread", "process")


@renamed_fields(_RENAMED := {"min_colour_agreement": "min_color_agreement"})
@dataclasses.dataclass(frozen=True)
class MapOptions:
    """Options of ``build_map``, grouped by what they choose. Frozen and validated.

    The strategy:
      refine: ``"verified"`` (default: pose candidates per pair checked densely against free
        space, the cameras placed by a search that leaves ambiguous ones unplaced, then the
        joint dense refinement), ``"joint"`` (cycle-checked poses, then the joint dense
        refinement), ``"cycles"`` (cycle-checked poses, then a pose graph over the registrations
        they agree with), ``"greedy"`` (the paper's merging alone) or ``"posegraph"`` (greedy,
        then a pose graph over the merges and every accepted single-camera registration, both
        directions).
      reference: the camera whose frame the poses are in: an index, or ``"largest"``
        (default): the lowest camera of the largest group the registrations connect (for
        ``"verified"``, by acceptable pair candidates; otherwise by the greedy merging).

    The maps (section 4.2):
      config: the ``GNGConfig`` of the per-camera maps.
      voxel_size: the voxel edge (metres) the clouds are averaged at before fitting (the
        paper's 0.01), also that of the merged cloud.
      representation: ``"gng"`` (the maps) or ``"voxel"`` (the voxel clouds themselves: the
        voxel-only baseline).

    The pairwise registrations and the greedy merging:
      method: a global registration method of ``jaxgng.registration.GLOBAL_METHODS``
        (``"ransac"``, ``"open3d_ransac"`` or ``"fgr"``).
      icp: fine-tune every greedy merge with Colored ICP on the two merged maps.
      max_rounds: stop merging after this many rounds (None: C - 1, the most needed).
      score: what ranks a group's accepted matches: ``"color_fitness"`` (default: the fraction
        of source nodes matched within the evaluation distance *and* in colour, after the
        refinement), ``"fitness"`` (the same without the colour test) or ``"ransac_fitness"``
        (the paper: RANSAC's inliers over the source nodes, before the refinement).
      min_color_agreement: accept a registration only when at least this fraction of its
        geometric inliers also match in colour; 0 (default) turns the check off.

    The dense stage:
      fine_voxel: the voxel edge (metres) of the clouds the dense refinements and the per-camera
        overlap work on; 0 uses the ``voxel_size`` clouds.
      joint: the ``JointConfig`` of the joint dense refinement (``"verified"``, ``"joint"``).
      verification: the ``VerificationConfig`` of ``refine="verified"``: candidates per pair,
        the dense checks' thresholds, the placement search
        (``jaxgng.calibration.candidates``).
      pair_hypotheses: distinct RANSAC hypotheses kept per pair of cameras for the cycle check
        (``refine="cycles"`` / ``"joint"``): the registration and up to ``pair_hypotheses - 1``
        lower-ranked ones (``register_fn.hypotheses``; the default registration's needs
        ``jaxgng.registration.register_hypotheses``). 1 (default): the registrations alone.
      cycle_rotation, cycle_translation: degrees and metres within which two paths around a
        cycle of cameras agree (``jaxgng.calibration.cycles``).
      cycle_near_miss: a registration that failed the verdict but matched at least this
        fraction of its source nodes is a near miss; two near misses of a camera that agree
        around a cycle, with no accepted registration against them, place it (0.2; above 1:
        only accepted registrations place a camera).
      final_icp: after everything, Colored ICP of every camera's ``fine_voxel`` cloud against
        all the others' (``refine_dense``, camera by camera; greedy and pose graph).

    Execution (results do not depend on these):
      workers: pairwise registrations at once (None: the CPU cores this process may use).
      pool: ``"thread"`` or ``"process"`` (spawned workers; ``register_fn`` must pickle).
    """

    refine: str = "verified"
    reference: int | str = "largest"
    config: GNGConfig = GNGConfig()  # noqa: RUF009 (frozen, hashable)
    voxel_size: float = 0.01
    representation: str = "gng"
    method: str = "ransac"
    icp: bool = True
    max_rounds: int | None = None
    score: str = "color_fitness"
    min_color_agreement: float = 0.0
    fine_voxel: float = 0.02
    joint: JointConfig = JointConfig()  # noqa: RUF009 (frozen, hashable)
    verification: VerificationConfig = VerificationConfig()  # noqa: RUF009 (frozen, hashable)
    pair_hypotheses: int = 1
    cycle_rotation: float = 5.0
    cycle_translation: float = 0.2
    cycle_near_miss: float = 0.2
    final_icp: bool = False
    workers: int | None = None
    pool: str = "thread"

    def __post_init__(self):
        if self.score == "colour_fitness":  # the old spelling of the default
            warn_renamed('score="colour_fitness"', 'score="color_fitness"', stacklevel=4)
            object.__setattr__(self, "score", "color_fitness")
        choices = (
            ("refine", REFINES),
            ("representation", REPRESENTATIONS),
            ("method", tuple(GLOBAL_METHODS)),
            ("score", SCORES),
            ("pool", POOLS),
        )
        for name, allowed in choices:
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {allowed}; got {getattr(self, name)!r}")
        if not isinstance(self.config, GNGConfig):
            raise TypeError(f"config must be a jaxgng.GNGConfig; got {type(self.config).__name__}")
        if not isinstance(self.verification, VerificationConfig):
            raise TypeError(
                "verification must be a jaxgng.calibration.candidates.VerificationConfig; got "
                f"{self.verification!r}"
            )
        if not isinstance(self.joint, JointConfig):
            raise TypeError(
                f"joint must be a jaxgng.calibration.joint.JointConfig; got {self.joint!r}"
            )
        for name in ("voxel_size", "fine_voxel"):
            value = getattr(self, name)
            if not (
                isinstance(value, (int, float))
                and not isinstance(value, bool)
                and np.isfinite(value)
                and value >= 0
            ):
                raise ValueError(f"{name} must be a number >= 0 (0: no averaging); got {value!r}")
        for name in ("cycle_rotation", "cycle_translation"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number; got {value!r}")
        value = self.cycle_near_miss
        if not (isinstance(value, (int, float)) and not isinstance(value, bool) and value >= 0):
            raise ValueError(f"cycle_near_miss must be a number >= 0; got {value!r}")
        if not 0.0 <= float(self.min_color_agreement) <= 1.0:
            raise ValueError(
                f"min_color_agreement must lie in [0, 1]; got {self.min_color_agreement!r}"
            )
        if self.max_rounds is not None and not (
            isinstance(self.max_rounds, (int, np.integer))
            and not isinstance(self.max_rounds, bool)
            and self.max_rounds >= 0
        ):
            raise ValueError(f"max_rounds must be an int >= 0 or None; got {self.max_rounds!r}")
        if not (
            isinstance(self.pair_hypotheses, (int, np.integer))
            and not isinstance(self.pair_hypotheses, bool)
            and self.pair_hypotheses >= 1
        ):
            raise ValueError(f"pair_hypotheses must be an int >= 1; got {self.pair_hypotheses!r}")
        _check_reference_type(self.reference)
        _check_workers_type(self.workers)

    @classmethod
    def paper(cls, **changes) -> MapOptions:
        """The paper's method: GNG maps, RANSAC, greedy merging with Colored ICP."""
        return cls(refine="greedy", **changes)

    @classmethod
    def posegraph(cls, **changes) -> MapOptions:
        """Greedy merging, then the pose graph over every accepted registration."""
        return cls(refine="posegraph", **changes)

    @classmethod
    def fgr_baseline(cls, **changes) -> MapOptions:
        """Table 7's FGR baseline: the maps, Fast Global Registration, greedy merging."""
        return cls(refine="greedy", method="fgr", **changes)

    @classmethod
    def voxel_baseline(cls, voxel_size: float = 0.03, **changes) -> MapOptions:
        """Table 7's voxel-only baseline: the voxel clouds themselves, RANSAC, greedy merging."""
        return cls(refine="greedy", representation="voxel", voxel_size=voxel_size, **changes)


OPTION_NAMES = tuple(field.name for field in dataclasses.fields(MapOptions))


def resolve_options(options, changes) -> MapOptions:
    if options is None:
        options = MapOptions()
    elif not isinstance(options, MapOptions):
        raise TypeError(f"options must be a jaxgng.MapOptions; got {options!r}")
    unknown = sorted(set(changes) - set(OPTION_NAMES) - set(_RENAMED))
    if unknown:
        raise TypeError(
            f"build_map got unknown options {unknown}; MapOptions fields are {list(OPTION_NAMES)}"
        )
    return dataclasses.replace(options, **changes) if changes else options


def _check_reference_type(reference) -> None:
    if isinstance(reference, str):
        if reference != "largest":
            raise ValueError(f'reference must be a camera index or "largest"; got {reference!r}')
        return
    if not isinstance(reference, (int, np.integer)) or isinstance(reference, bool):
        raise TypeError(
            f'reference must be a camera index (int) or "largest"; got {type(reference).__name__}'
        )


def _check_workers_type(workers) -> None:
    if workers is None:
        return
    if not isinstance(workers, (int, np.integer)) or isinstance(workers, bool):
        raise TypeError(
            f"workers must be a positive int (1: one pair at a time) or None; got "
            f"{type(workers).__name__}"
        )
    if workers < 1:
        raise ValueError(f"workers must be >= 1 (1: one pair at a time); got {workers}")
