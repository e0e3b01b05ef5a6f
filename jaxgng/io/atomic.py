"""Atomic writes: a temporary file beside the target, moved into place, never half a file.

Every writer of ``jaxgng.io`` writes a temporary file beside the target and moves it into place
with ``os.replace``, so an interrupted write never leaves a broken or half-written file, and it
refuses to replace an existing file unless asked to (``overwrite=True``). The temporary file is
named ``.<name>.<random>.tmp<suffix>`` (``.map.npz.k3j9x2.tmp.npz`` for ``map.npz``); only a
process killed outright (``kill -9``, a power cut) can leave one behind, and the next write to
the same path deletes those no live writer holds (each writer holds a lock on its own).
"""

from __future__ import annotations

import contextlib
import glob
import os
import tempfile
from collections.abc import Callable
from pathlib import Path


def _write_atomically(path: Path, write: Callable[[Path], None], overwrite: bool) -> Path:
    """Run ``write(temporary)`` on a temporary file beside ``path``, then move it into place."""
    path = Path(path)
    if not path.parent.is_dir():
        raise FileNotFoundError(f"the folder {path.parent} does not exist; create it first")
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a folder, not a file")
    if path.exists() and not overwrite:
        raise _exists(path)
    _remove_abandoned_temporaries(path)
    # same folder, so the final rename stays on one file system and is atomic; the same suffix,
    # because some writers (Open3D) choose the format by it
    handle, name = tempfile.mkstemp(
        prefix=f".{path.name}.", suffix=f".tmp{path.suffix}", dir=path.parent
    )
    _lock(handle)  # held until closed: marks the temporary file as in use
    temporary = Path(name)
    try:
        # mkstemp makes the file private (0600); give it the permissions a plain open() would
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(temporary, 0o666 & ~umask)
        write(temporary)
        with open(temporary, "rb+") as written:
            os.fsync(written.fileno())
        if overwrite:
            os.replace(temporary, path)
        else:
            _move_without_replacing(temporary, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            temporary.unlink()
        raise
    finally:
        os.close(handle)
    return path


class _OutputExists(FileExistsError):
    """FileExistsError with ``filename`` set (the command line names its --force with it)."""

    def __str__(self):  # OSError would print "[Errno None] None: <filename>"
        return self.args[0]


def _exists(path: Path) -> FileExistsError:
    error = _OutputExists(f"{path} exists; pass overwrite=True to replace it")
    error.filename = str(path)
    return error


def _lock(handle: int, blocking: bool = True) -> bool:
    """An exclusive advisory lock on an open file; False when another process holds one."""
    try:
        import fcntl
    except ImportError:  # no advisory locks (Windows): temporaries are then never cleaned
        return not blocking
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
    except OSError:
        return False
    return True


def _remove_abandoned_temporaries(path: Path) -> None:
    """Delete ``.<name>.*.tmp<suffix>`` beside ``path`` left by writers that were killed."""
    pattern = f".{glob.escape(path.name)}.*.tmp{glob.escape(path.suffix)}"
    for name in glob.glob(pattern, root_dir=path.parent):  # the leading dot matches hidden names
        leftover = path.parent / name
        try:
            handle = os.open(leftover, os.O_RDWR)
        except OSError:  # gone meanwhile, or not ours to touch
            continue
        try:
            if _lock(handle, blocking=False):  # no live writer holds it
                leftover.unlink(missing_ok=True)
        finally:
            os.close(handle)


def _move_without_replacing(temporary: Path, path: Path) -> None:
    # a hard link fails if the target appeared meanwhile, which os.replace would silently clobber
    try:
        os.link(temporary, path)
    except FileExistsError:
        raise _exists(path) from None
    except OSError:  # file systems without hard links
        if path.exists():
            raise _exists(path) from None
        os.replace(temporary, path)
        return
    temporary.unlink()
