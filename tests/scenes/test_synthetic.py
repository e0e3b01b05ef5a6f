"""jaxgng.scenes.synthetic: the room mesh, ray-cast RGB-D frames against analytic answers, the
demo."""

import numpy as np
import pytest

from jaxgng._util.open3d import open3d
from jaxgng.io import Intrinsics, rgbd_to_cloud
from jaxgng.scenes.synthetic import (
    DEMO_INTRINSICS,
    FLOOR_AREA,
    NO_NOISE,
    SensorNoise,
    demo_cameras,
    demo_scene,
    free_floor_area,
    free_floor_mask,
    look_at,
    render_rgbd,
    room_cloud,
    room_mesh,
)

SMALL = Intrinsics(fx=80.0, fy=80.0, cx=39.5, cy=29.5, width=80, height=60)


def plane_mesh(normal, offset, colour_of_x=lambda x: np.full((len(x), 3), (0.2, 0.4, 0.6))):
    """Two triangles covering {X : normal . X = offset} within 50 m, coloured by colour_of_x."""
    o3d = open3d()
    normal = np.asarray(normal, np.float64) / np.linalg.norm(normal)
    first = np.cross(normal, [1.0, 0, 0] if abs(normal[0]) < 0.9 else [0, 1.0, 0])
    first /= np.linalg.norm(first)
    second = np.cross(normal, first)
    centre = normal * offset
    corners = np.array([centre + 50 * (a * first + b * second) for a, b in SQUARE])
    mesh = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(corners), o3d.utility.Vector3iVector([[0, 1, 2], [0, 2, 3]])
    )
    mesh.vertex_colors = o3d.utility.Vector3dVector(colour_of_x(corners[:, 0]))
    return mesh


SQUARE = [(-1, -1), (1, -1), (1, 1), (-1, 1)]


def ray(intrinsics, u, v):
    return np.array([(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy, 1])


def test_room_cloud_still_works():
    cloud = room_cloud(2000, seed=1)
    assert cloud.shape == (2000, 6) and cloud.dtype == np.float32
    np.testing.assert_array_equal(cloud, room_cloud(2000, seed=1))
    assert 0 <= cloud[:, 3:].min() and cloud[:, 3:].max() <= 1


def test_render_tilted_plane_depth_matches_geometry():
    """Camera at the origin, plane n . X = 2.5: the depth of pixel (u, v) is 2.5 / (n . ray)."""
    normal = np.array([0.3, -0.2, 1.0]) / np.linalg.norm([0.3, -0.2, 1.0])
    mesh = plane_mesh(normal, 2.5)
    color, depth = render_rgbd(mesh, SMALL, np.eye(4), noise=None)
    assert color.shape == (60, 80, 3) and color.dtype == np.float32
    assert depth.shape == (60, 80) and depth.dtype == np.uint16
    for u, v in [(0, 0), (79, 59), (40, 30), (12, 51)]:
        want = 2.5 / (normal @ ray(SMALL, u, v))  # camera z of the hit
        assert abs(depth[v, u] / 1000 - want) <= 0.0005 + 1e-6, (u, v)
    np.testing.assert_allclose(color[30, 40], (0.2, 0.4, 0.6), atol=1e-6)


def test_render_posed_camera_and_colour_interpolation():
    """A camera 1 m above a floor, looking down; colours vary linearly in x on the floor."""
    mesh = plane_mesh(
        [0, 0, 1.0], 0.0, lambda x: np.stack([0.5 + x / 200, 0 * x, 0.5 - x / 200], 1)
    )
    pose = look_at([0.3, -0.2, 1.0], [0.8, 0.6, 0.0])
    color, depth = render_rgbd(mesh, SMALL, pose, noise=None)
    for u, v in [(5, 5), (40, 30), (70, 50)]:
        direction = pose[:3, :3] @ ray(SMALL, u, v)
        t = -pose[2, 3] / direction[2]  # where the ray meets z = 0
        hit = pose[:3, 3] + t * direction
        assert abs(depth[v, u] / 1000 - t) <= 0.0005 + 1e-6
        # barycentric interpolation of a linear colour is exact
        np.testing.assert_allclose(
            color[v, u], [0.5 + hit[0] / 200, 0, 0.5 - hit[0] / 200], atol=1e-5
        )
    # and the back-projected cloud, moved by the pose, lies on the floor
    cloud = rgbd_to_cloud(color, depth, SMALL)
    world = cloud[:, :3].astype(np.float64) @ pose[:3, :3].T + pose[:3, 3]
    assert len(cloud) == 80 * 60
    assert np.abs(world[:, 2]).max() < 0.001


def test_render_misses_give_no_depth():
    mesh = plane_mesh([0, 0, 1.0], 2.0)
    # looking away from the plane (the plane is behind the camera)
    color, depth = render_rgbd(mesh, SMALL, look_at([0, 0, 0], [0, 0.01, -1], up=[0, 1, 0]))
    assert not depth.any() and not color.any()


def test_sensor_noise_statistics_and_seeds():
    mesh = plane_mesh([0, 0, 1.0], 2.0)
    big = Intrinsics(200.0, 200.0, 99.5, 99.5, 200, 200)
    noise = SensorNoise(depth_sigma=0.003, dropout=0.05, grazing_deg=90, color_sigma=0.02)
    color, depth = render_rgbd(mesh, big, np.eye(4), noise=noise, seed=3)
    valid = depth > 0
    assert 0.04 < 1 - valid.mean() < 0.06
    exact = 2.0 / np.array([[ray(big, 0, 0) @ [0, 0, 1]]])  # z is 2 m everywhere
    errors = depth[valid] / 1000 - exact[0, 0]
    assert abs(errors.mean()) < 0.0005 and 0.0054 < errors.std() < 0.0066  # 0.003 x 2 m
    assert 0.017 < (color - np.float32([0.2, 0.4, 0.6])).std() < 0.023
    again = render_rgbd(mesh, big, np.eye(4), noise=noise, seed=3)
    other = render_rgbd(mesh, big, np.eye(4), noise=noise, seed=4)
    np.testing.assert_array_equal(depth, again[1])
    np.testing.assert_array_equal(color, again[0])
    assert not np.array_equal(depth, other[1])


def test_grazing_rays_lose_depth():
    mesh = plane_mesh([0, 0, 1.0], 0.0)  # the floor
    pose = look_at([0, 0, 0.3], [5, 0, 0.25])  # a low camera looking along the floor
    noise = SensorNoise(depth_sigma=0, dropout=0, grazing_deg=80, color_sigma=0)
    _, exact = render_rgbd(mesh, SMALL, pose, noise=None)
    _, grazing = render_rgbd(mesh, SMALL, pose, noise=noise)
    lost = (exact > 0) & (grazing == 0)
    assert lost.any() and not (grazing & ~(exact > 0)).any()
    # exactly the rays more than 80 degrees from the floor's normal lose their depth
    v, u = np.nonzero(exact > 0)
    directions = np.stack([ray(SMALL, a, b) for a, b in zip(u, v)]) @ pose[:3, :3].T
    cosine = np.abs(directions[:, 2]) / np.linalg.norm(directions, axis=1)
    np.testing.assert_array_equal(lost[v, u], cosine < np.cos(np.deg2rad(80)))


def test_room_mesh_is_coloured_and_seeded():
    mesh = room_mesh(0)
    assert mesh.has_vertex_colors() and len(mesh.triangles) > 50_000
    vertices, colours = np.asarray(mesh.vertices), np.asarray(mesh.vertex_colors)
    assert vertices.min(0) == pytest.approx([0, 0, 0]) and vertices.max(0) == pytest.approx(
        [5, 4, 2.6]
    )
    # distinct colours: the colours quantised to 1/5 steps fall into many groups
    assert len(np.unique(np.round(colours * 5), axis=0)) >= 10
    same, other = room_mesh(0), room_mesh(1)
    np.testing.assert_array_equal(np.asarray(same.vertex_colors), colours)
    np.testing.assert_array_equal(np.asarray(other.vertices), vertices)
    assert not np.array_equal(np.asarray(other.vertex_colors), colours)


def test_demo_cameras_look_into_the_room():
    poses = demo_cameras(4, seed=0)
    assert len(poses) == 4
    for pose in poses:
        rotation = pose[:3, :3]
        np.testing.assert_allclose(rotation.T @ rotation, np.eye(3), atol=1e-12)
        assert np.linalg.det(rotation) == pytest.approx(1)
        assert 0 < pose[0, 3] < 5 and 0 < pose[1, 3] < 4 and 1.3 < pose[2, 3] < 1.9
        forward = rotation[:, 2]
        to_table = np.array([2.5, 2.5, 0.55]) - pose[:3, 3]  # near the table's far edge
        assert forward @ to_table / np.linalg.norm(to_table) > np.cos(np.deg2rad(12))
        assert rotation[2, 0] == pytest.approx(0, abs=1e-12)  # the camera's x axis is level
        assert rotation[2, 1] < 0  # and its y axis points downwards
    np.testing.assert_array_equal(np.stack(poses), np.stack(demo_cameras(4, seed=0)))
    assert not np.array_equal(np.stack(poses), np.stack(demo_cameras(4, seed=1)))
    assert len(demo_cameras(7)) == 7
    with pytest.raises(ValueError, match="1 to 12"):
        demo_cameras(0)


def test_look_at_convention():
    pose = look_at([0, 0, 0], [1, 0, 0])  # looking along +x with z up: right is -y, down is -z
    np.testing.assert_allclose(pose[:3, :3], [[0, 0, 1], [-1, 0, 0], [0, -1, 0]], atol=1e-12)
    with pytest.raises(ValueError, match="coincide"):
        look_at([1, 2, 3], [1, 2, 3])
    with pytest.raises(ValueError, match="up"):
        look_at([0, 0, 1], [0, 0, 0])


def test_demo_scene_clouds_overlap_under_their_poses(scene):
    o3d = open3d()
    assert scene["intrinsics"] == DEMO_INTRINSICS and len(scene["poses"]) == 4
    world = []
    for cloud, pose, (_, depth) in zip(scene["clouds"], scene["poses"], scene["images"]):
        assert cloud.dtype == np.float32 and cloud.shape[1] == 6
        assert len(cloud) == np.count_nonzero(depth) > 0.9 * depth.size
        assert cloud[:, 2].min() > 0.3 and cloud[:, 2].max() < 6.5  # camera frame, z forward
        assert 0 <= cloud[:, 3:].min() and cloud[:, 3:].max() <= 1
        world.append(cloud[:, :3].astype(np.float64) @ pose[:3, :3].T + pose[:3, 3])
    # in the world, every point lies in the room and close to the mesh's surface
    everything = np.concatenate(world)
    assert np.all(everything.min(0) > [-0.1, -0.1, -0.1])  # depth noise: 1.5 cm at 5 m
    assert np.all(everything.max(0) < [5.1, 4.1, 2.7])
    assert everything[:, 2].min() < 0.01  # the floor is seen
    clouds = [o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)) for points in world]
    sources = [o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p[::5])) for p in world]
    for i in range(4):
        for j in range(4):
            if i != j:
                distances = np.asarray(sources[i].compute_point_cloud_distance(clouds[j]))
                assert (distances < 0.02).mean() > 0.3, (i, j)
    # read as world-to-camera, the poses do not line the clouds up
    inverse = [np.linalg.inv(pose) for pose in scene["poses"][:2]]
    wrong = [
        o3d.geometry.PointCloud(
            o3d.utility.Vector3dVector(c[:, :3].astype(np.float64) @ t[:3, :3].T + t[:3, 3])
        )
        for c, t in zip(scene["clouds"][:2], inverse)
    ]
    assert (np.asarray(wrong[0].compute_point_cloud_distance(wrong[1])) < 0.02).mean() < 0.05


def test_demo_scene_points_lie_on_the_mesh(scene):
    o3d = open3d()
    raycasting = o3d.t.geometry.RaycastingScene()
    raycasting.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(room_mesh(0)))
    exact = demo_scene(4, seed=0, noise=None, intrinsics=SMALL)
    cloud, pose = exact["clouds"][0], exact["poses"][0]
    assert np.array_equal(pose, scene["poses"][0])
    world = cloud[:, :3].astype(np.float64) @ pose[:3, :3].T + pose[:3, 3]
    distance = raycasting.compute_distance(o3d.core.Tensor(world.astype(np.float32))).numpy()
    assert distance.max() < 0.001  # millimetre depth quantisation
    noisy = scene["clouds"][0][:, :3].astype(np.float64) @ pose[:3, :3].T + pose[:3, 3]
    noisy_distance = raycasting.compute_distance(o3d.core.Tensor(noisy.astype(np.float32)))
    assert 0.003 < np.median(noisy_distance.numpy()) < 0.02  # sensor noise is there


def test_free_floor():
    assert FLOOR_AREA == 20.0
    assert 12.0 < free_floor_area() < 18.0
    assert free_floor_mask([[0.3, 0.3], [2.5, 2.0], [6.0, 1.0]]).tolist() == [True, False, False]


def test_render_rgbd_rejects_bad_input():
    mesh = plane_mesh([0, 0, 1.0], 2.0)
    with pytest.raises(ValueError, match="width and height"):
        render_rgbd(mesh, Intrinsics(80, 80, 40, 30), np.eye(4))
    with pytest.raises(TypeError, match="Intrinsics"):
        render_rgbd(mesh, (80, 80, 40, 30), np.eye(4))
    with pytest.raises(ValueError, match="4x4"):
        render_rgbd(mesh, SMALL, np.eye(3))
    with pytest.raises(ValueError, match="rotation"):
        render_rgbd(mesh, SMALL, np.diag([1, 1, -1, 1.0]))
    with pytest.raises(TypeError, match="SensorNoise"):
        render_rgbd(mesh, SMALL, np.eye(4), noise=0.01)
    with pytest.raises(TypeError, match="TriangleMesh"):
        render_rgbd(np.zeros((3, 3)), SMALL, np.eye(4))
    with pytest.raises(ValueError, match="dropout"):
        SensorNoise(dropout=1.0)
    with pytest.raises(ValueError, match="depth_sigma"):
        SensorNoise(depth_sigma=-0.1)
    assert NO_NOISE.depth_sigma == 0
