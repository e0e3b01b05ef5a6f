"""The fit's jitted programs traced once per machine, not once per process.

The persistent compilation cache (``jaxgng/cache.py``) stores compiled code, but a new process
must still trace and lower every program to find its entry: for a fit of a 293k-point frame
that was about 7 s of a second process's 9.7 s first fit (measured with cProfile; the fit
itself takes 2 s), when each of six phase programs traced ``learn`` once per slot bound (the
four programs of a fit now trace in about 1.4 s on this CPU). ``jax.export``
serialises a traced, lowered program; a later process deserialises it in milliseconds and
compiles it, which the persistent cache answers. The maps are the same bit for bit: the
program is the same StableHLO either way (``tests/test_fidelity.py`` checks it).

Where: ``<compilation cache dir>/jaxgng-programs/``, so programs are stored exactly when compiled
code is (``JAXGNG_CACHE_DIR=off`` turns both off; a cache the user configured for JAX is used as
it is). One file per program, written to a temporary name and renamed, so a crash or a second
process never leaves half a file; a file that cannot be read is exported again.

Key: a SHA-256 of the jaxgng sources (any code change gives new keys), the JAX and jaxlib
versions, the JAX settings that change what is traced, the backend, the program's name, its
static arguments and the shapes and dtypes of its inputs. Stale files are never used, and are
not deleted either: a few hundred kilobytes each.

When a program cannot be stored (``flatbuffers``, which ``jax.export`` serialises with, is
missing, or exporting fails), the call falls back to the plain ``jax.jit`` with one warning.

Prefetch: a fit calls its four programs (order, initialise, shuffle, phase) one after another,
and each first call waits for its program to compile (an empty cache) or to be read (XLA
deserialises each executable in about 0.16 s on this CPU). ``StoredProgram.prefetch`` prepares
a program for given inputs (arrays or ``jax.ShapeDtypeStruct``s) on a thread pool (one thread
per core), so ``fit`` asks for all of them at its start and the cores prepare them side by
side; each call then waits for its own. Programs not stored before are compiled one at a time
(``_COMPILING``): XLA's compiler already uses every core, and two compilations at once only
add their memory. The compiled program is the same either way (``Compiled`` of the same
lowering).
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import inspect
import os
import tempfile
import threading
import warnings
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import jax
import jaxlib

_FOLDER = "jaxgng-programs"
_SETTINGS = (
    "jax_enable_x64",
    "jax_threefry_partitionable",
    "jax_default_matmul_precision",
    "jax_default_prng_impl",
    "jax_numpy_rank_promotion",
    "jax_numpy_dtype_promotion",
)


def program_dir() -> Path | None:
    """Where programs are stored now: beside the persistent compilation cache, else None."""
    cache = jax.config.jax_compilation_cache_dir
    return Path(cache) / _FOLDER if cache else None


@functools.cache
def _source_digest() -> str:
    """SHA-256 of every jaxgng module, so that a changed library never reads an old program."""
    digest = hashlib.sha256()
    for path in sorted(Path(__file__).parent.rglob("*.py")):
        digest.update(path.relative_to(Path(__file__).parent).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


# Read once at import (about 9 ms), when the code that will be traced is loaded: a digest read
# at the first call could describe sources edited after the import, and store the old code's
# program under the new code's key.
_source_digest()


@functools.cache
def _register_state() -> None:
    """Let ``jax.export`` write ``GNGState`` in its calling convention (no static fields)."""
    from jax import export

    from jaxgng.state import GNGState

    export.register_pytree_node_serialization(
        GNGState,
        serialized_name="jaxgng.GNGState",
        serialize_auxdata=lambda _: b"",
        deserialize_auxdata=lambda _: (),
    )


def _describe(args) -> str:
    """The input tree and each leaf's shape, dtype and weak type, as text for the key."""
    leaves, tree = jax.tree_util.tree_flatten(args)
    avals = []
    for leaf in leaves:
        aval = jax.typeof(leaf)
        avals.append(f"{aval.dtype}{list(aval.shape)}{'w' if aval.weak_type else ''}")
    return f"{tree}|{','.join(avals)}"


class StoredProgram:
    """``jax.jit(fn, static_argnames)``, its traced program stored on disk for later processes.

    Args:
      fn: a pure function of arrays (or pytrees of them, ``GNGState`` included) whose static
        parameters come after all the others.
      name: a name unique among stored programs (part of the key).
      static_argnames: the static parameters, as for ``jax.jit``; they may be passed by
        position or keyword.
    """

    def __init__(self, fn: Callable, name: str, static_argnames: tuple[str, ...] = ()):
        self.jitted = jax.jit(fn, static_argnames=static_argnames)
        self.name = name
        self._signature = inspect.signature(fn)
        self._static = tuple(static_argnames)
        order = list(self._signature.parameters)
        if any(order.index(s) < len(order) - len(self._static) for s in self._static):
            raise ValueError(f"{name}: the static parameters {self._static} must come last")
        self._loaded: dict = {}  # memo -> compiled program, or the Future of one being prepared
        self._lock = threading.Lock()
        self._failed = False
        functools.update_wrapper(self, fn)

    def __getattr__(self, name):
        # lower, trace, eval_shape, ...: those of the jitted function.
        return getattr(self.jitted, name)

    def __call__(self, *args, **kwargs):
        found = self._resolve(args, kwargs)
        if found is None:
            return self.jitted(*args, **kwargs)
        memo, dynamic, statics, folder = found
        with self._lock:
            call = self._loaded.get(memo)
        if call is None:
            call = self._prepare(memo, dynamic, statics, folder)
        elif isinstance(call, Future):
            call = call.result()
        if call is None:  # storing failed: the plain jit still works
            return self.jitted(*args, **kwargs)
        return call(*dynamic)

    def prefetch(self, *args, **kwargs) -> None:
        """Load (or export) and compile the program for these inputs in a background thread.

        A fit calls its programs one after another; preparing them all at once spreads their
        reads from the persistent cache over the cores. The call with the same inputs' shapes
        then waits for it. Only shapes and dtypes are read: arrays still being computed and
        ``jax.ShapeDtypeStruct``s are fine. Does nothing when programs are not stored.
        """
        found = self._resolve(args, kwargs)
        if found is None:
            return
        memo, dynamic, statics, folder = found
        with self._lock:
            if memo not in self._loaded:
                self._loaded[memo] = _pool().submit(self._prepare, memo, dynamic, statics, folder)

    def _resolve(self, args, kwargs):
        """``(memo, dynamic inputs, statics, folder)`` of a call on the stored path, else None."""
        folder = program_dir()
        bound = self._signature.bind(*args, **kwargs)
        bound.apply_defaults()
        statics = {k: v for k, v in bound.arguments.items() if k in self._static}
        # A program sharded over a mesh is left to jit: it is traced per mesh anyway.
        if folder is None or self._failed or statics.get("mesh") is not None:
            return None
        dynamic = tuple(v for k, v in bound.arguments.items() if k not in self._static)
        return (_describe(dynamic), tuple(sorted(statics.items()))), dynamic, statics, folder

    def _prepare(self, memo, dynamic, statics, folder):
        """The compiled program for ``memo`` (also kept for later calls), or None on failure."""
        path = folder / f"{self.name}-{self.key(statics, memo[0])}.jaxexport"
        try:
            # A program stored before has its compiled code in the cache: reading it is light,
            # and several are read side by side. A new one is traced and exported side by side
            # (one core's work, little memory) but compiled one at a time.
            stored = path.exists()
            loaded = self._load_or_export(path, dynamic, statics)
            with contextlib.nullcontext() if stored else _COMPILING:
                call = self._compile(loaded, dynamic)
        except Exception as error:  # noqa: BLE001 - any failure: the plain jit still works
            with self._lock:
                self._failed = True
                self._loaded.pop(memo, None)
            warnings.warn(
                f"jaxgng could not store its program {self.name!r} ({error}); it will be "
                "traced in every process (install flatbuffers, or set JAXGNG_CACHE_DIR=off "
                "to silence this)",
                stacklevel=3,
            )
            return None
        with self._lock:
            self._loaded[memo] = call
        return call

    def key(self, statics: dict, description: str) -> str:
        """The file name of this program for these statics and inputs."""
        parts = [
            _source_digest(),
            jax.__version__,
            jaxlib.__version__,
            jax.default_backend(),
            *(f"{name}={getattr(jax.config, name)}" for name in _SETTINGS),
            self.name,
            repr(sorted(statics.items())),
            description,
        ]
        return hashlib.sha256("\n".join(parts).encode()).hexdigest()

    @staticmethod
    def _compile(loaded, args):
        """The executable of the loaded program: compiled, or read from the persistent cache."""
        return loaded.lower(*args).compile()

    def _load_or_export(self, path: Path, args, statics: dict):
        from jax import export

        _register_state()
        exported = None
        if path.exists():
            try:
                exported = export.deserialize(bytearray(path.read_bytes()))
            except Exception:  # noqa: BLE001 - a damaged file is exported again below
                exported = None
        if exported is None:
            exported = export.export(self.jitted)(*args, **statics)
            _write_atomic(path, exported.serialize())
        return jax.jit(exported.call)


# Held while a program not stored before is compiled. XLA's compiler already uses
# every core, so compiling two at once does not finish sooner and adds their memory: the first
# `jaxgng fit frame-000999.ply` of a new process peaked at 1.59-1.62 GB RSS compiled together,
# 1.04-1.08 GB one at a time, in the same time within the machine's drift
# (experiments/bench_first_fit.py, docs/algorithm.md).
_COMPILING = threading.Lock()


@functools.cache
def _pool() -> ThreadPoolExecutor:
    """The threads ``prefetch`` prepares programs on, one per core: XLA deserialises a cached
    program on one thread and releases the GIL while it does (compiling already uses every
    core, so an empty cache gains little; docs/algorithm.md)."""
    return ThreadPoolExecutor(max_workers=os.cpu_count() or 2, thread_name_prefix="jaxgng-programs")


def _write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file in the same folder and a rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(handle, "wb") as file:
            file.write(data)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
