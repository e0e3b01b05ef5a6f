"""Atomic writes: a temporary file beside the target, checked, moved into place, never half a file.

Every writer of ``jaxgng.io`` writes a temporary file beside the target, checks what came out
(a cloud or graph against the rows and bytes its header promises, a PNG by its chunks, a map by
its zip checksums, JSON by parsing it: a writer that fails without saying so, as Open3D's
``write_point_cloud`` does on a full disk, is caught here), and moves it into place with
``os.replace``, so an interrupted or failed write never leaves a broken or half-written file
under the final name, and it refuses to replace an existing file unless asked to
(``overwrite=True``). An output that is a symbolic link is written through to the file the link
names (the link stays). The temporary file is named ``.<name>.<random>.tmp<suffix>``
(``.map.npz.k3j9x2.tmp.npz`` for ``map.npz``); only a process killed outright (``kill -9``, a
power cut) can leave one behind, and the next write to the same path deletes those no live
writer holds (each writer holds a lock on its own).

Several outputs as one unit: inside ``with OutputSet():`` each write is checked and kept as its
temporary file; when the block ends they are all moved into place together, and when it raises
(an error, Ctrl-C) none of them is. ``OutputSet.remove`` deletes a file at the same moment (a
stale output of an earlier run).
"""

from __future__ import annotations

import contextlib
import contextvars
import errno
import glob
import json
import os
import shutil
import tempfile
import zipfile
from collections.abc import Callable
from pathlib import Path

from jaxgng.io.filecheck import check_cloud_file, check_image_file

_CLOUD_SUFFIXES = (".ply", ".pcd", ".xyz", ".xyzrgb", ".xyzn", ".pts")
_OUTPUT_SET: contextvars.ContextVar[OutputSet | None] = contextvars.ContextVar(
    "jaxgng_output_set", default=None
)


def _write_atomically(path: Path, write: Callable[[Path], None], overwrite: bool) -> Path:
    """Run ``write(temporary)`` on a temporary file beside ``path``, check the file it wrote,
    then move it into place (inside an ``OutputSet``: when the set ends)."""
    path = _through_links(Path(path))
    if not path.parent.is_dir():
        raise FileNotFoundError(f"the folder {path.parent} does not exist; create it first")
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a folder, not a file")
    if path.exists() and not overwrite:
        raise _exists(path)
    unit = _OUTPUT_SET.get()
    if unit is not None:
        unit._claim(path)
    _remove_abandoned_temporaries(path)
    # same folder, so the final rename stays on one file system and is atomic; the same suffix,
    # because some writers (Open3D) choose the format by it
    handle, name = tempfile.mkstemp(
        prefix=f".{path.name}.", suffix=f".tmp{path.suffix}", dir=path.parent
    )
    _lock(handle)  # held until closed: marks the temporary file as in use
    temporary = Path(name)
    kept = False
    try:
        # mkstemp makes the file private (0600); give it the permissions a plain open() would
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(temporary, 0o666 & ~umask)
        try:
            write(temporary)
            _check_written(temporary, path)
            with open(temporary, "rb+") as written:
                os.fsync(written.fileno())
        except OSError as error:
            if isinstance(error, WriteFailed) or error.errno not in (errno.ENOSPC, errno.EDQUOT):
                raise
            raise WriteFailed(f"cannot write {path}: {_no_space(path.parent)}") from None
        if unit is not None:
            unit._keep(temporary, path, overwrite, handle)
            kept = True
        elif overwrite:
            os.replace(temporary, path)
        else:
            _move_without_replacing(temporary, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            temporary.unlink()
        raise
    finally:
        if not kept:
            os.close(handle)
    return path


class WriteFailed(OSError):
    """A write that failed (a full disk, a writer that cut its file short); nothing was left
    under the output's name. Its message names the file and the fix."""

    def __str__(self):  # OSError would print "[Errno None] ..."
        return self.args[0]


def _no_space(folder: Path) -> str:
    free = shutil.disk_usage(folder).free
    return (
        f"no space left on the disk holding {folder} ({free} bytes free): free some space "
        "there or write the output elsewhere"
    )


def _check_written(temporary: Path, path: Path) -> None:
    """Raise ``WriteFailed`` naming ``path`` when the file a writer left in ``temporary`` is
    empty or cut short (checked by ``path``'s suffix: clouds and graphs against their header,
    PNG by its chunks, ``.npz`` by its zip checksums, JSON by parsing it)."""
    suffix = path.suffix.lower()
    try:
        if temporary.stat().st_size == 0:
            raise ValueError("it is empty")
        if suffix in _CLOUD_SUFFIXES:
            check_cloud_file(temporary)
        elif suffix in (".png", ".jpg", ".jpeg"):
            check_image_file(temporary)
        elif suffix == ".npz":
            try:
                with zipfile.ZipFile(temporary) as archive:
                    damaged = archive.testzip()
            except (zipfile.BadZipFile, EOFError) as error:
                raise ValueError(f"it is not a whole zip archive ({error})") from None
            if damaged is not None:
                raise ValueError(f"its entry {damaged} fails its checksum")
        elif suffix == ".json":
            try:
                json.loads(temporary.read_text(encoding="utf-8"))
            except (UnicodeDecodeError, json.JSONDecodeError) as error:
                raise ValueError(f"it does not parse as JSON ({error})") from None
    except ValueError as error:
        detail = str(error).replace(str(temporary), "the file")
        raise write_failed(path, detail) from None


def write_failed(path: Path, detail: str) -> WriteFailed:
    """The ``WriteFailed`` of ``path``: what went wrong (``detail``) and the likely cause."""
    free = shutil.disk_usage(path.parent).free
    cause = (
        _no_space(path.parent)
        if free < (1 << 20)
        else "check the disk it is on (and its permissions), then run again"
    )
    return WriteFailed(f"writing {path} failed, so it was not written: {detail}; {cause}")


def _through_links(path: Path) -> Path:
    """The file a symbolic link ``path`` names (the link itself is kept), else ``path``."""
    if path.is_symlink():
        return Path(os.path.realpath(path))
    return path


class OutputSet:
    """Outputs written as one unit: all of them moved into place when the block ends, none when
    it raises.

    ``before_commit`` runs just before the moves (it may raise, e.g. on a pending Ctrl-C: then
    nothing is moved); ``guard`` is a context manager factory the moves run inside (the command
    line holds Ctrl-C back there, so that the moves are not cut half-way). When a move fails,
    the ones done are undone (a replaced file is put back).

    Example::

        with OutputSet():
            save_map("map.npz", state)
            export_graph_ply("map.ply", nodes, edges)   # both, or neither
    """

    def __init__(self, *, before_commit: Callable[[], None] | None = None, guard=None):
        self._before_commit = before_commit
        self._guard = guard or contextlib.nullcontext
        self._kept: list[tuple[Path, Path, bool, int]] = []  # temporary, path, overwrite, lock
        self._claimed: set[str] = set()
        self._stale: list[Path] = []
        self._token = None

    def __enter__(self) -> OutputSet:
        if _OUTPUT_SET.get() is not None:
            raise RuntimeError("OutputSet blocks do not nest")
        self._token = _OUTPUT_SET.set(self)
        return self

    def __exit__(self, kind, value, traceback) -> bool:
        _OUTPUT_SET.reset(self._token)
        if kind is None:
            self._commit()
        else:
            self._discard()
        return False

    def remove(self, path) -> None:
        """Delete ``path`` (when it exists) when the outputs are moved into place."""
        self._stale.append(Path(path))

    @property
    def paths(self) -> list[Path]:
        """The outputs written so far (where they will be)."""
        return [path for _, path, _, _ in self._kept]

    def _claim(self, path: Path) -> None:
        key = os.path.realpath(path)
        if key in self._claimed:
            raise ValueError(f"{path} is written twice in one set of outputs; give another name")
        self._claimed.add(key)

    def _keep(self, temporary: Path, path: Path, overwrite: bool, handle: int) -> None:
        self._kept.append((temporary, path, overwrite, handle))

    def _discard(self) -> None:
        for temporary, _, _, handle in self._kept:
            with contextlib.suppress(FileNotFoundError):
                temporary.unlink()
            os.close(handle)
        self._kept = []

    def _commit(self) -> None:
        with self._guard():
            try:
                if self._before_commit is not None:
                    self._before_commit()
                self._move_all()
            except BaseException:
                self._discard()
                raise
            written = {os.path.realpath(path) for path in self.paths}
            for _, _, _, handle in self._kept:
                os.close(handle)
            self._kept = []
            for path in self._stale:
                if os.path.realpath(path) not in written:
                    with contextlib.suppress(FileNotFoundError):
                        path.unlink()

    def _move_all(self) -> None:
        done: list[tuple[Path, Path | None]] = []  # path, the backup of the file it replaced
        try:
            for temporary, path, overwrite, _ in self._kept:
                backup = None
                if overwrite and path.exists():
                    backup = _backup(path)
                    os.replace(temporary, path)
                elif overwrite:
                    os.replace(temporary, path)
                else:
                    _move_without_replacing(temporary, path)
                done.append((path, backup))
        except BaseException:
            for path, backup in reversed(done):  # put back what was there before
                if backup is None:
                    path.unlink(missing_ok=True)
                else:
                    os.replace(backup, path)
            raise
        for _, backup in done:
            if backup is not None:
                backup.unlink(missing_ok=True)


def _backup(path: Path) -> Path | None:
    """A hard link to ``path`` beside it (named as a temporary file), or None without links."""
    backup = Path(
        tempfile.mktemp(prefix=f".{path.name}.", suffix=f".tmp{path.suffix}", dir=path.parent)
    )
    try:
        os.link(path, backup)
    except OSError:
        return None
    return backup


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
