"""Dense agreement of two camera views under a relative pose, free space included.

A pose between two cameras can overlap their surfaces well and still be impossible: in a room
whose middle is symmetric (a square table on a square rug) a pose turned by 90 or 180 degrees
puts the table on the table, and the sofa of one view where the other camera sees through to the
floor. A depth camera measures the *first* surface along each ray, so the space in front of it is
empty; a point of the other view that lands there contradicts the pose, and so does a point that
lands on a surface the other camera saw from its other side. Overlap counts what agrees,
contradiction what cannot be. On the exact-truth ICL-NUIM room (docs/multiview.md) the true
poses contradict at most 1.5 % of the points the other camera sees, the symmetric flips 5-40 %.

``CameraView`` holds one camera: its ``fine`` cloud (about 2 cm voxels) with normals facing the
camera, a KD-tree, an even subsample that acts as source, and a *range image*: the nearest range
along each ray from the camera centre, binned by direction, built from its denser cloud. The rays
are binned in a frame whose z axis is the mean viewing direction (``x / z``, ``y / z`` in bins of
``bin_size``); points more than ``MAX_ANGLE`` off it are outside the view (no evidence).

A cloud must be seen from its ``viewpoint`` (the origin for a cloud in its camera's frame). A
cloud that is not (fused from many frames, or moved since) has many points behind other points
along the same ray; ``CameraView`` measures that and, above ``MAX_HIDDEN``, gives the view no range
image: nothing contradicts a pose through it, and ``sees_free_space`` is False.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxgng._util.curves import host_z_order
from jaxgng._util.geometry import query_in_order, transform_xyz
from jaxgng._util.renamed import renamed_fields
from jaxgng.calibration.joint import _normals

# A point this far (or farther) off the view's mean direction is outside the range image.
MAX_ANGLE_DEG = 75.0
# Above this fraction of hidden points (behind another point of the same view along its ray)
# the cloud is not a view from its viewpoint (measured: real and rendered RGB-D frames 0.2-3 %;
# 2026-12-20, commit ba81167, the 2-core CPU VM).
MAX_HIDDEN = 0.10
# Normals of two matched points within 60 degrees agree; beyond 120 they face each other: one
# surface seen from its two sides, which an opaque surface does not allow.
NORMAL_AGREE = 0.5
# A contradiction ratio counts at least this many seen points (``Agreement.contradicts``).
MIN_SEEN = 500


@renamed_fields({"colour_tolerance": "color_tolerance"})
@dataclasses.dataclass(frozen=True)
class VisibilityConfig:
    """How two views are compared.

    Attributes:
      max_points: source points per view (an even subsample of its fine cloud).
      icp_points: source points of ``align`` (normal-space sampled).
      normal_neighbours: points in each normal's covariance.
      bin_size: the range image's bin, in ``tan`` of the angle from its axis (0.006: about 3
        pixels of a 525-pixel focal length).
      margin: metres a point must lie in front of the other view's surface to contradict it ...
      margin_fraction: ... plus this fraction of that surface's range (sensor noise grows with
        range: 1.4 cm steps at 2 m for a Kinect).
      color_tolerance: the RGB distance (colours in [0, 1]) within which two matched points agree
        in colour, after the two views' median difference over their matched points is taken
        off (another exposure or white balance is no disagreement).
      edge_bins: the range image keeps, in each bin, the nearest range within this many bins:
        a point that a pose a little off moves across a depth edge (a table's rim over the
        floor behind it) is not called a contradiction; a flip's points in free space lie
        farther from any edge.
    """

    max_points: int = 3000
    icp_points: int = 1500
    normal_neighbours: int = 16
    bin_size: float = 0.006
    margin: float = 0.05
    margin_fraction: float = 0.03
    color_tolerance: float = 0.05
    edge_bins: int = 4

    def __post_init__(self):
        for name in ("max_points", "icp_points", "normal_neighbours"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 3:
                raise ValueError(f"VisibilityConfig.{name} must be an int >= 3; got {value!r}")
        for name in ("bin_size", "margin", "color_tolerance"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
                raise ValueError(
                    f"VisibilityConfig.{name} must be a positive number; got {value!r}"
                )
        if not (np.isfinite(self.margin_fraction) and self.margin_fraction >= 0):
            raise ValueError(
                f"VisibilityConfig.margin_fraction must be >= 0; got {self.margin_fraction!r}"
            )


@renamed_fields({"colour_matched": "color_matched"})
@dataclasses.dataclass(frozen=True)
class Agreement:
    """Counts of one comparison (source view's points moved into the target view).

    Attributes:
      points: source points compared.
      matched: of them, with a target point within the distance whose normal agrees.
      color_matched: of the matched, within the colour tolerance (= matched without colour).
      seen: source points that land where the target measured a range (inside its view).
      contradicting: source points in the target's free space (in front of its surface by more
        than the margin), or on a target surface whose normal faces the other way.
    """

    points: int = 0
    matched: int = 0
    color_matched: int = 0
    seen: int = 0
    contradicting: int = 0

    def __add__(self, other: Agreement) -> Agreement:
        return Agreement(
            *(a + b for a, b in zip(dataclasses.astuple(self), dataclasses.astuple(other)))
        )

    @property
    def overlap(self) -> float:
        """The fraction of compared points that match."""
        return self.matched / self.points if self.points else 0.0

    @property
    def contradiction(self) -> float:
        """The fraction of the points the target could see that contradict the pose."""
        return self.contradicting / self.seen if self.seen else 0.0

    def contradicts(self, limit: float, min_seen: int = MIN_SEEN) -> bool:
        """Whether more than ``limit`` of the seen points contradict, counting at least
        ``min_seen`` seen points (a few seen points are no evidence either way)."""
        return self.contradicting > limit * max(self.seen, min_seen)

    @property
    def colour(self) -> float:
        """The fraction of matched points that agree in colour (1.0 when none matched)."""
        return self.color_matched / self.matched if self.matched else 1.0


class CameraView:
    """One camera's cloud, prepared for ``agreement``.

    Args:
      fine: f[D, 3 | 6] the camera's cloud (about 2 cm voxels) in its own frame.
      dense: f[N, 3 | 6] a denser cloud of the same view for the range image (default ``fine``).
      viewpoint: f[3] the camera centre in the cloud's frame (default the origin, a cloud in its
        camera's frame), or ``False``: the cloud is not one camera's view (fused, a map): no
        range image, ``sees_free_space`` False.
      config: a ``VisibilityConfig``.
    """

    def __init__(self, fine, dense=None, *, viewpoint=None, config: VisibilityConfig | None = None):
        from scipy.spatial import cKDTree

        self.config = cfg = config if config is not None else VisibilityConfig()
        cloud = np.asarray(fine, np.float64)
        if cloud.ndim != 2 or cloud.shape[1] not in (3, 6) or len(cloud) < cfg.normal_neighbours:
            raise ValueError(
                f"a camera view needs [D >= {cfg.normal_neighbours}, 3 | 6] points; "
                f"got {cloud.shape}"
            )
        no_view = viewpoint is False
        self.viewpoint = (
            np.zeros(3) if viewpoint is None or no_view else np.asarray(viewpoint, np.float64)
        )
        self.points = cloud[:, :3]
        self.colours = cloud[:, 3:6] if cloud.shape[1] == 6 else None
        self.tree = cKDTree(self.points)
        _, self.neighbours = query_in_order(
            self.tree, self.points, host_z_order(self.points), k=cfg.normal_neighbours
        )
        self.normals = _normals(self.points - self.viewpoint, self.neighbours)
        self.sources = np.arange(0, len(cloud), max(1, -(-len(cloud) // cfg.max_points)))
        # the ICP's sources: as many of each normal direction as there are (normal-space
        # sampling), so that a floor does not outvote the few faces that fix a slide along it
        self.icp_sources = normal_space_sample(self.normals, cfg.icp_points)
        dense_xyz = self.points if dense is None else np.asarray(dense, np.float64)[:, :3]
        self._build_range_image(dense_xyz - self.viewpoint)
        if no_view:
            self.sees_free_space = False
        self._orders = {}  # (rows, stride) -> their spatial order, made when first asked for

    def query_order(self, rows: str, stride: int) -> np.ndarray:
        """i64[S]: the spatial order (``host_z_order``) of the points ``rows`` (``"sources"``
        or ``"icp_sources"``) at ``stride``, in which KD-tree queries of them run fastest."""
        key = (rows, stride)
        if key not in self._orders:  # two threads may both make it: the same array
            self._orders[key] = host_z_order(self.points[getattr(self, rows)[::stride]])
        return self._orders[key]

    # -- the range image --------------------------------------------------------------------

    def _build_range_image(self, rays) -> None:
        axis = rays.mean(axis=0)
        norm = np.linalg.norm(axis)
        axis = axis / norm if norm > 0 else np.array([0.0, 0.0, 1.0])
        helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        x = np.cross(axis, helper)
        x /= np.linalg.norm(x)
        self.frame = np.stack([x, np.cross(axis, x), axis])  # rows: the range image's axes
        cells, inside = self._cells(rays)
        self.lowest = cells[inside].min(axis=0) if inside.any() else np.zeros(2, np.int64)
        shape = (cells[inside].max(axis=0) - self.lowest + 1) if inside.any() else np.ones(2, int)
        self.shape = tuple(int(s) for s in shape)
        flat = self._flat(cells, inside)
        ranges = np.linalg.norm(rays, axis=1)
        self.range = np.full(self.shape[0] * self.shape[1], np.inf)
        np.minimum.at(self.range, flat[inside], ranges[inside])
        nearest = self.range[flat[inside]]
        hidden = ranges[inside] > nearest + self._margin(nearest)
        if self.config.edge_bins > 0:
            from scipy.ndimage import minimum_filter

            size = 2 * self.config.edge_bins + 1
            image = minimum_filter(self.range.reshape(self.shape), size=size, mode="nearest")
            self.range = image.reshape(-1)
        self.hidden = float(hidden.mean()) if inside.any() else 1.0
        self.sees_free_space = bool(inside.any() and self.hidden <= MAX_HIDDEN)

    def _cells(self, rays):
        local = rays @ self.frame.T
        z = local[:, 2]
        distance = np.linalg.norm(local, axis=1)
        inside = z > np.cos(np.radians(MAX_ANGLE_DEG)) * np.maximum(distance, 1e-12)
        safe = np.where(inside, z, 1.0)
        size = self.config.bin_size
        cells = np.floor(local[:, :2] / safe[:, None] / size).astype(np.int64)
        return cells, inside

    def _flat(self, cells, inside):
        offset = cells - self.lowest
        inside = inside & np.all((offset >= 0) & (offset < np.asarray(self.shape)), axis=1)
        flat = np.where(inside, offset[:, 0] * self.shape[1] + offset[:, 1], 0)
        return flat

    def _margin(self, ranges):
        return self.config.margin + self.config.margin_fraction * ranges

    def range_at(self, xyz) -> np.ndarray:
        """f64[n]: the nearest range this camera measured along the ray to each point f[n, 3]
        (its own frame); inf where it measured nothing or outside its view."""
        rays = np.asarray(xyz, np.float64) - self.viewpoint
        cells, inside = self._cells(rays)
        offset = cells - self.lowest
        inside &= np.all((offset >= 0) & (offset < np.asarray(self.shape)), axis=1)
        out = np.full(len(rays), np.inf)
        out[inside] = self.range[offset[inside, 0] * self.shape[1] + offset[inside, 1]]
        return out

    # -- comparing two views ----------------------------------------------------------------

    def agreement(self, target: CameraView, transform, distance: float, stride: int = 1):
        """How this view's points agree with ``target`` under ``transform`` (this -> target).

        Args:
          target: the other ``CameraView``.
          transform: f64[4, 4] mapping this view's points into the target's frame.
          distance: the match distance (metres).
          stride: compare every ``stride``-th source point (a quicker, coarser check).

        Returns:
          An ``Agreement``.
        """
        transform = np.asarray(transform, np.float64)
        # in spatial order: the queries run faster, and every count below is order-free
        index = self.sources[::stride][self.query_order("sources", stride)]
        moved = transform_xyz(self.points[index], transform)
        gap, nearest = target.tree.query(moved, distance_upper_bound=distance)
        hit = np.isfinite(gap)
        hit_index = np.flatnonzero(hit)
        cosine = np.einsum(
            "ij,ij->i",
            self.normals[index[hit]] @ transform[:3, :3].T,
            target.normals[nearest[hit]],
        )
        contradicting = np.zeros(len(index), bool)
        if _signed(self, target):
            matched = hit_index[cosine >= NORMAL_AGREE]
            contradicting[hit_index[cosine <= -NORMAL_AGREE]] = True
        else:  # a normal turned to a point the cloud was not seen from has no side
            matched = hit_index[np.abs(cosine) >= NORMAL_AGREE]
        seen = 0
        if target.sees_free_space:
            measured = target.range_at(moved)
            visible = np.flatnonzero(np.isfinite(measured))
            ranges = np.linalg.norm(moved[visible] - target.viewpoint, axis=1)
            nearest_surface = measured[visible]
            free = ranges < nearest_surface - target._margin(nearest_surface)
            contradicting[visible[free]] = True
            seen = len(visible)
        color_matched = len(matched)
        if self.colours is not None and target.colours is not None and len(matched):
            difference = self.colours[index[matched]] - target.colours[nearest[matched]]
            # two cameras rarely share an exposure and white balance: their median difference
            # is no disagreement
            difference -= np.median(difference, axis=0)
            color_matched = int(
                np.sum(np.linalg.norm(difference, axis=1) < self.config.color_tolerance)
            )
        return Agreement(
            points=len(index),
            matched=len(matched),
            color_matched=color_matched,
            seen=max(seen, int(np.sum(contradicting))),
            contradicting=int(np.sum(contradicting)),
        )


def align(source: CameraView, target: CameraView, init, distances, iterations: int = 10):
    """Point-to-plane ICP of ``source``'s points onto ``target`` (Tukey weights), from ``init``.

    Each distance (coarse to fine) runs up to ``iterations`` Gauss-Newton steps, ending when a
    step moves less than 0.1 mm / 0.1 mrad; matches whose normals disagree are left out (as in
    ``CameraView.agreement``). The views' KD-trees and normals are reused, so a call costs a few
    milliseconds per step.

    Args:
      source, target: ``CameraView``s; init: f64[4, 4] source -> target.
      distances: match distances (metres), coarse to fine; also Tukey's scale at each.

    Returns:
      f64[4, 4] source -> target; ``init`` when too few points ever match.
    """
    transform = np.asarray(init, np.float64).copy()
    points = source.points[source.icp_sources]
    normals = source.normals[source.icp_sources]
    signed = _signed(source, target)
    finest = min(distances)
    for distance in distances:
        # a coarse stage only has to reach the next one's basin: every second point
        every = 2 if distance > 2.0 * finest else 1
        for _ in range(iterations):
            moved = transform_xyz(points[::every], transform)
            gap, nearest = query_in_order(
                target.tree,
                moved,
                source.query_order("icp_sources", every),
                distance_upper_bound=distance,
            )
            hit = np.flatnonzero(np.isfinite(gap))
            turned = normals[::every][hit] @ transform[:3, :3].T
            cosine = np.einsum("ij,ij->i", turned, target.normals[nearest[hit]])
            keep = hit[(cosine if signed else np.abs(cosine)) >= NORMAL_AGREE]
            if len(keep) < 6:
                break
            p, q, n = moved[keep], target.points[nearest[keep]], target.normals[nearest[keep]]
            residual = np.einsum("ij,ij->i", n, p - q)
            weight = (1.0 - np.minimum((residual / distance) ** 2, 1.0)) ** 2
            centre = p.mean(axis=0)
            jacobian = np.concatenate([np.cross(p - centre, n), n], axis=1)
            hessian = (jacobian * weight[:, None]).T @ jacobian + 1e-9 * np.eye(6)
            step = -np.linalg.solve(hessian, (jacobian * weight[:, None]).T @ residual)
            transform = _exp(step, centre) @ transform
            if max(np.abs(step[:3]).max(), np.abs(step[3:]).max()) < 1e-4:
                break
    return transform


def _exp(step, centre):
    """f64[4, 4]: the rigid motion of a rotation vector ``step[:3]`` about ``centre`` and a
    translation ``step[3:]``."""
    omega, shift = step[:3], step[3:]
    angle = float(np.linalg.norm(omega))
    cross = np.array([[0, -omega[2], omega[1]], [omega[2], 0, -omega[0]], [-omega[1], omega[0], 0]])
    if angle < 1e-12:
        rotation = np.eye(3) + cross
    else:
        cross = cross / angle
        rotation = np.eye(3) + np.sin(angle) * cross + (1 - np.cos(angle)) * cross @ cross
    motion = np.eye(4)
    motion[:3, :3] = rotation
    motion[:3, 3] = centre - rotation @ centre + shift
    return motion


def normal_space_sample(normals, count: int, bins: int = 4) -> np.ndarray:
    """i64[<= count]: indices of points spread evenly over their normal directions.

    Normal-space sampling (Rusinkiewicz and Levoy 2001): the unit normals f64[n, 3] are bucketed
    by their components (``bins`` per axis, either sign the same bucket), and each bucket gives
    an even share of ``count``, evenly spaced within it; a bucket with fewer points gives them
    all and the rest go to the others. Deterministic.
    """
    normals = np.asarray(normals, np.float64)
    signed = normals * np.where(normals[:, 2:3] < 0, -1.0, 1.0)  # a normal and its opposite
    cells = np.clip(np.floor((signed + 1.0) * 0.5 * bins).astype(np.int64), 0, bins - 1)
    key = (cells[:, 0] * bins + cells[:, 1]) * bins + cells[:, 2]
    order = np.argsort(key, kind="stable")
    buckets = np.split(order, np.flatnonzero(np.diff(key[order])) + 1)
    sizes = np.array([len(bucket) for bucket in buckets])
    share = np.zeros(len(buckets), np.int64)
    left = min(int(count), len(normals))
    while left > 0:  # water-filling: equal shares, capped by what each bucket holds
        open_ = np.flatnonzero(share < sizes)
        each = max(1, left // len(open_))
        for b in open_:
            take = min(each, sizes[b] - share[b], left)
            share[b] += take
            left -= take
            if left == 0:
                break
    picked = [
        bucket[np.linspace(0, len(bucket) - 1, n).round().astype(np.int64)]
        for bucket, n in zip(buckets, share)
        if n
    ]
    return np.sort(np.concatenate(picked)) if picked else np.zeros(0, np.int64)


def _signed(a: CameraView, b: CameraView) -> bool:
    """Whether the two views' normals have a side: both clouds are seen from their viewpoints,
    so each normal faces the camera that saw the surface."""
    return a.sees_free_space and b.sees_free_space


def pair_agreement(a: CameraView, b: CameraView, transform, distance: float, stride: int = 1):
    """``a``'s points in ``b`` plus ``b``'s points in ``a``, ``transform`` mapping a -> b."""
    transform = np.asarray(transform, np.float64)
    return a.agreement(b, transform, distance, stride) + b.agreement(
        a, np.linalg.inv(transform), distance, stride
    )
