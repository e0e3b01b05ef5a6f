"""jaxgng.viz.render: maps, clouds and the calibration picture, drawn headless."""

import numpy as np
import pytest
from matplotlib.image import imread

from jaxgng.analysis.walkable import floor_frame
from jaxgng.viz.render import VERDICT_COLOURS, render_calibration, render_clouds, render_map
from tests.helpers import truth_result


def grid_graph(n=8, colour=(1.0, 0.0, 0.0)):
    """An n x n grid of nodes on the floor of a camera frame (y = 1.5 m below the camera)."""
    a, b = np.meshgrid(np.arange(n, dtype=np.float32), np.arange(n, dtype=np.float32))
    nodes = np.zeros((n * n, 6), np.float32)
    nodes[:, 0], nodes[:, 1], nodes[:, 2] = 0.2 * a.ravel() - 0.7, 1.5, 1.0 + 0.2 * b.ravel()
    nodes[:, 3:] = colour
    index = np.arange(n * n).reshape(n, n)
    edges = np.concatenate(
        [
            np.stack([index[:, :-1].ravel(), index[:, 1:].ravel()], 1),
            np.stack([index[:-1, :].ravel(), index[1:, :].ravel()], 1),
        ]
    ).astype(np.int32)
    return nodes, edges


def fraction_near(image, rgb, tolerance=0.12):
    return (np.abs(image[..., :3] - np.asarray(rgb)).max(-1) < tolerance).mean()


def test_render_map_writes_png_of_the_right_size(tmp_path):
    nodes, edges = grid_graph()
    path = render_map(tmp_path / "map.png", nodes, edges, title="grid", size=(640, 360))
    assert path == tmp_path / "map.png" and path.stat().st_size > 5000
    image = imread(path)
    assert image.shape[:2] == (360, 640)
    assert fraction_near(image, (1, 0, 0)) > 0.002  # the red nodes are drawn
    assert fraction_near(image, (0, 0.784, 0.325)) == 0  # nothing highlighted
    assert [p.name for p in tmp_path.iterdir()] == ["map.png"]


def test_render_map_highlight_and_height_colours(tmp_path):
    nodes, edges = grid_graph()
    walkable = nodes[:, 2] < 1.7  # the nearer rows
    image = imread(render_map(tmp_path / "walk.png", nodes, edges, highlight=walkable))
    assert fraction_near(image, (0, 0.784, 0.325)) > 0.002  # the walkable area's green
    # xyz-only nodes are coloured by height: a viridis map, no pure red
    xyz = nodes[:, :3].copy()
    xyz[:, 1] -= np.linspace(0, 1, len(xyz), dtype=np.float32)
    image = imread(render_map(tmp_path / "height.png", xyz, edges))
    assert fraction_near(image, (1, 0, 0)) == 0
    assert fraction_near(image, (0.267, 0.005, 0.329)) > 0  # viridis' lowest colour
    # an empty map still draws
    assert imread(render_map(tmp_path / "empty.png", xyz[:0], edges[:0])).shape[:2] == (700, 1400)


def test_render_clouds_colour_options(tmp_path):
    rng = np.random.default_rng(0)
    first = np.concatenate([rng.uniform(-1, 1, (3000, 3)), np.tile([1.0, 0, 0], (3000, 1))], 1)
    second = first.copy()
    second[:, :3] += [0.3, 0, 0]
    second[:, 3:] = (0, 0, 1)
    clouds = [first.astype(np.float32), second.astype(np.float32)]
    rgb = imread(render_clouds(tmp_path / "rgb.png", clouds, size=(800, 400), max_points=4000))
    assert rgb.shape[:2] == (400, 800)
    assert fraction_near(rgb, (1, 0, 0)) > 0.001 and fraction_near(rgb, (0, 0, 1)) > 0.001
    by_cloud = imread(
        render_clouds(tmp_path / "cloud.png", clouds, color_by="cloud", labels=["a", "b"])
    )
    tab_blue, tab_orange = (0.122, 0.467, 0.706), (1.0, 0.498, 0.055)
    assert fraction_near(by_cloud, tab_blue, 0.05) > 0.001
    assert fraction_near(by_cloud, tab_orange, 0.05) > 0.001
    assert fraction_near(by_cloud, (1, 0, 0), 0.05) == 0
    # a single array is one cloud; xyz-only clouds are coloured by height
    assert imread(render_clouds(tmp_path / "one.png", clouds[0][:, :3])).shape[:2] == (700, 1400)
    # a camera that saw nothing does not break the picture
    with_empty = [clouds[0], clouds[1][:0]]
    assert imread(render_clouds(tmp_path / "empty.png", with_empty, color_by="cloud")).size


def test_render_overwrite_and_bad_input(tmp_path):
    nodes, edges = grid_graph(3)
    path = render_map(tmp_path / "map.png", nodes, edges)
    with pytest.raises(FileExistsError, match="overwrite=True"):
        render_map(path, nodes, edges, overwrite=False)
    render_map(path, nodes, edges)  # pictures are replaced by default
    with pytest.raises(ValueError, match=".png"):
        render_map(tmp_path / "map.jpg", nodes, edges)
    with pytest.raises(ValueError, match="highlight"):
        render_map(tmp_path / "m.png", nodes, edges, highlight=np.ones(4, bool))
    with pytest.raises(ValueError, match="highlight"):
        render_map(tmp_path / "m.png", nodes, edges, highlight=np.ones(9))
    with pytest.raises(ValueError, match="up"):
        render_map(tmp_path / "m.png", nodes, edges, up=(0, 0, 0))
    with pytest.raises(ValueError, match="size"):
        render_map(tmp_path / "m.png", nodes, edges, size=(10, 10))
    with pytest.raises(ValueError, match="outside"):
        render_map(tmp_path / "m.png", nodes, edges + 20)
    with pytest.raises(ValueError, match=r"\[D, 3\] or \[D, 6\]"):
        render_map(tmp_path / "m.png", nodes[:, :4], edges)
    with pytest.raises(ValueError, match="non-empty list"):
        render_clouds(tmp_path / "c.png", [])
    with pytest.raises(ValueError, match="color_by"):
        render_clouds(tmp_path / "c.png", [nodes], color_by="camera")
    with pytest.raises(ValueError, match="one label per cloud"):
        render_clouds(tmp_path / "c.png", [nodes], labels=["a", "b"])
    with pytest.raises(ValueError, match="max_points"):
        render_clouds(tmp_path / "c.png", [nodes], max_points=0)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        render_clouds(tmp_path / "no" / "c.png", [nodes])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map.png"]


def test_render_calibration_draws_headless(scene, tmp_path):
    poses = [np.linalg.inv(scene["poses"][0]) @ p for p in scene["poses"]]
    poses[3] = None
    cameras = [
        {"status": "reference"},
        {"status": "placed"},
        {"status": "placed"},
        {"status": "ambiguous", "reason": "ambiguous: two poses 180 deg apart score alike"},
    ]
    result = truth_result(scene, poses, cameras)
    to_reference = np.linalg.inv(scene["poses"][0])
    up = to_reference[:3, :3] @ scene["up"]
    world = floor_frame(up, to_reference[:3, 3] @ up)
    path = render_calibration(
        tmp_path / "calibration.png",
        result,
        scene["clouds"],
        intrinsics=scene["intrinsics"],
        world=world,
        size=(1200, 700),
    )
    image = imread(path)
    assert image.shape[:2] == (700, 1200)
    orange = np.array([int(VERDICT_COLOURS["ambiguous"][i : i + 2], 16) / 255 for i in (1, 3, 5)])
    assert (np.abs(image[..., :3] - orange).max(-1) < 0.08).any()  # the ambiguous camera's line
    assert [p.name for p in tmp_path.iterdir()] == ["calibration.png"]
    # in the reference camera's frame, without clouds
    render_calibration(tmp_path / "maps.png", result, size=(900, 600))
    with pytest.raises(ValueError, match="end in .png"):
        render_calibration(tmp_path / "c.jpg", result)
    with pytest.raises(ValueError, match="one name per camera"):
        render_calibration(tmp_path / "c.png", result, names=["a"])
