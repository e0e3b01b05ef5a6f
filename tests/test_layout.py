"""The package layout: imports go one way between layers, and every public path still works.

Layers, lowest first (docs/architecture.md): a module imports its own package and lower layers
only. ``gng`` (the core) and ``registration`` never import each other; ``calibration`` joins
them. No jaxgng import hides inside a function (Open3D and matplotlib are loaded on first use,
by ``jaxgng._util.open3d`` and ``jaxgng.viz.render``), so the graph below is the whole graph.
"""

import ast
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

import jaxgng

PACKAGE = Path(jaxgng.__file__).parent
LAYERS = [
    {"_util"},
    {"_compile"},
    {"gng"},
    {"analysis", "io", "registration", "baselines"},
    {"calibration", "scenes"},
    {"viz"},
    {"cli"},
]
LAYER = {package: level for level, packages in enumerate(LAYERS) for package in packages}
APART = [("gng", "registration"), ("analysis", "registration"), ("baselines", "registration")]


def imports(package=PACKAGE):
    """(module, imported jaxgng module, inside a function?) for every jaxgng import."""
    found = []
    for path in sorted(package.rglob("*.py")):
        module = ".".join(path.relative_to(package.parent).with_suffix("").parts)
        tree = ast.parse(path.read_text())
        inner = {
            id(node)
            for function in ast.walk(tree)
            if isinstance(function, (ast.FunctionDef, ast.AsyncFunctionDef))
            for node in ast.walk(function)
        }
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                if node.module == "jaxgng":
                    names = [f"jaxgng.{alias.name}" for alias in node.names]
                elif node.module.startswith("jaxgng."):
                    names = [node.module]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names if a.name.startswith("jaxgng.")]
            assert not (isinstance(node, ast.ImportFrom) and node.level), f"{module}: relative"
            found += [(module, name, id(node) in inner) for name in names]
    return found


def package_of(module):
    parts = module.split(".")
    return parts[1] if len(parts) > 2 or (len(parts) == 2 and parts[1] in LAYER) else None


def against_layers(found):
    wrong = []
    for module, name, _ in found:
        source, target = package_of(module), package_of(name)
        if source is None or target is None or source == target:
            continue  # the top-level namespace, its alias table, a module of the same package
        if LAYER[target] >= LAYER[source]:
            wrong.append(f"{module} imports {name}")
    return wrong


def test_imports_go_down_the_layers():
    found = imports()
    assert len(found) > 150  # the walk sees the package
    wrong = against_layers(found)
    assert not wrong, "imports against the layers:\n" + "\n".join(wrong)


@pytest.mark.parametrize(("one", "other"), APART)
def test_the_core_and_registration_are_independent(one, other):
    for module, name, _ in imports():
        pair = {package_of(module), package_of(name)}
        assert pair != {one, other}, f"{module} imports {name}"


def test_no_deferred_jaxgng_imports():
    hidden = [
        f"{module} imports {name} inside a function" for module, name, inner in imports() if inner
    ]
    assert not hidden, "\n".join(hidden)


def test_the_check_finds_an_import_against_the_layers(tmp_path):
    bad = tmp_path / "jaxgng" / "gng"
    bad.mkdir(parents=True)
    (bad / "bad.py").write_text(
        "from jaxgng.gng.state import GNGState\n\n\ndef f():\n"
        "    from jaxgng.registration import register\n"
    )
    found = imports(tmp_path / "jaxgng")
    assert found == [
        ("jaxgng.gng.bad", "jaxgng.gng.state", False),
        ("jaxgng.gng.bad", "jaxgng.registration", True),
    ]
    assert against_layers(found) == ["jaxgng.gng.bad imports jaxgng.registration"]


PUBLIC = [
    "Accumulators", "FitInfo", "GNGConfig", "GNGState", "Intrinsics", "MapOptions",
    "MultiViewResult", "RegistrationConfig", "RegistrationResult", "WalkableArea", "assign",
    "bucket_length", "build_map", "camera_mesh", "clusters", "count_compilations",
    "estimate_normals_and_features", "export_graph", "fit", "fit_batch", "fit_batch_distributed",
    "floor_frame", "grow", "growth_count", "initialize_distributed", "learn", "load_map",
    "nearest_distances", "pad_clouds", "prepare_points", "quantization_error", "read_cloud",
    "read_rgbd_frame", "refine_colored_icp", "register", "register_hypotheses", "register_voxel",
    "save_map", "segment_colors", "select", "to_open3d", "update", "walkable_area",
    "write_exports",
]  # fmt: skip
# Paths the README and docs named before the packages by layer (old module: names).
OLD_PATHS = {
    "jaxgng.multiview": ["MapOptions", "build_map", "pair_seed", "MultiViewResult"],
    "jaxgng.registration": ["register", "register_hypotheses", "judge", "RegistrationResult"],
    "jaxgng.scale": ["camera_mesh", "count_compilations", "initialize_distributed",
                     "fit_batch_distributed", "bucket_length"],
    "jaxgng.synthetic": ["demo_scene", "symmetric_scene"],
    "jaxgng.walkable": ["walkable_area"],
    "jaxgng.units": ["to_metres"],
    "jaxgng.residuals": ["calibration_residuals"],
    "jaxgng.render": ["render_map"],
    "jaxgng.nearest": ["two_nearest", "quantization_error"],
    "jaxgng.depth_noise": ["add_kinect_noise"],
    "jaxgng.io": ["save_map"],
    "jaxgng.io.rgbd": ["read_rgbd_frame"],
    "jaxgng.greedy": ["GreedyMerger", "pair_seed", "color_fitness"],
    "jaxgng.visibility": ["CameraView"],
    "jaxgng.placement": ["place_cameras"],
    "jaxgng.pair_candidates": ["pair_candidates"],
    "jaxgng.joint": ["joint_refine"],
    "jaxgng.cycles": ["choose_poses"],
    "jaxgng.posegraph": ["optimise_pose_graph"],
    "jaxgng.merged": ["MultiViewResult"],
    "jaxgng.map_options": ["MapOptions"],
    "jaxgng.learning": ["learn", "grow", "update"],
    "jaxgng.initialise": ["initialise"],
    "jaxgng.baselines": ["voxel_downsample"],
}  # fmt: skip


def test_the_public_names_are_unchanged():
    assert sorted(jaxgng.__all__) == PUBLIC
    for name in PUBLIC:
        assert getattr(jaxgng, name) is not None


@pytest.mark.parametrize("module", sorted(OLD_PATHS))
def test_every_documented_path_still_imports(module):
    import importlib

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        found = importlib.import_module(module)
    for name in OLD_PATHS[module]:
        assert callable(getattr(found, name)) or getattr(found, name) is not None, name


def test_an_old_path_warns_and_is_the_new_module():
    code = (
        "import warnings; warnings.simplefilter('error', DeprecationWarning)\n"
        "import jaxgng, jaxgng.calibration.build as new\n"
        "try:\n    import jaxgng.walkable\nexcept DeprecationWarning as w:\n    print(w)\n"
        "warnings.simplefilter('ignore')\nimport jaxgng.walkable as old, jaxgng.analysis.walkable"
        " as home\nprint(old is home, old.__spec__.name)"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    said, same = run.stdout.strip().splitlines()
    assert "jaxgng.walkable moved to jaxgng.analysis.walkable" in said
    assert same == "True jaxgng.analysis.walkable"  # patching the old path patches the module


def test_import_jaxgng_loads_neither_open3d_nor_the_pictures():
    code = (
        "import sys, jaxgng; print(sorted(m for m in ('open3d', 'matplotlib') if m in sys.modules))"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    assert run.stdout.strip() == "[]"


def test_a_split_module_alias_reads_both_homes_and_names_a_missing_attribute():
    import importlib

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        scale = importlib.import_module("jaxgng.scale")
    assert scale.bucket_length is jaxgng.bucket_length  # from _compile.buckets
    assert scale.fit_batch_distributed is jaxgng.fit_batch_distributed  # from gng.distributed
    with pytest.raises(AttributeError, match="'jaxgng.scale' has no attribute 'nothing'"):
        scale.nothing  # noqa: B018
