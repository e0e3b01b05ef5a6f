"""Strict promotion everywhere, one compilation cache per test run, the shared data folder
(fail, not skip, under CI), and the fixtures that tests in more than one folder use.

The tests are a package (``tests/__init__.py`` and one in every folder): a test imports what
files share as ``from tests.helpers import ...`` (tests/helpers.py), and two folders may hold
files of the same name.
"""

import os
import shutil
import subprocess
import tempfile

# One persistent compilation cache for the whole run, fresh each run, as a user's machine has
# one: the two xdist workers and the processes the tests start (the CLI's, the distributed
# fit's) then compile each program once instead of once per process, which was most of the
# suite's time. The first process to load this file (the xdist controller, or plain pytest)
# makes the folder; the workers it starts inherit the variable, and the controller removes the
# folder at the end. ``count_compilations`` counts programs read from the cache as well as
# compiled ones, so the tests that count programs mean the same with it; tests of the cache
# itself start processes with their own JAXGNG_CACHE_DIR.
_RUN_CACHE = "JAXGNG_TEST_RUN_CACHE"
if _RUN_CACHE not in os.environ:
    os.environ[_RUN_CACHE] = tempfile.mkdtemp(prefix="jaxgng-test-cache-")
    _OWNS_RUN_CACHE = True
else:
    _OWNS_RUN_CACHE = False
os.environ["JAXGNG_CACHE_DIR"] = os.environ[_RUN_CACHE]

from pathlib import Path  # noqa: E402

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_numpy_dtype_promotion", "strict")


@pytest.fixture(scope="session")
def data_dir():
    from jaxgng._util.data import data_dir as find

    found = find()
    if found is None:
        message = "shared test data missing: set JAXGNG_DATA to the shared data folder"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(message)
        pytest.skip(message)
    return found


# --- shared fixtures: a module's own fixture of the same name (a `room`, say) overrides these ---


@pytest.fixture(scope="module")
def scene():
    """The 4-camera demo scene (seed 0): clouds, images, true poses, the room's free floor."""
    from jaxgng.scenes.synthetic import demo_scene

    return demo_scene(n_cameras=4, seed=0)


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    """room.ply: 5000 points of the synthetic room (the command-line and README tests' input)."""
    from jaxgng.io import write_cloud
    from jaxgng.scenes.synthetic import room_cloud

    folder = tmp_path_factory.mktemp("room")
    return write_cloud(folder / "room.ply", room_cloud(5000, seed=1))


@pytest.fixture(scope="session")
def room_maps():
    """Two GNG maps of two independent samplings of the synthetic room (the registration tests'
    maps, FIT_POINTS points each with the default config): made once per worker, and every test
    that uses them is in the xdist group "default_fit_50k", so once per run."""
    from jaxgng.scenes.synthetic import room_cloud
    from tests.helpers import FIT_POINTS, fit_map

    return [fit_map(room_cloud(FIT_POINTS, seed=seed), seed) for seed in (1, 2)]


@pytest.fixture
def full_disk(tmp_path, monkeypatch):
    """A folder on a 64 KiB file system, or (where mounting is refused) one whose Open3D
    writes are cut at 64 KiB and still return True, as Open3D's do on a full disk."""
    from tests.helpers import mount_tmpfs

    folder = tmp_path / "full"
    if mount_tmpfs(folder, "size=64k"):
        yield folder
        subprocess.run(["umount", "-l", str(folder)], check=False)
        return
    from jaxgng._util.open3d import open3d

    o3d = open3d()
    real = o3d.io.write_point_cloud

    class CutIO:
        def __getattr__(self, name):
            return getattr(o3d.io, name)

        @staticmethod
        def write_point_cloud(path, cloud, *args, **kwargs):
            real(path, cloud, *args, **kwargs)
            if Path(path).parent == folder:
                with open(path, "r+b") as handle:
                    handle.truncate(64 * 1024)
            return True

    monkeypatch.setattr(o3d, "io", CutIO())
    yield folder


@pytest.fixture(scope="module")
def whole_clouds(tmp_path_factory):
    """One small cloud (cloud_points()) in every format of CLOUD_KINDS: name -> path."""
    from tests.helpers import CLOUD_KINDS, cloud_points, write_open3d_cloud

    folder = tmp_path_factory.mktemp("clouds")
    xyz, rgb = cloud_points()
    return {
        name: write_open3d_cloud(folder / name, xyz, rgb, **options)
        for name, options in CLOUD_KINDS.items()
    }


@pytest.fixture(scope="module")
def images(tmp_path_factory):
    """A 64 x 48 depth and colour image as depth.png, color.png, color.jpg and depth.pgm."""
    from jaxgng._util.open3d import open3d
    from tests.helpers import png_bytes

    folder = tmp_path_factory.mktemp("images")
    rng = np.random.default_rng(3)
    depth = rng.integers(500, 4000, (48, 64), dtype=np.uint16)
    # smooth, so that the JPEG round trip stays close
    rows, cols = np.mgrid[0:48, 0:64]
    colour = np.stack([rows * 5, cols * 4, (rows + cols) * 2], axis=2).astype(np.uint8)
    (folder / "depth.png").write_bytes(png_bytes(depth))
    (folder / "color.png").write_bytes(png_bytes(colour))
    o3d = open3d()
    assert o3d.io.write_image(str(folder / "color.jpg"), o3d.geometry.Image(colour), quality=90)
    (folder / "depth.pgm").write_bytes(b"P5\n64 48\n65535\n" + depth.astype(">u2").tobytes())
    return {"folder": folder, "depth": depth, "colour": colour}


def pytest_sessionfinish(session):
    if _OWNS_RUN_CACHE:
        shutil.rmtree(os.environ[_RUN_CACHE], ignore_errors=True)
