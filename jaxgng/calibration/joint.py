"""Joint dense refinement of all camera poses at once (beyond the paper).

After the poses are known to a few degrees / centimetres, every overlapping pair of cameras is
aligned at once on the dense clouds (1-2 cm voxels; the maps find correspondences, the clouds give
accuracy): a Gauss-Newton (Levenberg-Marquardt damped) minimisation of the robust point-to-plane
residuals of all pairs, over the 6 (C - 1) pose unknowns of the non-reference cameras.

Safeguards (a naive camera-by-camera multi-view ICP can drift the whole set away:
/work/shared/notes/joint-refinement.md): all pairs enter one system, the reference stays fixed,
and a step is taken only when the truncated robust cost of *all* pairs falls and their overlap (the
matched points) shrinks by at most ``overlap_loss`` (1 %) of what the distance started with;
otherwise the damping grows and the step is retried.

Convergence (measured on Table 7's registrations; 2026-12-15, commit 74236ce, the 2-core CPU VM):
ICP converges linearly, each step about 0.85-0.9 of the one before, so a fixed 8 steps per distance
stops slambook's cameras that start 5 deg off short of the optimum, and "no matched point lost"
rejects correct steps that lose 20-60 of 30,000 matches at the clouds' edges. So: up to 16 steps per
distance, an extrapolated step (the geometric tail of a shrinking step that keeps its direction)
tried before the plain one, and a distance ends when no camera moves by more than ``min_step``
(1 mm / 1 mrad).

Correspondences: each camera's cloud is held in a KD-tree in its own frame (built once); a step
moves the other cameras' points into it. The normal equations of one step are one jitted JAX
function over the padded correspondences.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxgng._util.curves import host_z_order
from jaxgng._util.geometry import query_in_order, transform_xyz
from jaxgng._util.renamed import renamed_fields


@renamed_fields({"colour_weight": "color_weight", "colour_spread": "color_spread"})
@dataclasses.dataclass(frozen=True)
class JointConfig:
    """Options of ``joint_refine``.

    Attributes:
      distances: correspondence distances (metres), coarse to fine; also the robust loss's scale
        at each stage (Tukey's biweight with ``c = distance``).
      iterations: Gauss-Newton steps per distance at most; a distance ends sooner when a step
        moves no camera by more than ``min_step`` (radians and metres) or no step lowers the cost.
      min_overlap: a pair of cameras is constrained when at least this fraction of the smaller
        cloud's points has a neighbour in the other within the first distance at the start.
      max_points: points per camera that act as sources (an even subsample; all points stay
        targets), bounding the cost of a step.
      normal_neighbours: points in each normal's covariance (and colour gradient's fit).
      loss_scale: Tukey's scale as a fraction of each stage's distance.
      overlap_loss: a step may lose at most this fraction of the matched points the distance
        started with (the drift safeguard; a correct slide loses a few points at cloud edges).
      min_step: a step smaller than this (rotation in radians, translation in metres, every
        camera) ends the distance: the poses have converged.
      color_spread: a pair's colour residual enters a stage only when, at the poses that stage
        starts from, the median absolute deviation of its matched points' intensity differences
        (after the pair's median offset) is at most this: two cameras that see a glossy room
        from opposite sides disagree in colour by more than any misalignment would explain
        (exact-truth ICL-NUIM: 0.004-0.014 for neighbouring views, 0.025-0.08 for opposite
        ones, whose colour pulled the poses 1.5 deg / 5 cm off the truth; 2026-12-20, commit
        ba81167, the 2-core CPU VM).
      noise_power: correspondences are weighted by the inverse of their expected depth noise,
        taken as range ** noise_power of each of the two points from its own camera (2: a
        structured-light sensor, whose depth noise grows as the square of the range; 0: all
        alike). The weights are normalised to a median of 1.
      color_weight: the weight (1 - lambda of Colored ICP, Park et al. 2017) of the colour
        residual, the intensity difference along the target's tangent plane; 0 turns colour off
        (clouds without rgb never use it).
    """

    distances: tuple = (0.08, 0.04, 0.02)
    iterations: int = 16
    min_overlap: float = 0.05
    max_points: int = 6000
    normal_neighbours: int = 16
    color_weight: float = 0.032
    loss_scale: float = 1.0
    overlap_loss: float = 0.01
    min_step: float = 1e-3
    color_spread: float = 0.02
    noise_power: float = 0.0

    def __post_init__(self):
        distances = tuple(float(d) for d in self.distances)
        if not distances or not all(np.isfinite(d) and d > 0 for d in distances):
            raise ValueError(f"JointConfig.distances must be positive metres; got {self.distances}")
        object.__setattr__(self, "distances", distances)
        for name in ("iterations", "max_points", "normal_neighbours"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"JointConfig.{name} must be a positive int; got {value!r}")
        if self.normal_neighbours < 3:
            raise ValueError("JointConfig.normal_neighbours must be >= 3")
        if not 0.0 <= float(self.color_weight) < 1.0:
            raise ValueError(
                f"JointConfig.color_weight must lie in [0, 1); got {self.color_weight}"
            )
        if not 0.0 <= float(self.min_overlap) < 1.0:
            raise ValueError(f"JointConfig.min_overlap must lie in [0, 1); got {self.min_overlap}")
        if not 0.0 <= float(self.overlap_loss) < 1.0:
            raise ValueError(
                f"JointConfig.overlap_loss must lie in [0, 1); got {self.overlap_loss}"
            )
        if not (np.isfinite(self.noise_power) and self.noise_power >= 0.0):
            raise ValueError(f"JointConfig.noise_power must be >= 0; got {self.noise_power}")
        if not float(self.color_spread) >= 0.0:
            raise ValueError(f"JointConfig.color_spread must be >= 0; got {self.color_spread}")
        if not float(self.min_step) >= 0.0:
            raise ValueError(f"JointConfig.min_step must be >= 0; got {self.min_step}")


@renamed_fields({"colour_pairs": "color_pairs"})
@dataclasses.dataclass(frozen=True)
class JointResult:
    """The outcome of ``joint_refine``.

    Attributes:
      poses: per camera f64[4, 4] camera -> reference, or None (as given).
      pairs: the constrained camera pairs ``(i, j)``, i < j.
      overlap: per camera the fraction of its points with a neighbour in another placed camera
        within the finest distance at the final poses (None for an unplaced camera).
      residual: per camera the RMS point-to-plane residual (metres) of its matched points at the
        finest distance, final poses (None when unplaced or unmatched).
      cost: ``(start, end)`` truncated robust cost of all pairs at the finest distance.
      steps: Gauss-Newton steps taken (accepted) and tried.
      color_pairs: the constrained pairs whose colour residual entered the finest stage (see
        ``JointConfig.color_spread``); ``cost`` counts colour on these, at both ends.
    """

    poses: list
    pairs: list
    overlap: list
    residual: list
    cost: tuple
    steps: dict
    color_pairs: list = dataclasses.field(default_factory=list)


def joint_refine(
    clouds,
    poses,
    *,
    reference: int = 0,
    config: JointConfig | None = None,
    viewpoints=None,
    prepared=None,
):
    """Refine all placed cameras at once on their dense clouds.

    Args:
      clouds: per camera f[D_c, >=3] points in its own frame (e.g. 0.02 m voxel clouds).
      poses: per camera f64[4, 4] camera -> reference, or None (left out).
      reference: the camera whose pose stays fixed.
      config: a ``JointConfig`` (default ``JointConfig()``).
      viewpoints: per camera f[3] the camera centre the normals face (default the origin).
      prepared: optional per camera ``(KD-tree, neighbours i64[D, k], normals f64[D, 3])`` of
        its cloud, computed already with ``config.normal_neighbours`` neighbours and facing its
        viewpoint (``jaxgng.calibration.visibility.CameraView`` holds them), or None per camera.

    Returns:
      A ``JointResult``. Poses of cameras in no constrained pair are returned unchanged.
    """
    cfg = config if config is not None else JointConfig()
    if not isinstance(cfg, JointConfig):
        raise TypeError(f"config must be a JointConfig; got {type(cfg).__name__}")
    if len(clouds) != len(poses):
        raise ValueError(f"clouds ({len(clouds)}) and poses ({len(poses)}) must pair up")
    poses = [None if p is None else np.asarray(p, np.float64) for p in poses]
    if not 0 <= reference < len(poses) or poses[reference] is None:
        raise ValueError(f"reference {reference} must be a placed camera")
    placed = [c for c, p in enumerate(poses) if p is not None]
    centres = [None] * len(poses) if viewpoints is None else viewpoints
    ready = [None] * len(poses) if prepared is None else prepared
    views = {c: _View.build(np.asarray(clouds[c]), cfg, centres[c], ready[c]) for c in placed}
    pairs = _overlapping_pairs(views, poses, placed, cfg.distances[0], cfg.min_overlap)
    steps = {"accepted": 0, "tried": 0}
    colour = cfg.color_weight if all(v.intensity is not None for v in views.values()) else 0.0
    start = list(poses)
    coloured = []
    if pairs:
        for distance in cfg.distances:
            # which pairs agree in colour, judged at the poses this stage starts from: a start
            # slid by centimetres mismatches texture, and the coarser stage has brought it in
            if colour > 0:
                coloured = _agreeing_colour(
                    views, poses, pairs, cfg.distances[-1], cfg.color_spread
                )
            poses = _refine_at(
                views, poses, pairs, reference, distance, cfg, colour, steps, coloured
            )
    power = cfg.noise_power
    start_cost = _Evaluation.of(
        views, start, pairs, cfg.distances[-1], colour, coloured=coloured, noise_power=power
    ).cost
    final = _Evaluation.of(
        views, poses, pairs, cfg.distances[-1], colour, coloured=coloured, noise_power=power
    )
    overlap, residual = _per_camera(views, poses, placed, cfg.distances[-1])
    return JointResult(
        poses=poses,
        pairs=pairs,
        overlap=overlap,
        residual=residual,
        cost=(float(start_cost), float(final.cost)),
        steps=steps,
        color_pairs=coloured,
    )


def measure_overlap(clouds, poses, *, distance: float = 0.02, max_points: int = 6000):
    """Per camera its overlap with the other placed cameras and its point-to-plane residual.

    Args:
      clouds: per camera f[D_c, >=3] in its own frame; poses: per camera f64[4, 4] or None.
      distance: the neighbour distance (metres).
      max_points: source points per camera (an even subsample).

    Returns:
      ``(overlap, residual)``: per camera the fraction of its points with a neighbour in another
      placed camera within ``distance``, and the RMS point-to-plane distance (metres) of those
      matches; None for an unplaced camera (or, for the residual, one without matches).
    """
    cfg = JointConfig(distances=(distance,), max_points=max_points, color_weight=0.0)
    placed = [c for c, p in enumerate(poses) if p is not None]
    views = {c: _View.build(np.asarray(clouds[c]), cfg) for c in placed}
    return _per_camera(views, poses, placed, distance)


class Overlap:
    """``measure_overlap``'s overlap alone, for many sets of poses of the same clouds.

    Builds each camera's KD-tree once and no normals (the seconds of ``measure_overlap``), so a
    benchmark can score every method's poses, and the ground truth's, on the same points.

    Args:
      clouds: per camera f[D_c, >=3] in its own frame.
      distance: the neighbour distance (metres).
      max_points: source points per camera (an even subsample).
    """

    def __init__(self, clouds, *, distance: float = 0.02, max_points: int = 6000):
        from scipy.spatial import cKDTree

        points = [np.asarray(cloud, np.float64)[:, :3] for cloud in clouds]
        self.trees = [cKDTree(xyz) for xyz in points]
        self.sources = [xyz[:: _stride(len(xyz), max_points)] for xyz in points]
        self.distance = float(distance)

    def __call__(self, poses) -> list[float | None]:
        """Per camera (f64[4, 4] or None each) its overlap; None for an unplaced camera or one
        with no other placed camera."""
        if len(poses) != len(self.trees):
            raise ValueError(f"poses ({len(poses)}) and clouds ({len(self.trees)}) must pair up")
        placed = [c for c, p in enumerate(poses) if p is not None]
        overlap = [None] * len(poses)
        for c in placed:
            near = np.zeros(len(self.sources[c]), bool)
            matches = _matches(self.sources[c], c, placed, poses, self.trees, self.distance)
            for _, _, gap, _ in matches:
                near |= np.isfinite(gap)
            if len(placed) > 1:
                overlap[c] = float(near.mean())
        return overlap


# --- one camera's cloud: subsampled sources, normals, colour gradients, a KD-tree ------------


@dataclasses.dataclass(frozen=True)
class _View:
    points: np.ndarray  # f64[D, 3] own frame
    normals: np.ndarray  # f64[D, 3] own frame, towards the camera centre
    intensity: np.ndarray | None  # f64[D] mean of rgb, or None without colour
    gradient: np.ndarray | None  # f64[D, 3] intensity gradient in the tangent plane, own frame
    sources: np.ndarray  # i64[S] the subsample that acts as source
    tree: object
    ranges: np.ndarray  # f64[D] distance of each point from the camera centre
    # stride -> the spatial order of sources[::stride] (KD-tree queries run faster in it)
    orders: dict = dataclasses.field(default_factory=dict, compare=False, repr=False)

    def order(self, stride: int) -> np.ndarray:
        """i64[S]: ``host_z_order`` of the source points at ``stride`` (made when first asked)."""
        if stride not in self.orders:
            self.orders[stride] = host_z_order(self.points[self.sources[::stride]])
        return self.orders[stride]

    @classmethod
    def build(cls, cloud, cfg, viewpoint=None, prepared=None):
        """``prepared``: ``(tree, neighbours, normals)`` of these points computed already (a
        ``jaxgng.calibration.visibility.CameraView``'s, with ``cfg.normal_neighbours`` neighbours
        and the same viewpoint), so they are not computed twice."""
        from scipy.spatial import cKDTree

        cloud = np.asarray(cloud, np.float64)
        xyz = cloud[:, :3]
        centre = np.zeros(3) if viewpoint is None else np.asarray(viewpoint, np.float64)
        if prepared is not None:
            tree, neighbours, normals = prepared
        else:
            tree = cKDTree(xyz)
            k = min(cfg.normal_neighbours, len(xyz))
            _, neighbours = query_in_order(tree, xyz, host_z_order(xyz), k=k, workers=-1)
            normals = _normals(xyz - centre, neighbours)
        intensity = gradient = None
        if cloud.shape[1] >= 6 and cfg.color_weight > 0:
            intensity = cloud[:, 3:6].mean(axis=1)
            gradient = _gradients(xyz, normals, intensity, neighbours)
        sources = np.arange(0, len(xyz), _stride(len(xyz), cfg.max_points))
        ranges = np.linalg.norm(xyz - centre, axis=1)
        return cls(xyz, normals, intensity, gradient, sources, tree, ranges)


def _stride(n_points, max_points):
    """The step of an even subsample of at most ``max_points`` of ``n_points``."""
    return max(1, -(-n_points // max_points))


def _normals(xyz, neighbours):
    """f64[D, 3] PCA normals of each point's neighbours i64[D, k], turned to the origin."""
    local = xyz[neighbours] - xyz[neighbours].mean(axis=1, keepdims=True)
    # einsum: 2-3x slower (2026-12-15, commit 74236ce, the 2-core CPU VM)
    covariance = np.matmul(local.transpose(0, 2, 1), local)
    _, vectors = np.linalg.eigh(covariance)
    normals = vectors[:, :, 0]
    flip = np.einsum("ni,ni->n", normals, -xyz) < 0  # the camera sits at its frame's origin
    normals[flip] *= -1
    return normals


def _gradients(xyz, normals, intensity, neighbours):
    """f64[D, 3]: least-squares intensity gradient on each point's tangent plane (Park et al.).

    Fits ``I_k - I_p = d . (proj(p_k) - p)`` over the neighbours, ``proj`` onto the tangent
    plane, with ``d . n = 0`` added as one more (heavily weighted) equation.
    """
    offset = xyz[neighbours] - xyz[:, None, :]
    offset -= np.matmul(offset, normals[:, :, None]) * normals[:, None, :]
    change = intensity[neighbours] - intensity[:, None]
    weight = float(neighbours.shape[1])
    lhs = np.matmul(offset.transpose(0, 2, 1), offset) + weight * (
        normals[:, :, None] * normals[:, None, :]
    )
    rhs = np.matmul(offset.transpose(0, 2, 1), change[:, :, None])[:, :, 0]
    lhs += 1e-9 * np.eye(3)
    return np.linalg.solve(lhs, rhs[:, :, None])[:, :, 0]


# --- correspondences and the cost ------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class _Evaluation:
    """Correspondences of all constrained pairs at one distance, in the reference frame."""

    x: np.ndarray  # f64[N, 3] source points
    q: np.ndarray  # f64[N, 3] their target points
    n: np.ndarray  # f64[N, 3] target normals
    d: np.ndarray  # f64[N, 3] target intensity gradients (zeros without colour)
    colour: np.ndarray  # f64[N] source minus target intensity (zeros without colour)
    cam_i: np.ndarray  # i32[N] source camera
    cam_j: np.ndarray  # i32[N] target camera
    weight: np.ndarray  # f64[N] inverse expected noise of each correspondence (median 1)
    cost: float  # truncated robust cost, unmatched sources counted at the truncation
    matched: int

    @classmethod
    def of(
        cls,
        views,
        poses,
        pairs,
        distance,
        color_weight=0.0,
        scale=None,
        stride=1,
        coloured=None,
        noise_power=0.0,
    ):
        """``stride``: every how-manieth source point takes part (coarse stages need fewer);
        ``coloured``: the pairs whose colour residual enters (None: every pair)."""
        scale = distance if scale is None else scale
        parts = {key: [] for key in ("x", "q", "n", "d", "colour", "cam_i", "cam_j", "var")}
        missed = []  # the noise variance of each unmatched source point
        for i, j in pairs:
            for s, t in ((i, j), (j, i)):
                source, target = views[s], views[t]
                relative = np.linalg.inv(poses[t]) @ poses[s]
                sources = source.sources[::stride]
                moved = transform_xyz(source.points[sources], relative)
                gap, index = query_in_order(
                    target.tree,
                    moved,
                    source.order(stride),
                    k=1,
                    distance_upper_bound=distance,
                    workers=-1,
                )
                hit = np.isfinite(gap)
                source_var = source.ranges[sources] ** (2.0 * noise_power)
                missed.append(source_var[~hit])
                index = index[hit]
                parts["var"].append(source_var[hit] + target.ranges[index] ** (2.0 * noise_power))
                rotation = poses[t][:3, :3]
                parts["x"].append(transform_xyz(moved[hit], poses[t]))
                parts["q"].append(transform_xyz(target.points[index], poses[t]))
                parts["n"].append(target.normals[index] @ rotation.T)
                with_colour = coloured is None or (i, j) in coloured
                if source.intensity is not None and target.intensity is not None and with_colour:
                    parts["d"].append(target.gradient[index] @ rotation.T)
                    change = source.intensity[sources[hit]] - target.intensity[index]
                    # two cameras rarely share an exposure: the pair's median offset is no
                    # misalignment, and left in it would pull the poses along the gradients
                    offset = float(np.median(change)) if len(change) else 0.0
                    parts["colour"].append(change - offset)
                else:
                    parts["d"].append(np.zeros((len(index), 3)))
                    parts["colour"].append(np.zeros(len(index)))
                parts["cam_i"].append(np.full(len(index), s, np.int32))
                parts["cam_j"].append(np.full(len(index), t, np.int32))
        if not parts["x"]:
            empty = np.zeros((0, 3))
            none = np.zeros(0, np.int32)
            return cls(empty, empty, empty, empty, np.zeros(0), none, none, np.zeros(0), 0.0, 0)
        joined = {key: np.concatenate(value) for key, value in parts.items()}
        variance = joined.pop("var")
        missed = np.concatenate(missed)
        if noise_power > 0:  # a missed point counts as a pair of two points like it
            middle = float(np.median(variance))
            weight = np.clip(middle / variance, 0.05, 20.0)
            missed_weight = np.clip(0.5 * middle / np.maximum(missed, 1e-12), 0.05, 20.0)
        else:
            weight, missed_weight = np.ones(len(variance)), np.ones(len(missed))
        geometric, photometric = _residuals(joined)
        unmatched = float(np.sum(missed_weight))
        cost = float(
            (1.0 - color_weight) * np.sum(weight * _tukey(geometric, scale))
            + color_weight * np.sum(weight * _tukey(photometric, _COLOUR_SCALE))
            + unmatched * ((1.0 - color_weight) * _tukey_max(scale))
            + unmatched * color_weight * _tukey_max(_COLOUR_SCALE)
        )
        return cls(**joined, weight=weight, cost=cost, matched=len(joined["x"]))


_COLOUR_SCALE = 0.2  # Tukey scale of the intensity residual (intensities in [0, 1])


def _residuals(parts):
    """(point-to-plane f64[N], colour f64[N]) residuals of matched pairs."""
    gap = parts["x"] - parts["q"]
    geometric = np.einsum("ni,ni->n", parts["n"], gap)
    photometric = parts["colour"] - np.einsum("ni,ni->n", parts["d"], gap)
    return geometric, photometric


def _tukey(r, c):
    """Tukey's biweight rho: c^2/6 (1 - (1 - (r/c)^2)^3) inside |r| < c, c^2/6 outside."""
    u = np.minimum((r / c) ** 2, 1.0)
    return c * c / 6.0 * (1.0 - (1.0 - u) ** 3)


def _tukey_max(c):
    return c * c / 6.0


def _agreeing_colour(views, poses, pairs, distance, spread) -> list:
    """The pairs whose matched points agree in colour (``JointConfig.color_spread``)."""
    out = []
    for i, j in pairs:
        changes = []
        for s, t in ((i, j), (j, i)):
            relative = np.linalg.inv(poses[t]) @ poses[s]
            moved = transform_xyz(views[s].points[views[s].sources], relative)
            gap, index = query_in_order(
                views[t].tree, moved, views[s].order(1), k=1, distance_upper_bound=distance
            )
            hit = np.isfinite(gap)
            change = views[s].intensity[views[s].sources[hit]] - views[t].intensity[index[hit]]
            if len(change):
                changes.append(change - np.median(change))
        change = np.concatenate(changes) if changes else np.zeros(0)
        if len(change) >= 50 and np.median(np.abs(change)) <= spread:
            out.append((i, j))
    return out


def _overlapping_pairs(views, poses, placed, distance, min_overlap):
    pairs = []
    for a, i in enumerate(placed):
        for j in placed[a + 1 :]:
            fractions = []
            for s, t in ((i, j), (j, i)):
                relative = np.linalg.inv(poses[t]) @ poses[s]
                moved = transform_xyz(views[s].points[views[s].sources], relative)
                gap, _ = query_in_order(
                    views[t].tree, moved, views[s].order(1), k=1, distance_upper_bound=distance
                )
                fractions.append(float(np.mean(np.isfinite(gap))))
            if max(fractions) >= min_overlap:
                pairs.append((i, j))
    return pairs


def _matches(source, c, placed, poses, trees, distance):
    """Camera ``c``'s ``source`` points f64[S, 3] moved into each other placed camera's frame.

    Yields ``(o, moved f64[S, 3], gap f64[S], index i64[S])`` per other camera ``o``: each
    moved point's nearest neighbour in ``trees[o]`` within ``distance`` (gap ``inf`` if none).
    """
    for o in placed:
        if o == c:
            continue
        moved = transform_xyz(source, np.linalg.inv(poses[o]) @ poses[c])
        gap, index = trees[o].query(moved, k=1, distance_upper_bound=distance)
        yield o, moved, gap, index


def _per_camera(views, poses, placed, distance):
    overlap, residual = [None] * len(poses), [None] * len(poses)
    trees = {o: view.tree for o, view in views.items()}
    for c in placed:
        if len(placed) < 2:
            continue
        source = views[c].points[views[c].sources]
        best = np.full(len(source), np.inf)
        squares = []
        for o, moved, gap, index in _matches(source, c, placed, poses, trees, distance):
            hit = np.isfinite(gap)
            best = np.minimum(best, gap)
            plane = np.einsum(
                "ni,ni->n", views[o].normals[index[hit]], moved[hit] - views[o].points[index[hit]]
            )
            squares.append(plane**2)
        overlap[c] = float(np.mean(np.isfinite(best)))
        squares = np.concatenate(squares)
        residual[c] = float(np.sqrt(squares.mean())) if len(squares) else None
    return overlap, residual


# --- Gauss-Newton -----------------------------------------------------------------------------


@functools.partial(jax.jit, static_argnames=("n_cams",))
def _normal_equations(x, q, n, d, colour, mask, cam_i, cam_j, distance, color_weight, *, n_cams):
    """The Gauss-Newton system of one step: H f32[6C, 6C], g f32[6C].

    x, q, n, d: f32[N, 3] source point, target point, target normal and intensity gradient
    (reference frame, centred); colour: f32[N] source minus target intensity; mask: f32[N] 1 for a
    correspondence, 0 for padding; cam_i, cam_j: i32[N]. Under a left perturbation ``exp(xi_c)``
    of each camera's pose the point-to-plane residual ``n . (x - q)`` has ``J = [x x n, n]`` for
    the source camera and ``-J`` for the target camera; the colour residual
    ``colour - d . (x - q)`` has ``-[x x d, d]`` and its negative. Tukey IRLS weights.
    """
    gap = x - q
    geometric = jnp.sum(n * gap, axis=1)
    photometric = colour - jnp.sum(d * gap, axis=1)

    def tukey_weight(r, c):
        return mask * (1.0 - jnp.minimum((r / c) ** 2, 1.0)) ** 2

    w_geo = (1.0 - color_weight) * tukey_weight(geometric, distance)
    w_col = color_weight * tukey_weight(photometric, _COLOUR_SCALE)
    jac_geo = jnp.concatenate([jnp.cross(x, n), n], axis=1)  # f32[N, 6]
    jac_col = -jnp.concatenate([jnp.cross(x, d), d], axis=1)
    outer = (w_geo[:, None, None] * jac_geo[:, :, None] * jac_geo[:, None, :]) + (
        w_col[:, None, None] * jac_col[:, :, None] * jac_col[:, None, :]
    )
    grad = (w_geo * geometric)[:, None] * jac_geo + (w_col * photometric)[:, None] * jac_col
    blocks = jnp.zeros((n_cams, n_cams, 6, 6), jnp.float32)
    blocks = blocks.at[cam_i, cam_i].add(outer).at[cam_j, cam_j].add(outer)
    blocks = blocks.at[cam_i, cam_j].add(-outer).at[cam_j, cam_i].add(-outer)
    g = jnp.zeros((n_cams, 6), jnp.float32).at[cam_i].add(grad).at[cam_j].add(-grad)
    hessian = blocks.transpose(0, 2, 1, 3).reshape(6 * n_cams, 6 * n_cams)
    return hessian, g.reshape(-1)


def _padded(size):
    return max(1024, 1 << int(np.ceil(np.log2(max(size, 1)))))


def _system(evaluation, n_cams, distance, centre, color_weight):
    size = evaluation.matched
    pad = _padded(size)

    def fill(array, width):
        out = np.zeros((pad, width), np.float32)
        out[:size] = array
        return out

    mask = np.zeros(pad, np.float32)  # each correspondence's weight, 0 for padding
    mask[:size] = evaluation.weight
    cam_i = np.zeros(pad, np.int32)
    cam_j = np.zeros(pad, np.int32)
    cam_i[:size], cam_j[:size] = evaluation.cam_i, evaluation.cam_j
    hessian, grad = _normal_equations(
        fill(evaluation.x - centre, 3),
        fill(evaluation.q - centre, 3),
        fill(evaluation.n, 3),
        fill(evaluation.d, 3),
        fill(evaluation.colour[:, None], 1)[:, 0],
        mask,
        cam_i,
        cam_j,
        np.float32(distance),
        np.float32(color_weight),
        n_cams=n_cams,
    )
    return np.asarray(hessian, np.float64), np.asarray(grad, np.float64)


def _exp(xi, centre):
    """f64[4, 4]: the rigid motion exp(xi) about ``centre`` (xi = rotation vector, translation)."""
    omega, v = xi[:3], xi[3:]
    angle = np.linalg.norm(omega)
    k = np.array([[0, -omega[2], omega[1]], [omega[2], 0, -omega[0]], [-omega[1], omega[0], 0]])
    if angle < 1e-12:
        rotation = np.eye(3) + k
    else:
        k = k / angle
        rotation = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k
    motion = np.eye(4)
    motion[:3, :3] = rotation
    motion[:3, 3] = centre - rotation @ centre + v
    return motion


def _refine_at(views, poses, pairs, reference, distance, cfg, colour, steps, coloured=None):
    scale = cfg.loss_scale * distance
    n_cams = len(poses)
    cams = sorted({c for pair in pairs for c in pair} - {reference})
    if not cams:
        return poses
    index = np.concatenate([np.arange(6 * c, 6 * c + 6) for c in cams])
    # a coarse stage only has to reach the finer one's basin: sources thinned by distance ratio
    stride = max(1, int(round(distance / cfg.distances[-1])))
    current = _Evaluation.of(
        views, poses, pairs, distance, colour, scale, stride, coloured, cfg.noise_power
    )
    least_matched = (1.0 - cfg.overlap_loss) * current.matched
    damping = 1e-4
    previous = None  # the last Gauss-Newton step taken as it came
    for _ in range(cfg.iterations):
        if current.matched < 6:
            break
        centre = current.x.mean(axis=0)
        hessian, grad = _system(current, n_cams, scale, centre, colour)
        h = hessian[np.ix_(index, index)]
        g = grad[index]
        taken = None
        for attempt in range(4):
            damped = h + damping * np.diag(np.diag(h) + 1e-9)
            try:
                delta = -np.linalg.solve(damped, g)
            except np.linalg.LinAlgError:
                damping *= 10.0
                continue
            for step in _steps_to_try(delta, previous if attempt == 0 else None):
                steps["tried"] += 1
                trial = list(poses)
                for k, c in enumerate(cams):
                    trial[c] = _exp(step[6 * k : 6 * k + 6], centre) @ poses[c]
                candidate = _Evaluation.of(
                    views, trial, pairs, distance, colour, scale, stride, coloured, cfg.noise_power
                )
                if candidate.cost < current.cost and candidate.matched >= least_matched:
                    poses, current, taken = trial, candidate, step
                    break
            if taken is not None:
                break
            damping *= 10.0
        if taken is None:
            break
        steps["accepted"] += 1
        damping = max(damping / 3.0, 1e-6)
        # after an extrapolated step the next one starts the estimate of the ratio afresh
        previous = delta if taken is delta else None
        if _largest_motion(delta) < cfg.min_step:
            break
    return poses


def _steps_to_try(delta, previous):
    """The steps to evaluate for one Gauss-Newton step ``delta``, best guess first.

    ICP converges linearly: near an optimum the steps keep their direction and shrink by a
    nearly constant ratio r (0.85-0.9 measured on the public sets; 2026-12-15, commit 74236ce, the
    2-core CPU VM), so the rest of the way is about ``delta / (1 - r)``. When ``delta`` keeps the
    previous step's direction (cosine above 0.9) and is shorter, that extrapolation (at most 4
    steps' worth) is tried first; the plain step is the fallback.
    """
    if previous is None:
        return (delta,)
    size, before = np.linalg.norm(delta), np.linalg.norm(previous)
    if size == 0.0 or before == 0.0:
        return (delta,)
    ratio = size / before
    cosine = float(delta @ previous) / (size * before)
    if cosine < 0.9 or ratio >= 1.0:
        return (delta,)
    return (min(1.0 / (1.0 - ratio), 4.0) * delta, delta)


def _largest_motion(delta):
    """The largest rotation (radians) or translation (metres) of a step f64[6K] over cameras."""
    moves = delta.reshape(-1, 6)
    return float(max(np.abs(moves[:, :3]).max(), np.abs(moves[:, 3:]).max()))
