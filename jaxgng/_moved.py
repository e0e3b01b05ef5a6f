"""The module paths of jaxgng before its packages by layer, kept as aliases of their new homes.

``import jaxgng.multiview`` (say) gives ``jaxgng.calibration.build`` itself, so attributes read
and patched through the old path are the new module's; a module that was split in two gives a
module whose attributes are read from both. Each old path warns once (``DeprecationWarning``)
and will go in a later release; the moves are listed in CHANGELOG.md.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import types
import warnings

MOVED = {
    "jaxgng.batches": "jaxgng.gng.batches",
    "jaxgng.cache": "jaxgng._compile.cache",
    "jaxgng.clouds": "jaxgng.registration.inputs",
    "jaxgng.config": "jaxgng.gng.config",
    "jaxgng.continuation": "jaxgng.gng.continuation",
    "jaxgng.curves": "jaxgng._util.curves",
    "jaxgng.cycles": "jaxgng.calibration.cycles",
    "jaxgng.data": "jaxgng._util.data",
    "jaxgng.depth_noise": "jaxgng.scenes.depth_noise",
    "jaxgng.features": "jaxgng.registration.features",
    "jaxgng.filecheck": "jaxgng.io.filecheck",
    "jaxgng.fitting": "jaxgng.gng.fitting",
    "jaxgng.global_registration": "jaxgng.registration.global_stage",
    "jaxgng.initialise": "jaxgng.gng.initialise",
    "jaxgng.joint": "jaxgng.calibration.joint",
    "jaxgng.learning": "jaxgng.gng.learning",
    "jaxgng.map_options": "jaxgng.calibration.options",
    "jaxgng.merged": "jaxgng.calibration.result",
    "jaxgng.origin": "jaxgng._util.origin",
    "jaxgng.pair_candidates": "jaxgng.calibration.candidates",
    "jaxgng.placement": "jaxgng.calibration.placement",
    "jaxgng.posegraph": "jaxgng.calibration.posegraph",
    "jaxgng.programs": "jaxgng._compile.programs",
    "jaxgng.refinement": "jaxgng.registration.local_stage",
    "jaxgng.registration_config": "jaxgng.registration.config",
    "jaxgng.render": "jaxgng.viz.render",
    "jaxgng.residuals": "jaxgng.calibration.residuals",
    "jaxgng.segments": "jaxgng.analysis.segments",
    "jaxgng.state": "jaxgng.gng.state",
    "jaxgng.synthetic": "jaxgng.scenes.synthetic",
    "jaxgng.units": "jaxgng.io.units",
    "jaxgng.visibility": "jaxgng.calibration.visibility",
    "jaxgng.walkable": "jaxgng.analysis.walkable",
}
# Modules split in two or three: their names are read from these, in order.
SPLIT = {
    "jaxgng.assignment": ("jaxgng.analysis.assign", "jaxgng.gng.winners"),
    "jaxgng.greedy": ("jaxgng.calibration.greedy", "jaxgng.calibration.pairs"),
    "jaxgng.multiview": ("jaxgng.calibration.build", "jaxgng.calibration"),  # and its re-exports
    "jaxgng.nearest": ("jaxgng.gng.winners", "jaxgng.analysis.assign"),
    "jaxgng.scale": ("jaxgng._compile.buckets", "jaxgng.gng.cameras", "jaxgng.gng.distributed"),
}


def _warn(old: str, new: str) -> None:
    warnings.warn(
        f"{old} moved to {new} (jaxgng's packages by layer, CHANGELOG.md); the old path is an "
        "alias that a later release removes",
        DeprecationWarning,
        stacklevel=4,
    )


class _Alias(importlib.abc.Loader):
    def __init__(self, old: str):
        self.old = old

    def create_module(self, spec):
        if self.old in MOVED:
            module = importlib.import_module(MOVED[self.old])
            self.spec = module.__spec__  # the import machinery sets the alias's: put it back
            _warn(self.old, MOVED[self.old])
            return module
        homes = [importlib.import_module(name) for name in SPLIT[self.old]]
        module = types.ModuleType(self.old, f"Alias of {', '.join(SPLIT[self.old])}.")

        def find(name):
            for home in homes:
                if hasattr(home, name):
                    return getattr(home, name)
            raise AttributeError(f"module {self.old!r} has no attribute {name!r}")

        module.__getattr__ = find
        _warn(self.old, " and ".join(SPLIT[self.old]))
        self.spec = None
        return module

    def exec_module(self, module):
        if self.spec is not None:
            module.__spec__ = self.spec


class _Finder(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname, path=None, target=None):
        if fullname in MOVED or fullname in SPLIT:
            return importlib.util.spec_from_loader(fullname, _Alias(fullname))
        return None


def install() -> None:
    """Serve the old paths (once per process)."""
    if not any(isinstance(finder, _Finder) for finder in sys.meta_path):
        sys.meta_path.append(_Finder())
