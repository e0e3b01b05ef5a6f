"""The README's Python snippets run as written, and ``import jaxgng`` then Open3D works as it
says."""

import os
import re
import subprocess
import sys
from pathlib import Path

from tests.helpers import ROOT


def _readme_python_blocks():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    blocks = re.findall(r"^( *)```python\n(.*?)^\1```", text, flags=re.S | re.M)
    return [re.sub(rf"^{indent}", "", body, flags=re.M) for indent, body in blocks]


def _run_snippet(code: str, cwd: Path, timeout: int = 300):
    env = {k: v for k, v in os.environ.items() if k != "LD_LIBRARY_PATH"}
    env["PYTHONPATH"] = str(ROOT)
    return subprocess.run(
        [sys.executable, "-c", code],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_import_jaxgng_then_open3d_works_as_the_readme_says(tmp_path):
    done = _run_snippet("import jaxgng, open3d; print(open3d.__version__)", tmp_path)
    assert done.returncode == 0, done.stderr
    done = _run_snippet("import jaxgng, sys; print('open3d' in sys.modules)", tmp_path)
    assert done.stdout.strip() == "False", done.stderr  # import jaxgng still loads no Open3D


# Open3D's viewer blocks (or waits for a display): once the snippet has imported Open3D itself,
# its draw_geometries is replaced by one that lists what it was given
NO_VIEWER = """
import builtins, sys
_import = builtins.__import__
def _patched(name, *args, **kwargs):
    module = _import(name, *args, **kwargs)
    o3d = sys.modules.get("open3d")
    view = getattr(o3d, "visualization", None)
    if getattr(view, "draw_geometries", None) is not None and not hasattr(view, "_drawn"):
        view._drawn = []
        view.draw_geometries = lambda geometries, *a, **k: print(
            "drawn", *sorted(type(g).__name__ for g in geometries))
    return module
builtins.__import__ = _patched
"""


def test_the_readmes_open3d_snippet_runs(tmp_path, room):
    (snippet,) = [block for block in _readme_python_blocks() if "room.ply" in block]
    assert snippet.index("import jaxgng") < snippet.index("import open3d")
    (tmp_path / "room.ply").write_bytes(room.read_bytes())
    done = _run_snippet(NO_VIEWER + snippet, tmp_path, timeout=240)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.split() == ["drawn", "LineSet", "PointCloud"], done.stdout


def test_the_readmes_python_api_snippet_runs_and_places_every_camera(tmp_path):
    (snippet,) = [block for block in _readme_python_blocks() if "demo_scene(" in block]
    done = _run_snippet(snippet, tmp_path, timeout=400)
    assert done.returncode == 0, done.stderr[-2000:]
    first, last = done.stdout.strip().splitlines()[-2:]
    nodes, error = first.split()
    assert int(nodes) > 1000 and 0.0 < float(error) < 0.05, first
    # the registration of camera 1 onto camera 0 succeeds, and every camera is placed
    assert last == "True [True, True, True]", done.stdout
