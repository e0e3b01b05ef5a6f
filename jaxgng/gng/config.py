"""Configuration of Fast MS-DBL-GNG: a frozen, hashable dataclass passed as a static argument."""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class GNGConfig:
    """Parameters of Fast MS-DBL-GNG (Siow et al. 2024, sections 3 and 5.3).

    Anything that sets a shape or a loop length lives here, so the config is a static argument
    of the jitted functions: two fits with equal configs share their compiled programs.

    Attributes:
      max_nodes: M, the node capacity; growth stops there (section 3.5).
      n_starts: eta, the number of distributed starting points (section 3.1); the initial map has
        ``2 * n_starts`` nodes.
      n_phases: L, the number of multi-scale learning phases (section 3.2).
      learnings_per_phase: how often each phase's mini-batch is learned (the paper: twice).
      alpha: winner learning rate (eqs. 19, 20).
      beta: neighbour learning rate (eq. 21). Section 3.3 says 0.01, section 5.3 says 0.1; we use
        0.01, the value of section 3.3 and of the authors' earlier DBL-GNG code, which also gave
        the lower quantization error here (docs/algorithm.md, "beta").
      delta: error discount applied to every node after each update (eq. 28).
      rho: error reduction of the two nodes a new node is inserted between (eq. 35).
      growth_percentile: p of eq. 30, in percent: nodes whose error exceeds this percentile of the
        active nodes' errors are counted to give the number of nodes to insert.
      prune_probability: chance per update of deleting the nodes that won no point (eq. 29).
      eps: the epsilon of eq. 25 that keeps the averaged deltas finite.
      node_error: what eq. 19 adds to the winner's error for each point: ``"distance"``,
        ``alpha * sqrt(d^2 + error_eps)`` (the default, with ``error_eps = 0``: ``alpha * d``),
        or ``"squared"``, ``alpha * d^2`` as the paper prints it (d^2 the squared distance of
        eq. 16). The distance gave the lower quantization error on every real frame measured
        (2026-12-15, commit a87b26f, the 2-core CPU VM; ``experiments/studies/core_choices.py``;
        docs/algorithm.md, "Node error").
      error_eps: with ``node_error="distance"``, added to d^2 under the square root; 1e-4 is
        the authors' 2-D DBL-GNG code (and jaxgng 0.1.0); unused with ``"squared"``.
      spare_new_nodes: whether the nodes inserted by the latest growth are exempt from the
        next inactive-node deletion (eq. 29). The paper has no exemption; it lowers QE by
        about 0.2 % with the distance error (5 seeds, 11 clouds: docs/algorithm.md).
      min_batch_ratio: a mini-batch holding fewer than ``min_batch_ratio`` points per node is
        not learned (nor the update and growth after it). Eq. 26 replaces all edges by the
        batch's winner pairs, so a batch of fewer points than nodes leaves most nodes isolated
        and eq. 27 deletes them: on a small cloud the first phases of every epoch cut the map
        back by half (docs/algorithm.md, "Small clouds"). Phase 1 holds ``D / 2^L`` points,
        so with the defaults nothing is skipped on clouds of more than ``64 M`` points. 0
        learns every batch, as the paper does.
      neighbour_rank: rank (0-based, the start point itself is rank 0) of the point that becomes
        the second node of each starting pair: 2 is the paper's "third closest" (eq. 10).
      max_epochs: upper bound on the passes over the L phases; learning stops at the end of the
        first epoch whose final node count reaches ``max_nodes`` (section 5.4).
      chunk_size: points per chunk of the winner search; bounds memory to
        ``chunk_size * max_nodes`` distances whatever the cloud size.
      candidates: the winners of a chunk are searched among this many nodes near the chunk's
        box (rounded up to whole blocks of ``winners.NODE_BLOCK`` nodes) and proved exact,
        falling back to the full search where the proof fails (``winners.two_nearest_block``);
        the maps are those of the full search whatever the number, which only sets the speed.
        0 always searches all nodes. None (the default) takes what was fastest where measured
        (``learning.search_candidates``): 64 for clouds of at least 32 points per node, 96 for
        sparser ones, 128 where ``max_nodes`` exceeds 2048.
      max_points: the most points a fit learns from. A cloud holding more valid points is
        fitted on a uniform random sample of ``max_points`` of them (without replacement,
        drawn on the host from the fit's key, kept in input order): the initialisation and
        every epoch learn that sample (``fitting.sample_cloud``). A departure from the paper,
        which learns every point: beyond about a million points a 2000-node map's
        quantization error barely changes while the time grows with the cloud, so the time
        stops growing there (docs/algorithm.md, "Large clouds", measured on 0.3M-10M points).
        The default, ``1_310_720``, is a size bucket (``scale.bucket_length``): a sampled
        cloud reuses the programs compiled for a cloud of 1.05M-1.31M points, and every cloud
        up to it (a 7-Scenes frame, the fused RedKitchen cloud) is fitted as before, bit for
        bit. ``None`` learns every point of any cloud, as the paper does.
    """

    max_nodes: int = 2000
    n_starts: int = 50
    n_phases: int = 6
    learnings_per_phase: int = 2
    alpha: float = 0.5
    beta: float = 0.01
    delta: float = 0.5
    rho: float = 0.5
    growth_percentile: float = 85.0
    prune_probability: float = 0.1
    eps: float = 1e-4
    node_error: str = "distance"
    error_eps: float = 0.0
    spare_new_nodes: bool = False
    min_batch_ratio: float = 1.0
    neighbour_rank: int = 2
    max_epochs: int = 8
    chunk_size: int = 256
    candidates: int | None = None
    max_points: int | None = 1_310_720

    def __post_init__(self):
        ints = (
            "max_nodes",
            "n_starts",
            "n_phases",
            "learnings_per_phase",
            "neighbour_rank",
            "max_epochs",
            "chunk_size",
        )
        for name in ints:
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"GNGConfig.{name} must be a positive int; got {value!r}")
        if 2 * self.n_starts > self.max_nodes:
            raise ValueError(
                f"GNGConfig: 2 * n_starts ({2 * self.n_starts}) initial nodes exceed max_nodes "
                f"({self.max_nodes}); lower n_starts or raise max_nodes"
            )
        if self.candidates is not None and (
            not isinstance(self.candidates, int)
            or isinstance(self.candidates, bool)
            or self.candidates < 0
        ):
            raise ValueError(
                "GNGConfig.candidates must be None (chosen by the cloud's size) or an int >= 0 "
                f"(0: the full search); got {self.candidates!r}"
            )
        if self.max_points is not None and (
            not isinstance(self.max_points, int)
            or isinstance(self.max_points, bool)
            or self.max_points < self.min_points
        ):
            raise ValueError(
                "GNGConfig.max_points must be None (learn every point) or an int >= "
                f"n_starts * 2^n_phases = {self.min_points} (the fewest points a fit needs); "
                f"got {self.max_points!r}"
            )
        if self.neighbour_rank < 1:
            raise ValueError("GNGConfig.neighbour_rank must be >= 1 (rank 0 is the start itself)")
        for name in ("alpha", "beta", "delta", "rho", "prune_probability"):
            value = getattr(self, name)
            if not 0.0 <= float(value) <= 1.0:
                raise ValueError(f"GNGConfig.{name} must lie in [0, 1]; got {value!r}")
        if not 1.0 < float(self.growth_percentile) < 100.0:
            # Values up to 1 are almost surely the paper's fraction p = 0.85 given as a fraction.
            raise ValueError(
                "GNGConfig.growth_percentile is in percent, in (1, 100) (85 is the paper's "
                f"p = 0.85); got {self.growth_percentile!r}"
            )
        if self.eps <= 0 or self.error_eps < 0:
            raise ValueError("GNGConfig.eps must be > 0 and error_eps >= 0")
        if self.node_error not in ("squared", "distance"):
            raise ValueError(
                'GNGConfig.node_error must be "squared" (eq. 19, alpha * d^2) or "distance" '
                f"(alpha * sqrt(d^2 + error_eps)); got {self.node_error!r}"
            )
        if not isinstance(self.spare_new_nodes, bool):
            raise TypeError(
                f"GNGConfig.spare_new_nodes must be a bool; got {self.spare_new_nodes!r}"
            )
        if not float(self.min_batch_ratio) >= 0.0:
            raise ValueError(
                f"GNGConfig.min_batch_ratio must be >= 0; got {self.min_batch_ratio!r}"
            )

    @property
    def group_count(self) -> int:
        """2^L: the groups each starting region is split into (Alg. 2)."""
        return 2**self.n_phases

    @property
    def min_points(self) -> int:
        """The fewest valid points a cloud needs: every phase gets >= 1 point per region."""
        return self.n_starts * self.group_count
