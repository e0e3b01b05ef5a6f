"""jaxgng.gng.distributed: the cameras of each process, the arguments, and two processes on
loopback (jax.distributed), each fitting half of a batch: one process's maps."""

import os
import socket
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import jaxgng
from jaxgng.gng.distributed import initialize_distributed, process_cameras
from tests.helpers import TINY, sheet

SEEDS = [21, 22, 23, 24]

WORKER = textwrap.dedent(
    """
    import sys

    import numpy as np

    from jaxgng.gng.distributed import (
        fit_batch_distributed,
        initialize_distributed,
        process_cameras,
    )

    port, rank, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
    index, count = initialize_distributed(f"127.0.0.1:{port}", 2, rank, timeout_s=120)
    assert (index, count) == (rank, 2)

    import jaxgng

    data = np.load(sys.argv[4])
    tiny = jaxgng.GNGConfig(
        max_nodes=48, n_starts=4, n_phases=2, learnings_per_phase=1, max_epochs=4, chunk_size=128
    )
    state, info = fit_batch_distributed(
        data["points"], data["valid"], seeds=data["seeds"].tolist(), config=tiny, return_info=True
    )
    np.savez(
        out,
        weights=np.asarray(state.weights),
        edges=np.asarray(state.edges),
        active=np.asarray(state.active),
        nodes=info.nodes,
        mine=np.array(list(process_cameras(4))),
    )
    """
)


def free_port():
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def test_two_processes_fit_halves_of_a_batch_like_one_process(tmp_path):
    clouds = [sheet(30 + c, 1000 + 70 * c) for c in range(4)]
    points, valid = jaxgng.pad_clouds(clouds)
    batch = tmp_path / "batch.npz"
    np.savez(batch, points=points, valid=valid, seeds=np.array(SEEDS))
    (tmp_path / "worker.py").write_text(WORKER)
    port = free_port()
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env.pop("XLA_FLAGS", None)  # one device per process
    workers = [
        subprocess.Popen(
            [sys.executable, "worker.py", str(port), str(rank), f"out{rank}.npz", str(batch)],
            cwd=tmp_path,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for rank in range(2)
    ]
    # The single-process reference is computed while the workers run.
    alone, info = jaxgng.fit_batch(points, valid, seeds=SEEDS, config=TINY, return_info=True)
    logs = []
    try:
        for worker in workers:
            logs.append(worker.communicate(timeout=300)[0])
    finally:
        for worker in workers:
            if worker.poll() is None:
                worker.kill()
    for rank, worker in enumerate(workers):
        assert worker.returncode == 0, f"process {rank} failed:\n{logs[rank][-4000:]}"
    for rank in range(2):
        got = np.load(tmp_path / f"out{rank}.npz")
        np.testing.assert_array_equal(got["mine"], [2 * rank, 2 * rank + 1])  # its own half
        # ... and every process ends with the whole batch, equal to one process's maps.
        np.testing.assert_array_equal(got["weights"], np.asarray(alone.weights))
        np.testing.assert_array_equal(got["edges"], np.asarray(alone.edges))
        np.testing.assert_array_equal(got["active"], np.asarray(alone.active))
        np.testing.assert_array_equal(got["nodes"], info.nodes)
    assert (info.nodes > 3 * TINY.n_starts).all()


@pytest.mark.parametrize("n_cameras", [1, 2, 5, 8, 9])
@pytest.mark.parametrize("n_processes", [1, 2, 3, 4])
def test_process_blocks_cover_every_camera_once(n_cameras, n_processes):
    blocks = [list(process_cameras(n_cameras, p, n_processes)) for p in range(n_processes)]
    assert sum(blocks, []) == list(range(n_cameras))
    assert max(len(b) for b in blocks) == -(-n_cameras // n_processes)


def test_initialize_distributed_rejects_partial_arguments():
    with pytest.raises(ValueError, match="together"):
        initialize_distributed("127.0.0.1:1234")
    with pytest.raises(ValueError, match="process_id"):
        initialize_distributed("127.0.0.1:1234", 2, 2)
