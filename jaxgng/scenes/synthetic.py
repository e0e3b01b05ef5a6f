"""Coloured scenes the project makes itself, for demos and tests (no downloads).

``room_cloud`` samples a coloured room directly as points. ``room_mesh`` builds a furnished
room as a triangle mesh with per-vertex colours; ``render_rgbd`` casts depth rays into it
(Open3D's ``RaycastingScene``, headless) to make RGB-D frames with sensor-like noise, and
``demo_scene`` puts it together: several virtual RGB-D cameras with overlapping views, their
clouds in their own frames and their true poses.

World frame of the room: metres, z up, floor at z = 0, the room spans x in [0, 5], y in [0, 4].
Cameras use the OpenCV frame (x right, y down, z forward); poses are camera-to-world.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxgng._util.open3d import open3d
from jaxgng.io import Intrinsics, rgbd_to_cloud
from jaxgng.io.poses import _check_transform


def room_cloud(n_points: int = 60_000, *, seed: int = 0, noise: float = 0.003) -> np.ndarray:
    """A coloured room as f32[n, 6]: floor, two walls, a table and a box, with sensor-like noise.

    Every surface has its own colour and a stripe texture, so colour carries information.

    Args:
      n_points: points to sample, spread over the surfaces by area.
      seed: integer seed.
      noise: standard deviation of Gaussian noise on the positions, in metres.
    """
    rng = np.random.default_rng(seed)
    # (origin, edge u, edge v, rgb) rectangles, metres, z up
    surfaces = [
        ((0.0, 0.0, 0.0), (4.0, 0, 0), (0, 3.0, 0), (0.55, 0.45, 0.35)),  # floor
        ((0.0, 3.0, 0.0), (4.0, 0, 0), (0, 0, 2.5), (0.85, 0.85, 0.80)),  # back wall
        ((0.0, 0.0, 0.0), (0, 3.0, 0), (0, 0, 2.5), (0.60, 0.75, 0.85)),  # side wall
        ((1.5, 1.0, 0.75), (1.2, 0, 0), (0, 0.8, 0), (0.70, 0.20, 0.15)),  # table top
        ((3.0, 2.2, 0.0), (0.5, 0, 0), (0, 0, 0.6), (0.20, 0.55, 0.25)),  # box front
        ((3.0, 2.2, 0.6), (0.5, 0, 0), (0, 0.5, 0), (0.15, 0.45, 0.20)),  # box top
    ]
    areas = np.array([np.linalg.norm(np.cross(u, v)) for _, u, v, _ in surfaces])
    counts = rng.multinomial(n_points, areas / areas.sum())
    parts = []
    for (origin, u, v, rgb), count in zip(surfaces, counts):
        a, b = rng.uniform(size=(2, count, 1))
        xyz = np.asarray(origin) + a * np.asarray(u) + b * np.asarray(v)
        stripe = 0.15 * (np.floor(8 * a) % 2)  # texture along u
        colour = np.clip(np.asarray(rgb) - stripe, 0, 1)
        parts.append(np.concatenate([xyz, colour], axis=1))
    cloud = np.concatenate(parts)
    cloud[:, :3] += rng.normal(scale=noise, size=(len(cloud), 3))
    return cloud[rng.permutation(len(cloud))].astype(np.float32)


# --------------------------------------------------------------------------------------------
# A furnished room as a coloured mesh

ROOM_SIZE = (5.0, 4.0, 2.6)  # x, y, z extent in metres
_CELL = 0.04  # mesh grid spacing in metres: the resolution of the per-vertex texture

# Furniture standing on the floor, as axis-aligned boxes (min corner, max corner, rgb, pattern).
# Laid out without symmetry: a rectangular room and a table alone look the same turned by 180
# degrees, which would let a geometric registration flip two cameras.
_FURNITURE = [
    ((4.2, 3.55, 0.0), (4.8, 4.0, 2.6), (0.80, 0.78, 0.74), "plain"),  # pillar on wall y = 4
    ((0.3, 2.9, 0.0), (0.9, 3.6, 0.9), (0.20, 0.55, 0.25), "stripes"),  # green cabinet
    ((2.6, 3.62, 0.0), (3.8, 3.97, 1.8), (0.20, 0.35, 0.75), "shelves"),  # blue bookcase
    ((4.35, 0.6, 0.0), (4.95, 3.2, 0.9), (0.88, 0.88, 0.90), "tiles"),  # kitchen counter
    ((0.25, 0.9, 0.0), (0.85, 2.5, 0.45), (0.50, 0.25, 0.55), "checker"),  # purple sofa seat
    ((0.05, 0.9, 0.0), (0.25, 2.5, 0.9), (0.45, 0.20, 0.50), "checker"),  # sofa back
    ((0.25, 2.3, 0.45), (0.85, 2.5, 0.65), (0.45, 0.20, 0.50), "checker"),  # sofa arm
    ((3.6, 0.9, 0.0), (4.1, 1.4, 0.5), (0.90, 0.55, 0.15), "stripes"),  # orange box
    ((3.05, 1.95, 0.0), (3.5, 2.4, 0.45), (0.15, 0.60, 0.65), "plain"),  # teal chair seat
    ((3.45, 1.95, 0.45), (3.5, 2.4, 0.95), (0.15, 0.60, 0.65), "stripes"),  # chair back
    ((3.85, 3.0, 0.0), (4.15, 3.3, 0.4), (0.65, 0.35, 0.25), "stripes"),  # plant pot
]
# The table: a top on four legs, and things on it.
_TABLE_TOP = ((1.6, 1.8, 0.71), (2.9, 2.6, 0.75), (0.70, 0.20, 0.15), "grain")
_TABLE_LEGS = [
    ((x, y, 0.0), (x + 0.06, y + 0.06, 0.71), (0.30, 0.18, 0.10), "plain")
    for x in (1.65, 2.79)
    for y in (1.85, 2.49)
]
_ON_TABLE = [
    ((1.9, 2.0, 0.75), (2.3, 2.25, 0.95), (0.95, 0.95, 0.30), "stripes"),  # a box
    ((2.5, 2.3, 0.75), (2.6, 2.4, 1.05), (0.30, 0.30, 0.35), "plain"),  # a vase
]
# Flat things on the walls, a few cm proud of them (door, window, picture).
_WALL_THINGS = [
    ((0.0, 0.1, 0.0), (0.03, 0.8, 2.05), (0.40, 0.25, 0.12), "grain"),  # door, wall x = 0
    ((4.97, 1.0, 1.2), (5.0, 2.6, 2.1), (0.75, 0.85, 0.95), "window"),  # window, wall x = 5
    ((1.0, 3.97, 1.2), (2.2, 4.0, 1.9), (0.85, 0.75, 0.20), "checker"),  # picture, wall y = 4
]
_BALL = ((1.4, 3.3, 0.25), 0.25, (0.95, 0.85, 0.10))  # centre, radius, rgb
_PLANT = ((4.0, 3.15, 0.7), 0.3, (0.20, 0.60, 0.15))  # foliage over the pot

FLOOR_AREA = ROOM_SIZE[0] * ROOM_SIZE[1]  # m^2


def floor_footprints() -> list[tuple[float, float, float, float]]:
    """(x0, y0, x1, y1) world rectangles of the floor covered by furniture (table included)."""
    boxes = [*_FURNITURE, _TABLE_TOP]
    footprints = [(low[0], low[1], high[0], high[1]) for low, high, _, _ in boxes]
    (cx, cy, _), radius, _ = _BALL
    return [*footprints, (cx - radius, cy - radius, cx + radius, cy + radius)]


def free_floor_mask(xy) -> np.ndarray:
    """bool[n]: which world points (x, y) lie on the floor and outside every footprint.

    Args:
      xy: f[n, 2 | 3] world coordinates (only x and y are read).
    """
    xy = np.asarray(xy, np.float64)[:, :2]
    inside = (xy[:, 0] >= 0) & (xy[:, 0] <= ROOM_SIZE[0]) & (xy[:, 1] >= 0)
    inside &= xy[:, 1] <= ROOM_SIZE[1]
    for x0, y0, x1, y1 in floor_footprints():
        inside &= ~((xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1))
    return inside


def free_floor_area(resolution: float = 0.01) -> float:
    """m^2 of floor not under furniture (rasterised at ``resolution`` metres)."""
    xs = np.arange(resolution / 2, ROOM_SIZE[0], resolution)
    ys = np.arange(resolution / 2, ROOM_SIZE[1], resolution)
    grid = np.stack(np.meshgrid(xs, ys, indexing="ij"), -1).reshape(-1, 2)
    return float(free_floor_mask(grid).sum() * resolution**2)


def _pattern(name: str, a: np.ndarray, b: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """f64[n] brightness offsets of a surface texture at surface coordinates (a, b) in metres."""
    if name == "stripes":
        return 0.12 * (np.floor(a / 0.1) % 2) - 0.06
    if name == "checker":
        return 0.14 * ((np.floor(a / 0.15) + np.floor(b / 0.15)) % 2) - 0.07
    if name == "shelves":
        return -0.25 * (np.mod(b, 0.45) < 0.05)
    if name == "grain":
        return 0.08 * np.sin(2 * np.pi * (b / 0.09 + 0.3 * np.sin(a / 0.4)))
    if name == "window":
        frame = (np.mod(a, 0.7) < 0.06) | (np.mod(b, 0.55) < 0.06)
        return np.where(frame, -0.45, 0.0)
    if name == "planks":
        plank = np.floor(b / 0.2)
        offsets = rng.uniform(-0.08, 0.08, size=int(plank.max()) + 2)
        seam = np.mod(b, 0.2) < 0.012
        return offsets[plank.astype(int)] - 0.2 * seam + 0.03 * np.sin(a / 0.05 + plank)
    if name == "tiles":
        grout = (np.mod(a, 0.15) < 0.012) | (np.mod(b, 0.15) < 0.012)
        return np.where(grout, -0.3, 0.0)
    if name == "wallpaper":
        return 0.07 * (np.mod(a, 0.32) < 0.12) + 0.03 * np.sin(b / 0.11)
    return np.zeros_like(a)


def _quad(origin, u, v, rgb, pattern, rng, cell=_CELL):
    """A gridded rectangle origin + a u + b v (a, b in [0, 1]) with per-vertex colours."""
    origin, u, v = (np.asarray(x, np.float64) for x in (origin, u, v))
    nu = max(1, int(np.ceil(np.linalg.norm(u) / cell)))
    nv = max(1, int(np.ceil(np.linalg.norm(v) / cell)))
    a, b = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1), indexing="ij")
    a, b = a.ravel(), b.ravel()
    vertices = origin + a[:, None] * u + b[:, None] * v
    shade = _pattern(pattern, a * np.linalg.norm(u), b * np.linalg.norm(v), rng)
    shade = shade + rng.normal(scale=0.025, size=len(a))  # the seed's own texture noise
    colours = np.clip(np.asarray(rgb)[None, :] + shade[:, None], 0, 1)
    index = np.arange((nu + 1) * (nv + 1)).reshape(nu + 1, nv + 1)
    corner = index[:-1, :-1].ravel()
    right, up, diagonal = index[1:, :-1].ravel(), index[:-1, 1:].ravel(), index[1:, 1:].ravel()
    triangles = np.concatenate(
        [np.stack([corner, right, diagonal], 1), np.stack([corner, diagonal, up], 1)]
    )
    return vertices, triangles, colours


def _box(low, high, rgb, pattern, rng, skip_bottom=True):
    """The faces of an axis-aligned box, each a gridded quad."""
    (x0, y0, z0), (x1, y1, z1) = low, high
    dx, dy, dz = x1 - x0, y1 - y0, z1 - z0
    faces = [
        ((x0, y0, z1), (dx, 0, 0), (0, dy, 0)),  # top
        ((x0, y0, z0), (dx, 0, 0), (0, 0, dz)),  # y = y0
        ((x0, y1, z0), (dx, 0, 0), (0, 0, dz)),  # y = y1
        ((x0, y0, z0), (0, dy, 0), (0, 0, dz)),  # x = x0
        ((x1, y0, z0), (0, dy, 0), (0, 0, dz)),  # x = x1
    ]
    if not skip_bottom:
        faces.append(((x0, y0, z0), (dx, 0, 0), (0, dy, 0)))
    return [_quad(o, u, v, rgb, pattern, rng) for o, u, v in faces]


def _sphere(centre, radius, rgb, rng):
    o3d = open3d()
    sphere = o3d.geometry.TriangleMesh.create_sphere(radius=radius, resolution=24)
    vertices = np.asarray(sphere.vertices) + np.asarray(centre)
    relative = vertices - np.asarray(centre)
    # a beach ball: six coloured segments around the vertical axis
    segment = np.floor((np.arctan2(relative[:, 1], relative[:, 0]) + np.pi) / (np.pi / 3)) % 2
    shade = -0.35 * segment + rng.normal(scale=0.02, size=len(vertices))
    colours = np.clip(np.asarray(rgb)[None, :] + shade[:, None], 0, 1)
    return vertices, np.asarray(sphere.triangles), colours


def room_mesh(seed: int = 0):
    """A furnished room as an Open3D ``TriangleMesh`` with per-vertex colours.

    Floor (planks), four walls (each its own colour, wallpaper stripes) with a pillar, a door,
    a window and a picture; a table on legs, a chair, a cabinet, a bookcase, a kitchen counter,
    a sofa, a box and a ball, each with a distinct colour and texture, laid out without
    symmetry (so that no view matches another turned around). The geometry is fixed; ``seed``
    varies the texture noise. The mesh is a grid of about 4 cm cells, so the texture has that
    resolution.

    Args:
      seed: integer seed of the texture noise.

    Returns:
      ``open3d.geometry.TriangleMesh`` in the room's world frame (metres, z up).
    """
    rng = np.random.default_rng(seed)
    sx, sy, sz = ROOM_SIZE
    parts = [
        _quad((0, 0, 0), (sx, 0, 0), (0, sy, 0), (0.55, 0.42, 0.30), "planks", rng),  # floor
        _quad((0, sy, 0), (sx, 0, 0), (0, 0, sz), (0.85, 0.82, 0.70), "wallpaper", rng),
        _quad((0, 0, 0), (sx, 0, 0), (0, 0, sz), (0.70, 0.80, 0.70), "wallpaper", rng),
        _quad((0, 0, 0), (0, sy, 0), (0, 0, sz), (0.60, 0.72, 0.85), "wallpaper", rng),
        _quad((sx, 0, 0), (0, sy, 0), (0, 0, sz), (0.88, 0.70, 0.65), "wallpaper", rng),
    ]
    for low, high, rgb, pattern in [
        *_FURNITURE,
        _TABLE_TOP,
        *_TABLE_LEGS,
        *_ON_TABLE,
        *_WALL_THINGS,
    ]:
        parts += _box(low, high, rgb, pattern, rng)
    parts.append(_sphere(*_BALL, rng))
    parts.append(_sphere(*_PLANT, rng))
    return _mesh_of(parts)


def _mesh_of(parts):
    """One Open3D ``TriangleMesh`` of ``(vertices, triangles, colours)`` parts."""
    vertices, triangles, colours, offset = [], [], [], 0
    for part_vertices, part_triangles, part_colours in parts:
        vertices.append(part_vertices)
        triangles.append(part_triangles + offset)
        colours.append(part_colours)
        offset += len(part_vertices)
    o3d = open3d()
    mesh = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(np.concatenate(vertices)),
        o3d.utility.Vector3iVector(np.concatenate(triangles).astype(np.int32)),
    )
    mesh.vertex_colors = o3d.utility.Vector3dVector(np.concatenate(colours))
    return mesh


# A room whose middle is 4-fold symmetric and whose sides are not: the typical rig of cameras in
# the corners looking at a coffee table on a rug. Turned by 90 or 180 degrees about the table's
# axis, a view's middle fits another's as well as the truth or better; only its periphery (the
# sofa, the bookcase, the cabinet, walls of different colours) tells the poses apart.
SYMMETRIC_ROOM = (6.0, 6.0, 2.6)
SYMMETRIC_CENTRE = (3.0, 3.0)
_SQUARE_TABLE = [
    ((2.4, 2.4, 0.40), (3.6, 3.6, 0.45), (0.35, 0.22, 0.14), "plain"),  # top
    *[
        ((x, y, 0.01), (x + 0.08, y + 0.08, 0.40), (0.30, 0.18, 0.10), "plain")
        for x in (2.45, 3.47)
        for y in (2.45, 3.47)
    ],
    ((2.85, 2.85, 0.45), (3.15, 3.15, 0.55), (0.85, 0.85, 0.85), "plain"),  # a bowl, centred
]
_RUG = ((1.8, 1.8, 0.0), (4.2, 4.2, 0.01), (0.88, 0.86, 0.80), "plain")
_PERIPHERY = [
    ((1.6, 5.0, 0.0), (4.4, 5.9, 0.45), (0.92, 0.92, 0.90), "checker"),  # white sofa seat
    ((1.6, 5.7, 0.0), (4.4, 5.95, 0.85), (0.90, 0.90, 0.88), "checker"),  # sofa back
    ((5.55, 1.0, 0.0), (5.95, 2.8, 1.8), (0.20, 0.35, 0.75), "shelves"),  # blue bookcase
    ((0.1, 0.1, 0.0), (0.8, 0.6, 1.1), (0.20, 0.55, 0.25), "stripes"),  # green cabinet
    ((0.1, 4.6, 0.0), (0.5, 5.0, 1.5), (0.65, 0.35, 0.25), "stripes"),  # a lamp column
    ((2.0, 0.0, 1.0), (3.6, 0.04, 2.1), (0.75, 0.85, 0.95), "window"),  # window, wall y = 0
]


def symmetric_room_mesh(seed: int = 0, *, periphery: bool = True):
    """The room of ``symmetric_scene`` as an Open3D ``TriangleMesh`` (z up, metres).

    With ``periphery=False`` only a plain floor, the rug and the table are left: the scene is
    then 4-fold symmetric as a whole, and no check can tell a camera turned by 90 degrees about
    the table's axis from the truth.
    """
    rng = np.random.default_rng(seed)
    sx, sy, sz = SYMMETRIC_ROOM
    floor = ((0, 0, 0), (sx, 0, 0), (0, sy, 0), (0.55, 0.40, 0.28))
    if not periphery:
        return _mesh_of(
            [_quad(*floor, "plain", rng)]
            + [
                q
                for low, high, rgb, _ in [_RUG, *_SQUARE_TABLE]
                for q in _box(low, high, rgb, "plain", rng)
            ]
        )
    parts = [
        _quad(*floor, "planks", rng),
        _quad((0, sy, 0), (sx, 0, 0), (0, 0, sz), (0.85, 0.82, 0.70), "wallpaper", rng),
        _quad((0, 0, 0), (sx, 0, 0), (0, 0, sz), (0.70, 0.80, 0.70), "plain", rng),
        _quad((0, 0, 0), (0, sy, 0), (0, 0, sz), (0.60, 0.72, 0.85), "wallpaper", rng),
        _quad((sx, 0, 0), (0, sy, 0), (0, 0, sz), (0.88, 0.70, 0.65), "plain", rng),
    ]
    for low, high, rgb, pattern in [_RUG, *_SQUARE_TABLE, *_PERIPHERY]:
        parts += _box(low, high, rgb, pattern, rng)
    return _mesh_of(parts)


# --------------------------------------------------------------------------------------------
# Virtual RGB-D cameras


@dataclasses.dataclass(frozen=True)
class SensorNoise:
    """What a structured-light RGB-D sensor does to a perfect rendering.

    Attributes:
      depth_sigma: Gaussian depth noise, as a fraction of the depth (0.003: 6 mm at 2 m).
      dropout: fraction of pixels that lose their depth at random.
      grazing_deg: pixels whose ray meets the surface more than this far from its normal lose
        their depth (structured light fails at grazing angles).
      color_sigma: Gaussian noise on each colour channel (colours stay in [0, 1]).
      depth_unit: metres per raw depth unit (0.001: millimetres, as Kinect PNGs store it).
    """

    depth_sigma: float = 0.003
    dropout: float = 0.02
    grazing_deg: float = 80.0
    color_sigma: float = 0.01
    depth_unit: float = 0.001

    def __post_init__(self):
        for name in ("depth_sigma", "dropout", "color_sigma"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"SensorNoise.{name} must be a finite number >= 0; got {value}")
        if not self.dropout < 1:
            raise ValueError(f"SensorNoise.dropout must be below 1; got {self.dropout}")
        if not 0 < self.grazing_deg <= 90:
            raise ValueError(f"SensorNoise.grazing_deg must be in (0, 90]; got {self.grazing_deg}")
        if not (np.isfinite(self.depth_unit) and self.depth_unit > 0):
            raise ValueError(f"SensorNoise.depth_unit must be positive; got {self.depth_unit}")


# No noise at all, but the same millimetre depth units: exact renderings for tests.
NO_NOISE = SensorNoise(depth_sigma=0.0, dropout=0.0, grazing_deg=90.0, color_sigma=0.0)

# The demo's virtual camera: a Kinect-like 62 x 49 degree field of view at 320 x 240 pixels.
DEMO_INTRINSICS = Intrinsics(fx=262.5, fy=262.5, cx=159.5, cy=119.5, width=320, height=240)


def _raycasting_scene(mesh):
    o3d = open3d()
    if isinstance(mesh, o3d.geometry.TriangleMesh):
        if not mesh.has_triangles():
            raise ValueError("the mesh has no triangles")
        tensor_mesh = o3d.t.geometry.TriangleMesh.from_legacy(mesh)
    else:
        raise TypeError(f"mesh must be an open3d.geometry.TriangleMesh; got {type(mesh)}")
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(tensor_mesh)
    return scene


def render_rgbd(
    mesh,
    intrinsics: Intrinsics,
    camera_to_world,
    *,
    noise: SensorNoise | None = SensorNoise(),  # noqa: B008 (frozen, so sharing is safe)
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Render a coloured mesh from a pinhole camera, as an RGB-D sensor would see it.

    Each pixel (u, v) casts the ray through camera direction ((u - cx) / fx, (v - cy) / fy, 1)
    (the exact inverse of ``jaxgng.io.rgbd_to_cloud``), so the depth is the hit's camera z.
    Colours come from the mesh's vertex colours, interpolated at the hit; they do not depend
    on the viewpoint (no shading), as for a well-exposed colour camera.

    Args:
      mesh: ``open3d.geometry.TriangleMesh`` with vertex colours (grey where it has none).
      intrinsics: the camera, with width and height.
      camera_to_world: f64[4, 4] pose (OpenCV camera frame: x right, y down, z forward).
      noise: a ``SensorNoise``, or None for an exact rendering (millimetre depth units).
      seed: integer seed of the noise.

    Returns:
      color: f32[H, W, 3] in [0, 1] (black where no surface is hit).
      depth: u16[H, W] in ``noise.depth_unit`` (millimetres by default); 0 = no depth.
    """
    if not isinstance(intrinsics, Intrinsics):
        raise TypeError(f"intrinsics must be a jaxgng.io.Intrinsics; got {type(intrinsics)}")
    if intrinsics.width is None or intrinsics.height is None:
        raise ValueError("render_rgbd needs the image size: give the Intrinsics width and height")
    pose = _check_transform(np.asarray(camera_to_world, np.float64), "camera_to_world")
    noise = NO_NOISE if noise is None else noise
    if not isinstance(noise, SensorNoise):
        raise TypeError(f"noise must be a SensorNoise or None; got {type(noise).__name__}")
    o3d = open3d()
    scene = _raycasting_scene(mesh)
    width, height = intrinsics.width, intrinsics.height
    u, v = np.meshgrid(np.arange(width), np.arange(height))
    directions_camera = np.stack(
        [
            (u - intrinsics.cx) / intrinsics.fx,
            (v - intrinsics.cy) / intrinsics.fy,
            np.ones(u.shape),
        ],
        axis=-1,
    )
    directions = directions_camera @ pose[:3, :3].T  # camera z stays the unit of t_hit
    origins = np.broadcast_to(pose[:3, 3], directions.shape)
    rays = np.concatenate([origins, directions], axis=-1).astype(np.float32)
    hits = scene.cast_rays(o3d.core.Tensor(rays))
    z = hits["t_hit"].numpy().astype(np.float64)
    hit = np.isfinite(z)
    triangle = np.where(hit, hits["primitive_ids"].numpy(), 0).astype(np.int64)
    barycentric = hits["primitive_uvs"].numpy().astype(np.float64)
    normals = hits["primitive_normals"].numpy().astype(np.float64)

    triangles = np.asarray(mesh.triangles)[triangle]  # [H, W, 3] vertex indices
    if mesh.has_vertex_colors():
        vertex_colours = np.asarray(mesh.vertex_colors)
    else:
        vertex_colours = np.full((len(mesh.vertices), 3), 0.5)
    weights = np.stack(
        [1 - barycentric[..., 0] - barycentric[..., 1], barycentric[..., 0], barycentric[..., 1]],
        axis=-1,
    )
    color = np.einsum("hwk,hwkc->hwc", weights, vertex_colours[triangles])
    color = np.where(hit[..., None], color, 0.0)

    rng = np.random.default_rng(seed)
    if noise.depth_sigma > 0:
        z = z * (1 + noise.depth_sigma * rng.standard_normal(z.shape))
    valid = hit & (z > 0)
    if noise.dropout > 0:
        valid &= rng.uniform(size=z.shape) >= noise.dropout
    if noise.grazing_deg < 90:
        unit_directions = directions / np.linalg.norm(directions, axis=-1, keepdims=True)
        cosine = np.abs(np.sum(unit_directions * normals, axis=-1))
        valid &= cosine >= np.cos(np.deg2rad(noise.grazing_deg))
    raw = np.round(np.where(valid, z, 0.0) / noise.depth_unit)
    depth = np.where(raw <= np.iinfo(np.uint16).max, raw, 0).astype(np.uint16)
    if noise.color_sigma > 0:
        # nothing is there where no ray hit: that stays black
        color = color + np.where(hit[..., None], noise.color_sigma, 0.0) * rng.standard_normal(
            color.shape
        )
    return np.clip(color, 0, 1).astype(np.float32), depth


def look_at(position, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """f64[4, 4] camera-to-world pose of an OpenCV camera at ``position`` looking at ``target``.

    The camera's x axis (right) is level, its y axis (down) points away from ``up``.
    """
    position, target, up = (np.asarray(x, np.float64) for x in (position, target, up))
    forward = target - position
    if np.linalg.norm(forward) < 1e-9:
        raise ValueError("the camera position and its target coincide")
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, up)
    if np.linalg.norm(right) < 1e-9:
        raise ValueError("the camera looks straight along up: give another up vector")
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([right, down, forward], axis=1)
    pose[:3, 3] = position
    return pose


def demo_cameras(n: int = 4, seed: int = 0) -> list[np.ndarray]:
    """Camera-to-world poses of ``n`` cameras in the room, with overlapping views of its middle.

    The cameras stand on an arc of an ellipse near the front and side walls (1.4 to 1.8 m
    high), up to 40 degrees apart and 140 degrees in all, as cameras mounted around one side
    of a room would be, and look down at the table and the furniture behind it. Neighbouring
    views differ by roughly 30 to 60 degrees and overlap on the floor, the furniture and the
    walls. ``seed`` jitters positions (up to 0.2 m), angles, targets (up to 0.25 m) and heights.

    Args:
      n: number of cameras (1 to 12).
      seed: integer seed.

    Returns:
      ``n`` f64[4, 4] camera-to-world matrices (OpenCV camera frame), in order along the arc.
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 1 <= n <= 12:
        raise ValueError(f"n must be an int from 1 to 12; got {n!r}")
    rng = np.random.default_rng(seed)
    sx, sy, _ = ROOM_SIZE
    centre = np.array([sx / 2, sy / 2])
    spread = np.deg2rad(min(140.0, 40.0 * (n - 1)))
    angles = np.deg2rad(270.0) + spread * (np.linspace(-0.5, 0.5, n) if n > 1 else np.zeros(1))
    poses = []
    for angle in angles + rng.uniform(-0.08, 0.08, size=n):
        ground = centre + np.array([0.42 * sx, 0.45 * sy]) * [np.cos(angle), np.sin(angle)]
        ground = np.clip(ground + rng.uniform(-0.2, 0.2, size=2), 0.25, [sx - 0.25, sy - 0.25])
        position = np.array([*ground, rng.uniform(1.4, 1.8)])
        aim = centre + np.array([0.0, 0.5]) + rng.uniform(-0.25, 0.25, size=2)
        poses.append(look_at(position, [*aim, rng.uniform(0.4, 0.7)]))
    return poses


def demo_scene(
    n_cameras: int = 4,
    seed: int = 0,
    *,
    intrinsics: Intrinsics = DEMO_INTRINSICS,
    noise: SensorNoise | None = SensorNoise(),  # noqa: B008 (frozen)
) -> dict:
    """The demo: virtual RGB-D cameras around the furnished room, each cloud in its own frame.

    Args:
      n_cameras: number of cameras (``demo_cameras``).
      seed: integer seed of the texture, the camera placement and the sensor noise.
      intrinsics: the cameras (with width and height); 320 x 240 by default.
      noise: the sensor noise (None: exact).

    Returns:
      A dict with
        clouds: list of f32[D_i, 6] (xyz in metres + rgb in [0, 1]), camera i's own frame.
        poses: list of f64[4, 4] true camera-to-world poses (``X_world = P_i @ X_cam_i``); the
          pose of camera i in camera 0's frame is ``inv(poses[0]) @ poses[i]``.
        intrinsics: the ``Intrinsics``.
        images: list of (color f32[H, W, 3], depth u16[H, W] in millimetres).
        up: f64[3] the world's up direction (0, 0, 1), opposite to gravity.
        floor_area, free_floor_area: m^2 of the room's floor, and of it not under furniture.
    """
    mesh = room_mesh(seed)
    poses = demo_cameras(n_cameras, seed)
    return {
        **_render_views(mesh, poses, intrinsics, noise, seed),
        "floor_area": FLOOR_AREA,
        "free_floor_area": free_floor_area(),
    }


def symmetric_cameras(n: int = 4, seed: int = 0, *, distance: float = 2.3) -> list[np.ndarray]:
    """Camera-to-world poses of ``n`` cameras around the symmetric room's table, 1.6 m high,
    ``distance`` m from its axis, evenly spread in azimuth (from 45 degrees, jittered by up to 5
    degrees by ``seed``), each looking at the table."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 2 <= n <= 8:
        raise ValueError(f"n must be an int from 2 to 8; got {n!r}")
    rng = np.random.default_rng(seed)
    cx, cy = SYMMETRIC_CENTRE
    poses = []
    for k in range(n):
        azimuth = np.deg2rad(45.0 + 360.0 * k / n + rng.uniform(-5.0, 5.0))
        position = [cx + distance * np.cos(azimuth), cy + distance * np.sin(azimuth), 1.6]
        poses.append(look_at(position, [cx, cy, 0.3]))
    return poses


def symmetric_scene(
    n_cameras: int = 4,
    seed: int = 0,
    *,
    intrinsics: Intrinsics = DEMO_INTRINSICS,
    noise: SensorNoise | None = SensorNoise(),  # noqa: B008 (frozen)
    periphery: bool = True,
) -> dict:
    """Cameras around a square table on a square rug, in a room whose sides differ.

    Like ``demo_scene`` (the same keys: ``clouds`` in each camera's frame, true ``poses``,
    ``intrinsics``, ``images``, ``up``), for the room of ``symmetric_room_mesh``: the symmetric
    middle makes a view turned by 90 or 180 degrees about the table's axis fit another view
    as well as the truth, or better. ``periphery=False`` leaves the floor, rug and table alone.
    """
    mesh = symmetric_room_mesh(seed, periphery=periphery)
    poses = symmetric_cameras(n_cameras, seed)
    return _render_views(mesh, poses, intrinsics, noise, seed)


def _render_views(mesh, poses, intrinsics, noise, seed) -> dict:
    images, clouds = [], []
    for index, pose in enumerate(poses):
        camera_seed = int(np.random.SeedSequence([seed, index]).generate_state(1)[0])
        color, depth = render_rgbd(mesh, intrinsics, pose, noise=noise, seed=camera_seed)
        images.append((color, depth))
        unit = (noise or NO_NOISE).depth_unit
        clouds.append(rgbd_to_cloud(color, depth, intrinsics, depth_scale=1.0 / unit))
    return {
        "clouds": clouds,
        "poses": poses,
        "intrinsics": intrinsics,
        "images": images,
        "up": np.array([0.0, 0.0, 1.0]),
    }
