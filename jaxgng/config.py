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
      error_eps: added to the squared distance before the square root of the node error,
        ``alpha * sqrt(d2 + error_eps)`` (as in the authors' DBL-GNG code).
      neighbour_rank: rank (0-based, the start point itself is rank 0) of the point that becomes
        the second node of each starting pair: 2 is the paper's "third closest" (eq. 10).
      max_epochs: upper bound on the passes over the L phases; learning stops at the end of the
        first epoch whose final node count reaches ``max_nodes`` (section 5.4).
      chunk_size: points per chunk of the winner search; bounds memory to
        ``chunk_size * max_nodes`` distances whatever the cloud size.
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
    error_eps: float = 1e-4
    neighbour_rank: int = 2
    max_epochs: int = 8
    chunk_size: int = 1024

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
        if self.max_nodes > 2048:
            # Winner search packs the node index into the 11 low bits of a 32-bit key.
            raise ValueError(f"GNGConfig.max_nodes must be at most 2048; got {self.max_nodes}")
        if 2 * self.n_starts > self.max_nodes:
            raise ValueError(
                f"GNGConfig: 2 * n_starts ({2 * self.n_starts}) initial nodes exceed max_nodes "
                f"({self.max_nodes}); lower n_starts or raise max_nodes"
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

    @property
    def group_count(self) -> int:
        """2^L: the groups each starting region is split into (Alg. 2)."""
        return 2**self.n_phases

    @property
    def min_points(self) -> int:
        """The fewest valid points a cloud needs: every phase gets >= 1 point per region."""
        return self.n_starts * self.group_count
