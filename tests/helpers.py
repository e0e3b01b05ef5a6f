"""What the tests of more than one file share: small configs and clouds, states, damaged and
hand-written files, the registration tests' maps and poses, the command line, and a fake
``MultiViewResult``. Shared fixtures are in tests/conftest.py; helpers of one file stay there.
"""

import os
import subprocess
import zlib
from pathlib import Path
from types import SimpleNamespace

import jax.numpy as jnp
import numpy as np

import jaxgng
from jaxgng._util.open3d import open3d
from jaxgng.gng.state import GNGState

ROOT = Path(__file__).resolve().parent.parent  # the repository

# --- configs and clouds ------------------------------------------------------------------------

SMALL = jaxgng.GNGConfig(max_nodes=64, n_starts=4, n_phases=3, chunk_size=128)
# Small enough to compile in seconds, large enough to grow a map over several epochs.
TINY = jaxgng.GNGConfig(
    max_nodes=48, n_starts=4, n_phases=2, learnings_per_phase=1, max_epochs=4, chunk_size=128
)


def cloud(seed=0, n=3000, colour=True):
    """A gently curved 2 x 2 sheet, f32[n, 6] (xyz, then colours from the position) or f32[n, 3]."""
    rng = np.random.default_rng(seed)
    a = rng.uniform(-1, 1, (n, 2))
    xyz = np.c_[a, 0.2 * np.sin(2 * a[:, 0])]
    rgb = (xyz - xyz.min(0)) / np.ptp(xyz, 0)
    return np.c_[xyz, rgb].astype(np.float32) if colour else xyz.astype(np.float32)


def sheet(seed, n):
    """``cloud(seed, n)``: the sheet with colours."""
    return cloud(seed, n)


def sheet_xyz(seed, n):
    """``cloud(seed, n, colour=False)``: the sheet's xyz alone."""
    return cloud(seed, n, colour=False)


# --- states ------------------------------------------------------------------------------------


def random_state(seed, m=32, n_active=20, f=6):
    """A random GNGState of ``n_active`` of ``m`` slots, and a batch (with padding) to learn."""
    rng = np.random.default_rng(seed)
    active = np.zeros(m, bool)
    active[rng.choice(m, n_active, replace=False)] = True
    weights = np.where(active[:, None], rng.uniform(0, 1, (m, f)), 0).astype(np.float32)
    upper = np.triu(rng.uniform(size=(m, m)) < 0.15, 1)
    edges = (upper | upper.T) & active[:, None] & active[None, :]
    error = np.where(active, rng.uniform(0, 2, m), 0).astype(np.float32)
    fresh = active & (rng.uniform(size=m) < 0.2)
    state = jaxgng.GNGState(
        weights=jnp.asarray(weights),
        error=jnp.asarray(error),
        active=jnp.asarray(active),
        edges=jnp.asarray(edges),
        fresh=jnp.asarray(fresh),
    )
    batch = rng.uniform(0, 1, (300, f)).astype(np.float32)
    valid = rng.uniform(size=300) < 0.9
    return state, batch, valid


def check_invariants(state):
    edges, active = np.asarray(state.edges), np.asarray(state.active)
    assert np.array_equal(edges, edges.T), "edges not symmetric"
    assert not edges.diagonal().any(), "self loop"
    assert not edges[~active].any(), "edge touches a free slot"
    assert active.sum() <= active.shape[-1]
    assert np.isfinite(np.asarray(state.weights)).all()
    assert np.isfinite(np.asarray(state.error)).all()


def small_state(m=12, seed=0):
    rng = np.random.default_rng(seed)
    weights = rng.uniform(0, 1, (m, 6)).astype(np.float32)
    upper = np.triu(rng.uniform(size=(m, m)) < 0.3, 1)
    return GNGState(
        weights=weights,
        error=np.zeros(m, np.float32),
        active=np.ones(m, bool),
        edges=upper | upper.T,
        fresh=np.zeros(m, bool),
    )


# --- files: written by hand, damaged, listed ---------------------------------------------------

# every cloud format Open3D writes, and its options (the fault suite)
CLOUD_KINDS = {
    "binary.ply": {},
    "ascii.ply": {"write_ascii": True},
    "binary.pcd": {},
    "ascii.pcd": {"write_ascii": True},
    "compressed.pcd": {"compressed": True},
    "cloud.pts": {},
}
INTRINSICS = "525.0 0 319.5\n0 525.0 239.5\n0 0 1\n"


def cloud_points(n=300, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1, 1, (n, 3)), rng.uniform(0, 1, (n, 3))


def write_open3d_cloud(path, xyz, rgb=None, **options):
    o3d = open3d()
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
    if rgb is not None:
        pcd.colors = o3d.utility.Vector3dVector(rgb)
    assert o3d.io.write_point_cloud(str(path), pcd, **options)
    return path


def cut(source, target, length):
    target.write_bytes(source.read_bytes()[:length])
    return target


def png_bytes(image):
    """A PNG written by hand (8-bit RGB or 16-bit grey), so the test does not trust a writer."""
    height, width = image.shape[:2]
    if image.dtype == np.uint16:
        kind, rows = 0, image.astype(">u2").reshape(height, -1).view(np.uint8)
    else:
        kind, rows = 2, image.reshape(height, -1)
    raw = b"".join(b"\x00" + row.tobytes() for row in rows)

    def chunk(name, body):
        return (
            len(body).to_bytes(4, "big") + name + body + zlib.crc32(name + body).to_bytes(4, "big")
        )

    header = width.to_bytes(4, "big") + height.to_bytes(4, "big")
    header += bytes([16 if image.dtype == np.uint16 else 8, kind, 0, 0, 0])
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", header)
        + chunk(b"IDAT", zlib.compress(raw))
        + chunk(b"IEND", b"")
    )


def files(folder):
    """Every name in ``folder``, hidden temporaries included."""
    return sorted(p.name for p in Path(folder).iterdir())


def mount_tmpfs(folder: Path, options: str) -> bool:
    """Mount a tmpfs with ``options`` on ``folder`` (made if missing): True if it could (root)."""
    folder.mkdir(exist_ok=True)
    if os.geteuid() != 0:
        return False
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(folder)], capture_output=True
    )
    return done.returncode == 0


# --- the registration tests' maps and poses ------------------------------------------------------

ROOM_CENTRE = np.array([2.0, 1.5, 1.2])  # a sensor position inside the synthetic room
# Every map of the registration tests is fitted to a cloud of FIT_POINTS points with the default
# config (the xdist group "default_fit_50k" keeps them on one worker: one compilation per run).
FIT_POINTS = 50_000


def fit_map(cloud, seed):
    """2000-node GNG map of a random FIT_POINTS-point subset of ``cloud``."""
    rng = np.random.default_rng(seed)
    subset = cloud[rng.permutation(len(cloud))[:FIT_POINTS]]
    return np.asarray(jaxgng.export_graph(jaxgng.fit(subset, seed=seed))[0])


def rigid(angle_deg, axis, translation):
    """4x4 rotation about ``axis`` by ``angle_deg`` (Rodrigues), then ``translation``."""
    axis = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    angle = np.radians(angle_deg)
    transform = np.eye(4)
    transform[:3, :3] = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k
    transform[:3, 3] = translation
    return transform


def pose_errors(estimate, truth):
    """(degrees, metres); rotations projected onto SO(3) first (the data README's advice)."""

    def project(rotation):
        u, _, vt = np.linalg.svd(rotation)
        return u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt

    delta = project(estimate[:3, :3]).T @ project(truth[:3, :3])
    angle = np.degrees(np.arccos(np.clip((np.trace(delta) - 1) / 2, -1, 1)))
    return float(angle), float(np.linalg.norm(estimate[:3, 3] - truth[:3, 3]))


# --- the calibration tests' oracle registration ---------------------------------------------
# exact correspondences through point ids coded in the colour, and a strip of cameras for it


def random_pose(rng, shift=2.0):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    rotation = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = rng.uniform(-shift, shift, 3)
    return pose


def moved(points, pose):
    out = points.copy()
    out[:, :3] = points[:, :3] @ pose[:3, :3].T + pose[:3, 3]
    return out.astype(np.float32)


N_WORLD = 4000


def strip_world(rng):
    xyz = rng.uniform([0, 0, 0], [10, 1, 1], size=(N_WORLD, 3))
    ids = np.arange(N_WORLD)
    rgb = np.stack([ids / N_WORLD, (ids % 7) / 7, np.full(N_WORLD, 0.5)], axis=1)
    return np.concatenate([xyz, rgb], axis=1)


def point_ids(points):
    return np.round(points[:, 3] * N_WORLD).astype(int)


def oracle_register(source, target, seed):
    """Kabsch on the points both clouds share (same id), fitness = shared / source size."""
    del seed
    common, s_index, t_index = np.intersect1d(
        point_ids(source), point_ids(target), return_indices=True
    )
    fitness = len(common) / len(source)
    if len(common) < 3:
        return SimpleNamespace(transform=np.eye(4), fitness=0.0, inlier_rmse=0.0, success=False)
    a, b = source[s_index, :3].astype(np.float64), target[t_index, :3].astype(np.float64)
    ca, cb = a.mean(0), b.mean(0)
    u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    rotation = vt.T @ np.diag([1, 1, d]) @ u.T
    transform = np.eye(4)
    transform[:3, :3], transform[:3, 3] = rotation, cb - rotation @ ca
    return SimpleNamespace(
        transform=transform, fitness=fitness, inlier_rmse=0.0, success=fitness >= 0.1
    )


WINDOWS = [(0, 4), (3, 7), (6, 10), (2, 5.5)]


def strip_cameras(seed, order):
    """Four cameras on overlapping windows of the strip, one seeing other points only."""
    rng = np.random.default_rng(seed)
    world = strip_world(rng)
    views, truths = [], []
    for low, high in WINDOWS:
        views.append(world[(world[:, 0] >= low) & (world[:, 0] <= high)])
    lonely = rng.uniform([20, 0, 0], [22, 1, 1], size=(300, 3))  # ids clash with nothing seen
    lonely_rgb = np.stack([np.full(300, 0.9999), np.zeros(300), np.ones(300)], axis=1)
    views.append(np.concatenate([lonely, lonely_rgb], axis=1))
    clouds = []
    for view in views:
        truth = random_pose(rng)  # camera -> world
        clouds.append(moved(view, np.linalg.inv(truth)))
        truths.append(truth)
    clouds = [clouds[i] for i in order]
    truths = [truths[i] for i in order]
    return clouds, truths


# --- the command line --------------------------------------------------------------------------


def run(capsys, *argv):
    """``jaxgng ARGV`` in this process: (exit code, stdout, stderr), never a traceback."""
    from jaxgng.cli import main

    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err
    return code, out, err


# --- a calibration without fitting or registering ------------------------------------------------


def fake_result(poses, cameras=None, reference=0, clouds=None, spacing=0.08):
    """The MultiViewResult build_map would return for these poses (camera -> reference camera).

    With ``clouds``, each camera's map is its cloud voxel-averaged at ``spacing`` with edges
    between near nodes, merged under the poses; without, the maps and the merged map are empty
    (what the exports read: the poses, the reference, the verdicts). ``cameras`` (one verdict
    row per camera) defaults to camera 0 the reference and every other camera placed.
    """
    from scipy.spatial import cKDTree

    from jaxgng._util.geometry import voxel
    from jaxgng.calibration.result import MultiViewResult, merge_outputs

    if cameras is None:
        cameras = [
            {"status": "reference" if c == 0 else "placed", "reason": ""} for c in range(len(poses))
        ]
    if clouds is None:
        empty = np.zeros((0, 3), np.float32)
        maps = [(empty, np.zeros((0, 2), np.int32))] * len(poses)
        merged, nodes, edges = empty, empty, np.zeros((0, 2), np.int32)
        owner = np.zeros(0, np.int32)
    else:
        maps = []
        for points in clouds:
            voxels = voxel(np.asarray(points, np.float32), spacing)
            pairs = cKDTree(voxels[:, :3]).query_pairs(1.6 * spacing, output_type="ndarray")
            maps.append((voxels, pairs.astype(np.int32).reshape(-1, 2)))
        merged, nodes, edges, owner = merge_outputs(clouds, maps, poses, spacing)
    return MultiViewResult(
        poses=poses,
        connected=[p is not None for p in poses],
        reference=reference,
        merged_cloud=merged,
        merged_nodes=nodes,
        merged_edges=edges,
        node_camera=owner,
        seconds={"total": 0.0},
        registration={},
        pairs=[],
        merges=[],
        groups=[[c for c, p in enumerate(poses) if p is not None]],
        greedy_poses=None,
        refine="verified",
        maps=maps,
        cameras=cameras,
    )


def truth_result(scene, poses=None, cameras=None, spacing=0.08):
    """``fake_result`` of ``scene`` (a demo_scene, or the cameras' clouds): maps of voxel nodes,
    the scene's true poses (camera -> camera 0) unless ``poses`` are given."""
    if isinstance(scene, dict):
        clouds = scene["clouds"]
        if poses is None:
            poses = [np.linalg.inv(scene["poses"][0]) @ p for p in scene["poses"]]
    else:
        clouds = scene
    return fake_result(poses, cameras, clouds=clouds, spacing=spacing)
