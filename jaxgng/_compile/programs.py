"""The fit's jitted programs traced once per machine, not once per process.

The persistent compilation cache (``jaxgng/_compile/cache.py``) stores compiled code, but a new
process must still trace and lower every program to find its entry: the four programs of a fit
trace in about 1.4 s (2026-12-19, commit 3fcff73, the 2-core CPU VM), longer than a warm fit of
a depth frame takes (docs/algorithm.md, "Measured"). ``jax.export``
serialises a traced, lowered program; a later process deserialises it in milliseconds and
compiles it, which the persistent cache answers. The maps are the same bit for bit: the
program is the same StableHLO either way (``tests/compile/test_programs.py`` checks it).

Where: ``<compilation cache dir>/jaxgng-programs/``, so programs are stored exactly when compiled
code is (``JAXGNG_CACHE_DIR=off`` turns both off; a cache the user configured for JAX is used as
it is). One file per program, written to a temporary name and renamed, so a crash or a second
process never leaves half a file.

Integrity: a file is ``jaxgng-program 1\n``, the SHA-256 of the serialised program, then the
program. ``jax.export`` checks nothing: one flipped bit changed a stored phase program's map
without a word (edges 4033 -> 3527, QE 1.76 -> 1.86 cm) or crashed the process (exit 139), in
every later run (2026-12-20, commit f29eafb, the 2-core CPU VM). A file whose checksum does not
match (damaged, cut short, or of an older layout), that does not deserialise, or whose program does
not compile for its inputs is discarded and exported again, which rewrites it; each process warns
once (``cache.note_damaged``). A folder that cannot be written gives one note per process
(``cache.note_unwritable``) and the programs are used from memory.

Key: a SHA-256 of the jaxgng sources (any code change gives new keys), the JAX and jaxlib
versions, the JAX settings that change what is traced, the backend, the program's name, its
static arguments and the shapes and dtypes of its inputs. Stale files are never used, and are
not deleted either: a few hundred kilobytes each (2026-12-15, commit 026e64a, the 2-core CPU VM).

When a program cannot be exported (``flatbuffers``, which ``jax.export`` serialises with, is
missing, or exporting fails) or a fresh export does not compile, the call falls back to the
plain ``jax.jit`` with one warning naming that cause.

Prefetch: a fit calls its five programs (codes, arrange, initialise, shuffle, phase) one after
another, and each first call waits for its program to compile (an empty cache) or to be read
(XLA deserialises each executable in about 0.16 s: 2026-12-19, commit 6715686, the 2-core CPU
VM). ``StoredProgram.prefetch`` prepares a program for given inputs (arrays or
``jax.ShapeDtypeStruct``s) on a thread pool (one thread per core), so ``fit`` asks for all of
them at its start and the cores prepare them side by side; each call then waits for its own.
Programs not stored before are compiled at most two at a time (``COMPILE_AT_ONCE``): XLA
generates much of a program's machine code on one thread, which a second compilation fills, and
each one holds the compiler's memory. The compiled program is the same either way (``Compiled``
of the same lowering).
"""

from __future__ import annotations

import functools
import hashlib
import inspect
import os
import threading
import warnings
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import jax
import jaxlib

from jaxgng._compile.cache import note_damaged, note_unwritable, pack, unpack, write_atomic

_FOLDER = "jaxgng-programs"
_MAGIC = b"jaxgng-program 1\n"  # then the SHA-256 of the serialised program, then the program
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


_PACKAGE = Path(__file__).resolve().parent.parent  # jaxgng/, above this layer's folder


def source_files() -> list[Path]:
    """Every module of the jaxgng package, in a fixed order: what ``_source_digest`` hashes."""
    return sorted(_PACKAGE.rglob("*.py"))


@functools.cache
def _source_digest() -> str:
    """SHA-256 of every jaxgng module, so that a changed library never reads an old program."""
    digest = hashlib.sha256()
    for path in source_files():
        digest.update(path.relative_to(_PACKAGE).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


# Read once at import (about 9 ms: 2026-12-15, commit 4061a96, the 2-core CPU VM), when the code
# that will be traced is loaded: a digest read at the first call could describe sources edited
# after the import, and store the old code's program under the new code's key.
_source_digest()


# Pytree classes that stored programs take or return, with the name ``jax.export`` writes for
# each: a class registers itself (``serialize_as``), so this layer imports none of them.
_SERIALIZED: dict[type, str] = {}


def serialize_as(cls: type, name: str) -> type:
    """Let stored programs take and return ``cls``, a pytree with no static fields."""
    _SERIALIZED[cls] = name
    return cls


def _register_state() -> None:
    """Tell ``jax.export`` how to write the registered classes (once each; on first use, since
    importing ``jax.export`` costs time at ``import jaxgng``)."""
    from jax import export

    with _REGISTERING:
        for cls, name in _SERIALIZED.items():
            if cls in _REGISTERED:
                continue
            export.register_pytree_node_serialization(
                cls,
                serialized_name=name,
                serialize_auxdata=lambda _: b"",
                deserialize_auxdata=lambda _: (),
            )
            _REGISTERED.add(cls)


_REGISTERED: set[type] = set()
_REGISTERING = threading.Lock()


def _inputs(args) -> tuple:
    """The input tree and each leaf's (shape, dtype, weak type): what a program is kept under
    in memory, cheap to hash (a fit looks its programs up two dozen times)."""
    leaves, tree = jax.tree_util.tree_flatten(args)
    return tree, tuple(
        (tuple(aval.shape), aval.dtype, aval.weak_type) for aval in map(jax.typeof, leaves)
    )


def _describe(inputs: tuple) -> str:
    """``_inputs`` as text, for the file's key."""
    tree, avals = inputs
    text = [f"{dtype}{list(shape)}{'w' if weak else ''}" for shape, dtype, weak in avals]
    return f"{tree}|{','.join(text)}"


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
        if len(args) == len(self._signature.parameters) - len(self._static) and set(kwargs) == set(
            self._static
        ):  # the usual call: inputs by position, statics by name
            dynamic, statics = args, kwargs
        else:
            bound = self._signature.bind(*args, **kwargs)
            bound.apply_defaults()
            statics = {k: v for k, v in bound.arguments.items() if k in self._static}
            dynamic = tuple(v for k, v in bound.arguments.items() if k not in self._static)
        # A program sharded over a mesh is left to jit: it is traced per mesh anyway.
        if folder is None or self._failed or statics.get("mesh") is not None:
            return None
        return (_inputs(dynamic), tuple(sorted(statics.items()))), dynamic, statics, folder

    def _prepare(self, memo, dynamic, statics, folder):
        """The compiled program for ``memo`` (also kept for later calls), or None on failure."""
        path = folder / f"{self.name}-{self.key(statics, _describe(memo[0]))}.jaxexport"
        try:
            # A program stored before has its compiled code in the cache: reading it is light,
            # and several are read side by side. A new one is traced and exported side by side
            # (one core's work, little memory) but compiled at most COMPILE_AT_ONCE at a time.
            loaded = self._load(path)
            if loaded is not None:
                try:
                    call = self._compile(loaded, dynamic)
                except Exception as error:  # noqa: BLE001 - stored, but not for these inputs
                    note_damaged("stored program", path, f"it does not compile: {_short(error)}")
                    loaded = None
            if loaded is None:
                loaded = self._export(path, dynamic, statics)
                with _COMPILING:
                    call = self._compile(loaded, dynamic)
        except Exception as error:  # noqa: BLE001 - any failure: the plain jit still works
            with self._lock:
                self._failed = True
                self._loaded.pop(memo, None)
            cause = error if isinstance(error, _ExportError) else _short(error)
            warnings.warn(
                f"jaxgng could not prepare its stored program {self.name!r} ({cause}); it is "
                "traced in every process instead (JAXGNG_CACHE_DIR=off stores no programs)",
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

    @staticmethod
    def _load(path: Path):
        """The program stored at ``path``, or None: none there, or a damaged file (discarded,
        with ``cache.note_damaged``)."""
        from jax import export

        _register_state()
        try:
            stored = path.read_bytes()
        except FileNotFoundError:
            return None
        except OSError:  # unreadable: export it again (and try to replace it)
            return None
        payload = unpack(stored, _MAGIC)
        if payload is None:
            cause = (
                "its checksum does not match: damaged or cut short"
                if stored.startswith(_MAGIC)
                else "not a jaxgng program file"
            )
        else:
            try:
                return jax.jit(export.deserialize(bytearray(payload)).call)
            except Exception as error:  # noqa: BLE001 - whole, but not a program this JAX reads
                cause = f"it does not deserialise: {_short(error)}"
        note_damaged("stored program", path, cause)
        return None

    def _export(self, path: Path, args, statics: dict):
        """Export the program, store it at ``path`` (a folder that cannot be written gets one
        note per process) and return it."""
        from jax import export

        _register_state()
        try:
            exported = export.export(self.jitted)(*args, **statics)
            payload = exported.serialize()
        except ImportError as error:
            raise _ExportError(
                f"jax.export needs a package that is missing ({error}): pip install flatbuffers"
            ) from error
        except Exception as error:  # noqa: BLE001 - reported by _prepare
            raise _ExportError(f"jax.export could not export it: {_short(error)}") from error
        try:
            write_atomic(path, pack(payload, _MAGIC))
        except OSError as error:
            note_unwritable(path.parent, error)
        return jax.jit(exported.call)


class _ExportError(RuntimeError):
    """A program that jax.export could not export or serialise (the message says why)."""


def _short(error: Exception, limit: int = 240) -> str:
    """``Type: first line of the message``, cut at ``limit`` characters, for a warning."""
    text = f"{type(error).__name__}: {str(error).strip().splitlines()[0] if str(error) else ''}"
    return text if len(text) <= limit else text[: limit - 3] + "..."


# Programs not stored before compile at most this many at once. XLA:CPU spreads a program's
# kernels over the cores, but then links and generates their machine code largely on one thread (a
# profile of the phase program: 1.3 s of kernels on both cores, then 1.9 s mostly on one), which a
# second compilation fills. A new process's first `jaxgng fit` of frame-000999 took 5.7-8.0 s
# against 6.8-8.7 s one compilation at a time (four alternating pairs), the fused cloud's 7.3-7.4
# against 7.3-7.8 s (two), for 0.02-0.07 GB more peak RSS (frame) and 0.08-0.12 GB (fused cloud:
# 0.85-0.90 GB, 0.94 GB in a later run) (2026-12-25, commit dfc2726, the 2-core CPU VM;
# experiments/bench/bench_first_fit.py). A bound, not one per core: each compilation holds the
# compiler's memory (with six phase programs, two at once peaked at 1.59-1.62 GB against 1.04-1.08
# GB; 2026-12-19, commit 7a89fdd).
COMPILE_AT_ONCE = 2
_COMPILING = threading.BoundedSemaphore(COMPILE_AT_ONCE)


@functools.cache
def _pool() -> ThreadPoolExecutor:
    """The threads ``prefetch`` prepares programs on, one per core: XLA deserialises a cached
    program on one thread and releases the GIL while it does (compiling already uses every
    core, so an empty cache gains little; docs/algorithm.md)."""
    return ThreadPoolExecutor(max_workers=os.cpu_count() or 2, thread_name_prefix="jaxgng-programs")
