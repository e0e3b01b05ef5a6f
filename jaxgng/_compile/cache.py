"""A persistent XLA compilation cache, on by default, so a second process compiles nothing.

Every new Python process would otherwise compile the fit's programs again (10-15 s on the 2-core
CPU VM, 2026-12-15, commit a82e457: most of a command-line fit). On ``import jaxgng`` the cache is
turned on in

- ``$JAXGNG_CACHE_DIR`` when set; ``off``, ``none``, ``0``, ``false``, ``no``, ``disable``,
  ``disabled`` (any case) or an empty value turn the cache off, so that none of them becomes a
  folder of that name; else
- ``$XDG_CACHE_HOME/jaxgng/xla``, else ``~/.cache/jaxgng/xla``,

unless the user has configured JAX's own cache (``jax_compilation_cache_dir`` or
``$JAX_COMPILATION_CACHE_DIR``), which is then left as it is. Programs are cached whatever
their compile time, since the fit's small programs add up. JAX keys each entry by the program,
the JAX/XLA versions and the device, so a stale entry is never used. Beside it,
``jaxgng/_compile/programs.py`` stores the traced programs themselves, so that a later process skips
tracing too.

Damage. JAX's file cache writes an entry in place, never checks it, and never replaces an
entry it failed to read: after a short write (a full disk) or a damaged byte every later
process warned ``incomplete or truncated stream`` and compiled again (14-28 s instead of 4 s),
for ever (2026-12-20, commit f29eafb, the 2-core CPU VM). In jaxgng's own folder (not in a cache the
user configured for JAX) each entry is therefore written whole or not at all (a temporary file
linked into place) with its SHA-256 beside it in ``<entry>.sha256`` (``_CheckedCache``; the entry
itself stays as JAX writes it, so an older jaxgng sharing the folder still reads it); an entry whose
checksum does not match, or (without one) that does not decompress, is deleted and compiled again,
which writes it anew, with one warning per process naming the cause (``note_damaged``).

A folder that cannot be written (read-only, full, not ours) is read as it is; what cannot be
stored is compiled in every process, and one short note per process says so
(``note_unwritable``) instead of a warning per program.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import threading
import warnings
from pathlib import Path

import jax

_OFF = ("", "0", "off", "none", "false", "no", "disable", "disabled")
_DIGEST = 32
_notes: set[str] = set()
_notes_lock = threading.Lock()


def default_cache_dir() -> Path | None:
    """The directory ``enable_default`` uses, or None when ``$JAXGNG_CACHE_DIR`` turns it off."""
    chosen = os.environ.get("JAXGNG_CACHE_DIR")
    if chosen is not None:
        return None if chosen.strip().lower() in _OFF else Path(chosen).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base).expanduser() / "jaxgng" / "xla"


def enable_default() -> Path | None:
    """Turn the persistent cache on (see the module docstring); returns the directory used.

    Returns None, changing nothing, when the cache is off or the user configured JAX's own.
    A directory that cannot be created turns the cache off rather than failing the import,
    with one short note.
    """
    if jax.config.jax_compilation_cache_dir or os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return None
    path = default_cache_dir()
    if path is None:
        return None
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        _note(
            "create",
            f"jaxgng cannot create its compilation cache {path} ({_reason(error)}): every "
            "process compiles its programs again; set JAXGNG_CACHE_DIR to a writable folder "
            "(or to off)",
        )
        return None
    _check_entries_in(path)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path


def note_unwritable(folder, error: OSError) -> None:
    """One short note per process: the cache ``folder`` cannot be written (``error``)."""
    _note(
        "write",
        f"jaxgng cannot write to its cache {folder} ({_reason(error)}): what it holds is used, "
        "what is missing is compiled again in every process; free space, make it writable, or "
        "set JAXGNG_CACHE_DIR to a writable folder (or to off)",
    )


def note_damaged(kind: str, path, cause: str) -> None:
    """One warning per process and ``kind`` of entry: ``path`` was damaged (``cause``) and is
    being replaced."""
    _note(
        f"damaged {kind}",
        f"jaxgng found a damaged {kind} in its cache, {Path(path).name} ({cause}): it was "
        f"discarded and is made again (further damaged {kind}s are replaced without a word)",
    )


def _whole_temporary(path: Path, data: bytes) -> str:
    """A temporary file beside ``path`` (``.NAME.RANDOM.tmp``, same folder: same file system)
    holding all of ``data``; removed again if writing it fails. Raises OSError."""
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(handle, "wb") as file:
            file.write(data)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    return temporary


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a whole temporary file and a rename, so that a reader sees
    the whole file or none (a crash or a full disk leaves at most the temporary, which is
    removed when the write fails). Raises OSError.

    The cache's writes (compiled code, stored programs); a user's outputs go through
    ``jaxgng.io.atomic``, which also checks what a writer wrote, locks and moves outputs as one.
    """
    temporary = _whole_temporary(path, data)
    try:
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def pack(data: bytes, magic: bytes) -> bytes:
    """``data`` with ``magic`` and its SHA-256 in front (``unpack`` checks them)."""
    return magic + hashlib.sha256(data).digest() + data


def unpack(stored: bytes, magic: bytes) -> bytes | None:
    """The data ``pack`` framed, or None when ``stored`` does not start with ``magic`` or its
    checksum does not match (a damaged or cut-short file)."""
    if not stored.startswith(magic) or len(stored) < len(magic) + _DIGEST:
        return None
    digest = stored[len(magic) : len(magic) + _DIGEST]
    data = stored[len(magic) + _DIGEST :]
    return data if hashlib.sha256(data).digest() == digest else None


def _note(topic: str, message: str) -> None:
    with _notes_lock:
        if topic in _notes:
            return
        _notes.add(topic)
    warnings.warn(message, stacklevel=3)


def _reason(error: OSError) -> str:
    """``Read-only file system``, ``No space left on device``, ...: the cause, in short."""
    return getattr(error, "strerror", None) or f"{type(error).__name__}: {error}"


# --- checked entries in jaxgng's own cache folder --------------------------------------------

_CHECKED: set[str] = set()  # folders whose entries are checked (jaxgng's own)


def _check_entries_in(path: Path) -> None:
    """Have JAX's file cache in ``path`` check and write its entries as ``_CheckedCache`` does.

    JAX offers no hook for this: its private ``compilation_cache.get_file_cache`` is wrapped so
    that the cache it builds for ``path`` (and only that) is checked. A JAX without that
    function keeps its plain cache.
    """
    try:
        from jax._src import compilation_cache
    except ImportError:  # pragma: no cover - another JAX layout: the plain cache
        return
    original = getattr(compilation_cache, "get_file_cache", None)
    if original is None:  # pragma: no cover
        return
    _CHECKED.add(os.path.realpath(path))
    if getattr(original, "_jaxgng_checked", False):
        return

    def get_file_cache(cache_path, *args, **kwargs):
        found = original(cache_path, *args, **kwargs)
        if found is None or os.path.realpath(str(cache_path)) not in _CHECKED:
            return found
        cache, where = found
        if type(cache).__name__ != "LRUCache":  # a verification cache: leave it to JAX
            return found
        return _CheckedCache(cache), where

    get_file_cache._jaxgng_checked = True
    compilation_cache.get_file_cache = get_file_cache


class _CheckedCache:
    """JAX's ``LRUCache`` whose entries are written whole, with a checksum beside each.

    The entry itself stays as JAX writes it, so that any JAX or jaxgng sharing the folder reads
    it; its SHA-256 goes to ``<entry>.sha256``. ``get`` returns an entry only when it matches
    its checksum (an entry without one, written by JAX itself or before the checksums, when it
    decompresses); otherwise it deletes both files and answers a miss, so that JAX compiles the
    program and ``put`` writes it anew. ``put`` writes a temporary file and links it into place
    (the first of two processes writing one entry wins, and only the winner writes its
    checksum), and a folder that cannot be written gets one note per process
    (``note_unwritable``) instead of JAX's warning per entry.
    """

    def __init__(self, base):
        self._base = base
        self._path = base._path

    def __getattr__(self, name):
        return getattr(self._base, name)

    def _file(self, key: str) -> Path:
        from jax._src import lru_cache

        return Path(str(self._base.path)) / f"{key}{getattr(lru_cache, '_CACHE_SUFFIX', '-cache')}"

    def get(self, key: str) -> bytes | None:
        try:
            stored = self._base.get(key)
        except OSError:
            return None
        if stored is None:
            return None
        entry = self._file(key)
        checksum = entry.with_name(entry.name + _CHECKSUM_SUFFIX)
        try:
            want = checksum.read_bytes()
        except OSError:  # none: written by JAX itself, or a process killed before writing it
            want = None
        if want is not None:
            if _sha256(stored) == want:
                return stored
            cause = "its checksum does not match: damaged or cut short"
        elif _decompresses(stored):
            return stored
        else:
            cause = "it does not decompress: damaged or cut short"
        note_damaged("compiled program", entry, cause)
        for path in (entry, checksum):
            try:
                path.unlink(missing_ok=True)
            except OSError:
                pass  # a read-only folder: the put below cannot replace it either
        return None

    def put(self, key: str, value: bytes) -> None:
        entry = self._file(key)
        try:
            if getattr(self._base, "eviction_enabled", False):
                self._base.put(key, value)  # its lock, access times and eviction; no checksum
            elif _link_new(entry, value):
                write_atomic(entry.with_name(entry.name + _CHECKSUM_SUFFIX), _sha256(value))
        except OSError as error:
            note_unwritable(entry.parent, error)

    def clear(self):
        return self._base.clear()


_CHECKSUM_SUFFIX = ".sha256"


def _sha256(data: bytes) -> bytes:
    return hashlib.sha256(data).digest()


def _link_new(path: Path, data: bytes) -> bool:
    """Write ``data`` to ``path`` unless it exists: a whole temporary file, linked into place
    (renamed where links are not supported). Returns whether this call wrote it."""
    temporary = _whole_temporary(path, data)
    try:
        try:
            os.link(temporary, path)
        except FileExistsError:
            return False
        except OSError:  # no hard links here (or no writing at all: then this raises too)
            os.replace(temporary, path)
    finally:
        Path(temporary).unlink(missing_ok=True)
    return True


def _decompresses(stored: bytes) -> bool:
    """Whether JAX can decompress an unframed entry (zlib checks its adler32; zstd its frame)."""
    try:
        from jax._src import compilation_cache

        compilation_cache.decompress_executable(stored)
    except Exception:  # noqa: BLE001 - any failure: the entry is not usable
        return False
    return True
