"""jaxgng._compile.cache: checksums on compiled entries, damaged entries replaced once, a
read-only folder noted once, and the values that turn the cache off."""

import json
import os
import subprocess
import sys
import zlib
from pathlib import Path

import pytest

from jaxgng._compile import cache

CACHE_PROBE = r"""
import json, os, sys, warnings

if "readonly" in sys.argv:  # the cache folder as on a read-only file system (root ignores modes)
    import builtins, errno, io
    root = os.path.realpath(os.environ["JAXGNG_CACHE_DIR"])

    def refused(path):
        try:
            return os.path.realpath(os.fsdecode(path)).startswith(root)
        except TypeError:
            return False

    def erofs(path):
        return OSError(errno.EROFS, os.strerror(errno.EROFS), os.fsdecode(path))

    real_os_open, real_io_open, real_mkdir = os.open, io.open, os.mkdir
    real_replace, real_unlink = os.replace, os.unlink

    def os_open(path, flags, *args, **kwargs):
        if flags & (os.O_WRONLY | os.O_RDWR | os.O_CREAT) and refused(path):
            raise erofs(path)
        return real_os_open(path, flags, *args, **kwargs)

    def io_open(file, mode="r", *args, **kwargs):
        if not isinstance(file, int) and set(mode) & set("wax+") and refused(file):
            raise erofs(file)
        return real_io_open(file, mode, *args, **kwargs)

    def mkdir(path, *args, **kwargs):
        if refused(path) and not os.path.isdir(path):
            raise erofs(path)
        return real_mkdir(path, *args, **kwargs)

    def replace(source, target, *args, **kwargs):
        if refused(target):
            raise erofs(target)
        return real_replace(source, target, *args, **kwargs)

    def unlink(path, *args, **kwargs):
        if refused(path):
            raise erofs(path)
        return real_unlink(path, *args, **kwargs)

    os.open, io.open, builtins.open, os.mkdir = os_open, io_open, io_open, mkdir
    os.replace, os.rename, os.link, os.unlink, os.remove = replace, replace, replace, unlink, unlink

import hashlib

import jax
import numpy as np

events = []
jax.monitoring.register_event_listener(lambda event, **kwargs: events.append(event))
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    import jaxgng

    cloud = np.random.default_rng(0).uniform(size=(1500, 3)).astype(np.float32)
    config = jaxgng.GNGConfig(max_nodes=48, n_starts=4, n_phases=2)
    state = jaxgng.fit(cloud, seed=0, config=config)
    nodes, _ = jaxgng.export_graph(state)
    index, distance = jaxgng.assign(cloud, nodes)
digest = hashlib.sha256()
for leaf in (*jax.tree.leaves(state), index, distance):
    digest.update(np.asarray(leaf).tobytes())
print(json.dumps({
    "misses": events.count("/jax/compilation_cache/cache_misses"),
    "digest": digest.hexdigest(),
    "warnings": [str(w.message) for w in caught],
}))
"""


def run_probe(folder: Path, *flags):
    env = {**os.environ, "JAXGNG_CACHE_DIR": str(folder)}
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    out = subprocess.run(
        [sys.executable, "-c", CACHE_PROBE, *flags], env=env, capture_output=True, text=True
    )
    assert out.returncode == 0, (out.returncode, out.stderr[-3000:])
    return json.loads(out.stdout.splitlines()[-1])


@pytest.fixture(scope="module")
def first_run(tmp_path_factory):
    """A fresh cache filled by one process, and what that process saw (the folder is for the
    damage test alone)."""
    folder = tmp_path_factory.mktemp("first") / "xla"
    result = run_probe(folder)
    assert result["misses"] > 0 and not result["warnings"]
    return folder, result


def test_damaged_cache_entries_are_replaced_with_one_warning_each_kind(first_run):
    # damaged in place: JAX's keys hold the cache's path, so a copy of it would be all misses
    folder, first = first_run
    entries = sorted(folder.glob("*-cache"))
    stored = sorted((folder / "jaxgng-programs").glob("*.jaxexport"))
    assert entries and stored
    for path in entries:  # a short write: a full disk, a killed process
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    for path in stored:  # one flipped bit
        data = bytearray(path.read_bytes())
        data[len(data) // 2] ^= 0x10
        path.write_bytes(bytes(data))

    damaged = run_probe(folder)
    assert damaged["digest"] == first["digest"]  # the same maps, never a damaged program's
    kinds = [w for w in damaged["warnings"] if "damaged" in w]
    assert len(kinds) == 2 and len(damaged["warnings"]) == 2, damaged["warnings"]
    assert any("compiled program" in w for w in kinds) and any("stored program" in w for w in kinds)
    assert not any("truncated stream" in w or "flatbuffers" in w for w in damaged["warnings"])

    # replaced: the next process reads everything, compiles nothing and says nothing
    repaired = run_probe(folder)
    assert repaired == {"misses": 0, "digest": first["digest"], "warnings": []}


def test_a_read_only_cache_gives_one_short_note(first_run, tmp_path):
    plain = first_run[1]
    folder = tmp_path / "read-only"
    folder.mkdir()
    result = run_probe(folder, "readonly")
    assert result["digest"] == plain["digest"]
    assert len(result["warnings"]) == 1, result["warnings"]
    (note,) = result["warnings"]
    assert "cannot write" in note and "Read-only file system" in note and len(note) < 400
    assert not list(folder.iterdir())


def test_checked_entries_round_trip_and_damage_is_a_miss(tmp_path, monkeypatch):
    from jax._src.lru_cache import LRUCache

    monkeypatch.setattr(cache, "_notes", set())
    checked = cache._CheckedCache(LRUCache(str(tmp_path), max_size=-1))
    value = zlib.compress(b"an executable" * 100)
    checked.put("key", value)
    assert checked.get("key") == value and checked.get("other") is None
    path = tmp_path / "key-cache"
    assert path.read_bytes() == value  # as JAX writes it: any JAX sharing the folder reads it
    assert (tmp_path / "key-cache.sha256").is_file()
    checked.put("key", b"another")  # the first writer of an entry wins, as in JAX's cache
    assert checked.get("key") == value
    path.write_bytes(value[:-3])  # cut short
    with pytest.warns(UserWarning, match="damaged compiled program.*checksum"):
        assert checked.get("key") is None
    assert not path.exists() and not (tmp_path / "key-cache.sha256").exists()
    checked.put("key", value)  # what JAX does after the miss: the entry is written anew
    assert checked.get("key") == value
    # an entry JAX wrote itself (no checksum) is used while it decompresses
    (tmp_path / "old-cache").write_bytes(value)
    assert checked.get("old") == value
    (tmp_path / "old-cache").write_bytes(value[:-5])
    assert checked.get("old") is None and not (tmp_path / "old-cache").exists()


@pytest.mark.parametrize("word", ["off", "OFF", "none", "None", "0", "false", "no", "disabled", ""])
def test_cache_dir_words_that_turn_the_cache_off(monkeypatch, tmp_path, word):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("JAXGNG_CACHE_DIR", word)
    assert cache.default_cache_dir() is None
    assert not list(tmp_path.iterdir())  # no ./none folder
    monkeypatch.setenv("JAXGNG_CACHE_DIR", str(tmp_path / "mine"))
    assert cache.default_cache_dir() == tmp_path / "mine"
