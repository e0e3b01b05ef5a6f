"""The ``jaxgng`` program: Ctrl-C handling and one-line warnings set up first, then
``jaxgng.cli.main``.

Importing JAX takes seconds, and a Ctrl-C during it can be lost (``jaxgng/cli/process.py``
says how), so the SIGINT handler is installed before ``jaxgng`` is imported: this module loads
``jaxgng/cli/process.py`` (standard library only) by its path, under its own module name, so
that ``jaxgng.cli`` later finds the same module and flag.
"""

from __future__ import annotations

import importlib.util
import os
import sys
import warnings


def _load_process():
    name = "jaxgng.cli.process"
    if name in sys.modules:
        return sys.modules[name]
    package = importlib.util.find_spec("jaxgng")  # finds the package without importing it
    location = os.path.join(package.submodule_search_locations[0], "cli", "process.py")
    spec = importlib.util.spec_from_file_location(name, location)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def main() -> int:
    """Run ``jaxgng`` with ``sys.argv[1:]``; returns the exit status (130 on Ctrl-C)."""
    process = _load_process()
    process.install()
    warnings.showwarning = process.show_warning  # warnings of the imports too
    try:
        # a KeyboardInterrupt raised inside an extension module's initialisation (numpy's,
        # jaxlib's) can crash the interpreter later (SIGSEGV at 0.2 s: 2 of 6 runs), so during
        # the imports a Ctrl-C is only noted, and raised once they are done (1-2 s at most)
        with process.deferred():
            from jaxgng.cli import main as run
        process.check()
    except BaseException:
        if not process.interrupted():
            raise
        print("jaxgng: interrupted", file=sys.stderr)
        return process.EXIT_INTERRUPTED
    return run()


if __name__ == "__main__":
    sys.exit(main())
