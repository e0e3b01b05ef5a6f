"""jaxgng._compile.programs: stored programs give the plain jit's maps, are prepared once,
compile at most two at a time, survive damage (a flipped bit, a program for other shapes), fall back
to jit, and let a second process compile nothing."""

import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgng
from jaxgng._compile import cache, programs


@pytest.fixture
def store(tmp_path, monkeypatch):
    """Programs stored in ``tmp_path``, and the once-per-process notes not yet given."""
    monkeypatch.setattr(programs, "program_dir", lambda: tmp_path)
    monkeypatch.setattr(cache, "_notes", set(), raising=False)
    return tmp_path


def test_the_source_digest_covers_every_module_of_the_package():
    """A program stored by one version of jaxgng is never read by another: the key hashes the
    modules of every layer (it once hashed only ``jaxgng/_compile``, so a changed fitting module
    read the old code's programs)."""
    from pathlib import Path

    package = Path(jaxgng.__file__).resolve().parent
    files = {path.relative_to(package).as_posix() for path in programs.source_files()}
    assert files == {path.relative_to(package).as_posix() for path in package.rglob("*.py")}
    assert {"gng/fitting.py", "gng/learning.py", "_compile/programs.py"} <= files


SCALE = np.float32(2.75)  # 0x40300000; one flipped bit (0x30 -> 0x70) makes it 3.75


def scaled(x, power: int):
    return x**power * SCALE


def test_a_flipped_bit_in_a_stored_program_is_caught_and_it_is_exported_again(store):
    x = jnp.arange(5, dtype=jnp.float32)
    expected = np.asarray(x * SCALE)
    programs.StoredProgram(scaled, "test_flip", static_argnames=("power",))(x, power=1)
    (path,) = store.glob("test_flip-*.jaxexport")
    data = bytearray(path.read_bytes())
    at = data.find(SCALE.tobytes())
    assert at > 0
    data[at + 2] ^= 0x40  # 2.75 -> 3.75: the program still deserialises, and computes x * 3.75
    path.write_bytes(bytes(data))

    later = programs.StoredProgram(scaled, "test_flip", static_argnames=("power",))  # a new process
    with pytest.warns(UserWarning, match="damaged stored program.*checksum"):
        got = later(x, power=1)
    np.testing.assert_array_equal(got, expected)
    assert SCALE.tobytes() in path.read_bytes()  # replaced, with the right program
    # the next process reads the replaced file, silently
    again = programs.StoredProgram(scaled, "test_flip", static_argnames=("power",))
    np.testing.assert_array_equal(again(x, power=1), expected)


def test_a_stored_program_that_does_not_compile_is_replaced_and_the_cause_named(store):
    """A program that deserialises but does not compile for its inputs (here one stored for
    other shapes) is exported again and rewritten; the warning names that cause, not a
    missing package."""
    first = programs.StoredProgram(scaled, "test_swap", static_argnames=("power",))
    short, long = jnp.arange(5, dtype=jnp.float32), jnp.arange(7, dtype=jnp.float32)
    first(short, power=2)
    (short_file,) = store.glob("test_swap-*.jaxexport")
    first(long, power=2)
    (long_file,) = set(store.glob("test_swap-*.jaxexport")) - {short_file}
    long_file.write_bytes(short_file.read_bytes())  # whole, checksum and all, but for [5]

    later = programs.StoredProgram(scaled, "test_swap", static_argnames=("power",))
    with pytest.warns(UserWarning) as caught:
        got = later(long, power=2)
    messages = " ".join(str(w.message) for w in caught)
    assert "does not compile" in messages and "flatbuffers" not in messages
    np.testing.assert_array_equal(got, np.asarray(long**2 * SCALE))
    assert long_file.read_bytes() != short_file.read_bytes()
    assert not later._failed  # the stored path goes on working


CACHE_PROBE = """
import hashlib, jax, jaxgng, numpy as np
events = []
jax.monitoring.register_event_listener(lambda e, **k: events.append(e))
rng = np.random.default_rng(0)
cloud = rng.uniform(size=(1500, 3)).astype(np.float32)
state = jaxgng.fit(cloud, seed=0, config=jaxgng.GNGConfig(max_nodes=48, n_starts=4, n_phases=2))
digest = hashlib.sha256(b"".join(np.asarray(leaf).tobytes() for leaf in jax.tree.leaves(state)))
print(jaxgng.compilation_cache_dir, events.count("/jax/compilation_cache/cache_hits"),
      events.count("/jax/compilation_cache/cache_misses"), digest.hexdigest())
"""


def test_a_second_process_compiles_nothing(tmp_path):
    env = {**__import__("os").environ, "JAXGNG_CACHE_DIR": str(tmp_path / "xla")}
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    stored = tmp_path / "xla" / "jaxgng-programs"

    def run():
        out = subprocess.run(
            [sys.executable, "-c", CACHE_PROBE], env=env, capture_output=True, text=True
        )
        assert out.returncode == 0, out.stderr[-3000:]
        folder, hits, misses, digest = out.stdout.split()[-4:]
        return folder, int(hits), int(misses), digest

    folder, hits, misses, digest = run()
    assert folder == str(tmp_path / "xla") and misses > 0 and hits == 0
    programs = sorted(stored.glob("*.jaxexport"))
    names = {p.name.split("-")[0] for p in programs}
    assert names == {"codes", "arrange", "initialise", "shuffle", "phase"}
    before = {p: p.stat().st_mtime_ns for p in programs}
    folder, hits, misses, again = run()
    # The second process reads the stored programs (none written again) and compiles nothing.
    assert misses == 0 and hits > 0 and again == digest
    assert {p: p.stat().st_mtime_ns for p in stored.glob("*.jaxexport")} == before
    env["JAXGNG_CACHE_DIR"] = "off"
    folder, hits, misses, plain = run()
    assert folder == "None" and plain == digest  # the plain jit gives the same map


@pytest.fixture
def program_store(tmp_path, monkeypatch):
    """Programs stored in ``tmp_path``, none loaded in memory; ``use(folder or None)`` moves
    the store (None: plain jit) and forgets what was loaded."""
    from jaxgng._compile import programs
    from jaxgng.analysis import assign as assignment
    from jaxgng.gng import fitting

    stored = [
        value
        for module in (fitting, assignment)
        for value in vars(module).values()
        if isinstance(value, programs.StoredProgram)
    ]

    def forget():
        for program in stored:
            program._loaded.clear()
            program._failed = False

    def use(folder):
        monkeypatch.setattr(programs, "program_dir", lambda: folder)
        forget()

    use(tmp_path)
    yield use
    forget()


def test_stored_programs_give_the_plain_jit_maps_and_survive_damage(program_store, tmp_path):
    config = jaxgng.GNGConfig(max_nodes=48, n_starts=4, n_phases=2)
    cloud = np.random.default_rng(3).uniform(size=(1500, 3)).astype(np.float32)
    program_store(None)
    reference = jaxgng.fit(cloud, seed=1, config=config)  # plain jit
    nodes = jaxgng.export_graph(reference)[0]
    assigned = jaxgng.assign(cloud, nodes)
    program_store(tmp_path)
    stored = jaxgng.fit(cloud, seed=1, config=config)
    jax.tree.map(np.testing.assert_array_equal, jaxgng.assign(cloud, nodes), assigned)
    files = sorted(tmp_path.glob("*.jaxexport"))
    names = sorted(path.name.split("-")[0] for path in files)
    # the start (codes, arrange, initialise), shuffle, one phase program for all phases, and
    # assign's search of >= 1 tier: each prepared once, the prefetched ones under the same key;
    # the draws are made with numpy (fitting._randoms_on_host), no program
    assert "search_groups" in names and "randoms" not in names
    for name in ("codes", "arrange", "initialise", "shuffle", "phase"):
        assert names.count(name) == 1, names
    jax.tree.map(np.testing.assert_array_equal, stored, reference)
    for path in files:  # a damaged file is exported again, never trusted
        path.write_bytes(b"not a program")
    program_store(tmp_path)
    jax.tree.map(np.testing.assert_array_equal, jaxgng.fit(cloud, seed=1, config=config), reference)
    jax.tree.map(np.testing.assert_array_equal, jaxgng.assign(cloud, nodes), assigned)
    assert all(path.stat().st_size > 1000 for path in files)
    assert not list(tmp_path.glob(".*.tmp"))


def test_prefetched_programs_are_prepared_once_and_give_the_jit_result(tmp_path, monkeypatch):
    from concurrent.futures import Future

    from jaxgng._compile import programs

    def scaled(x, offset, power: int):
        return (x**power).sum() + offset

    program = programs.StoredProgram(scaled, "test_scaled", static_argnames=("power",))
    prepared = []
    real_prepare = programs.StoredProgram._prepare

    def counted(self, memo, dynamic, statics, folder):
        prepared.append(statics["power"])
        return real_prepare(self, memo, dynamic, statics, folder)

    monkeypatch.setattr(programs.StoredProgram, "_prepare", counted)
    monkeypatch.setattr(programs, "program_dir", lambda: None)
    x = jnp.arange(6, dtype=jnp.float32)
    program.prefetch(x, 1.0, power=2)  # programs not stored: nothing to prepare
    assert not program._loaded and not prepared
    expected = {power: program.jitted(x, 1.0, power=power) for power in (2, 3)}

    monkeypatch.setattr(programs, "program_dir", lambda: tmp_path)
    for power in (2, 3, 2):
        program.prefetch(x, 1.0, power=power)
    assert len(program._loaded) == 2  # the repeated prefetch is not submitted again
    for pending in list(program._loaded.values()):
        if isinstance(pending, Future):
            pending.result()  # they run on other threads
    assert sorted(prepared) == [2, 3]
    for power in (2, 3):
        assert program(x, 1.0, power=power) == expected[power]
        assert program(x + 1, 2.0, power=power) == program.jitted(x + 1, 2.0, power=power)
    assert sorted(prepared) == [2, 3]  # the calls used the prefetched programs
    assert not any(isinstance(v, Future) for v in program._loaded.values())
    assert len(list(tmp_path.glob("test_scaled-*.jaxexport"))) == 2


def test_new_programs_compile_two_at_a_time_stored_ones_load_side_by_side(tmp_path, monkeypatch):
    import threading
    import time
    from concurrent.futures import ThreadPoolExecutor

    from jaxgng._compile import programs

    def scaled(x, offset, power: int):
        return (x**power).sum() + offset

    monkeypatch.setattr(programs, "program_dir", lambda: tmp_path)
    pool = ThreadPoolExecutor(max_workers=4)  # more threads than the bound, as on 4+ cores
    monkeypatch.setattr(programs, "_pool", lambda: pool)
    running, most = [0], [0]
    guard = threading.Lock()
    real_compile = programs.StoredProgram._compile

    def watched(loaded, args):
        with guard:
            running[0] += 1
            most[0] = max(most[0], running[0])
        time.sleep(0.3)  # long enough for the pool's other threads to start their own
        try:
            return real_compile(loaded, args)
        finally:
            with guard:
                running[0] -= 1

    monkeypatch.setattr(programs.StoredProgram, "_compile", staticmethod(watched))
    x = jnp.arange(6, dtype=jnp.float32)
    powers = (2, 3, 4, 5)
    first = programs.StoredProgram(scaled, "test_serial", static_argnames=("power",))
    for power in powers:
        first.prefetch(x, 1.0, power=power)
    results = [first(x, 1.0, power=power) for power in powers]
    assert programs.COMPILE_AT_ONCE == 2
    assert most[0] == 2  # nothing was stored: compiled two at a time, never four
    assert len(list(tmp_path.glob("test_serial-*.jaxexport"))) == len(powers)

    most[0] = 0
    later = programs.StoredProgram(
        scaled, "test_serial", static_argnames=("power",)
    )  # a new process
    for power in powers:
        later.prefetch(x, 1.0, power=power)
    assert [later(x, 1.0, power=power) for power in powers] == results
    assert most[0] == len(powers)  # stored ones are read side by side, all four at once
    pool.shutdown()


def test_a_program_that_cannot_be_stored_falls_back_to_jit(program_store, monkeypatch):
    from jax import export

    def refuse(*args, **kwargs):
        raise ImportError("Please install 'flatbuffers'")

    monkeypatch.setattr(export, "export", refuse)
    config = jaxgng.GNGConfig(max_nodes=48, n_starts=4, n_phases=2)
    cloud = np.random.default_rng(3).uniform(size=(1500, 3)).astype(np.float32)
    with pytest.warns(UserWarning, match="flatbuffers"):
        state = jaxgng.fit(cloud, seed=1, config=config)
    assert int(state.n_active()) > 2
