"""run_batch on a Dask LocalCluster: equal to the serial run, robust to a lost worker."""

from __future__ import annotations

import ast
import copy
import os
import signal
import subprocess
import sys
import threading
import time
import warnings

import numpy as np
import pytest

import pp_islanded as ppi
from pp_islanded.batch import DEFAULT_OUTPUT
from pp_islanded.batch.distributed import chunk_bounds

distributed = pytest.importorskip("dask.distributed")
import dask  # noqa: E402

STEPS = 12
#: numba off: every worker would JIT-compile pandapower's kernels first (~20 s)


@pytest.fixture(scope="module")
def client():
    cluster = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    )
    with distributed.Client(cluster) as c:
        yield c
    cluster.close()


@pytest.fixture
def profiles(cigre):
    from test_batch import make_profiles

    return make_profiles(cigre, STEPS, seed=3)


def assert_equal(got: dict, want: dict, atol: float = 1e-10) -> None:
    assert list(got) == list(want)
    np.testing.assert_array_equal(got["converged"].values, want["converged"].values)
    for key in DEFAULT_OUTPUT:
        assert got[key].index.equals(want[key].index)
        assert got[key].columns.equals(want[key].columns)
        tol = atol * 100 if key == "res_line.loading_percent" else atol
        np.testing.assert_allclose(got[key].values, want[key].values, atol=tol, err_msg=key)


def test_chunk_bounds_cover_the_steps_in_order():
    assert chunk_bounds(10, 4) == [(0, 2), (2, 5), (5, 8), (8, 10)]
    assert chunk_bounds(3, 8) == [(0, 1), (1, 2), (2, 3)]
    assert chunk_bounds(0, 4) == []


def test_a_worker_goes_on_only_from_the_step_its_last_chunk_stopped(cigre, profiles, monkeypatch):
    import pickle

    from pp_islanded.batch import distributed as dist
    from pp_islanded.batch.profiles import validate_profiles
    from pp_islanded.batch.solver import StepSolver, parse_output, without_controllers
    from pp_islanded.batch.steps import ChunkResult

    serial = ppi.run_batch(cigre, profiles, progress=False, numba=False)
    steps, targets = validate_profiles(cigre, profiles, None)
    outputs, options = parse_output(None), {"numba": False}
    blob = pickle.dumps(without_controllers(cigre))
    key = dist.solver_key(blob, targets, outputs, "newton", options)
    restarts = []
    restart = StepSolver.restart
    monkeypatch.setattr(StepSolver, "restart", lambda s, t: restarts.append(1) or restart(s, t))
    monkeypatch.setattr(dist, "_WORKER_SOLVERS", {})

    def chunk(a, b):  # as run_distributed sends it, on this process as one worker
        start = max(a - 1, 0)
        inputs = ([t.chunk(start, b) for t in targets], steps[start:b])
        args = (blob, key, inputs, outputs, "newton", options, False, int(a > 0))
        out = ChunkResult(*dist._run_chunk(*args, f"batch:{a}", f"batch:{b}"))
        for k, spec in enumerate(outputs):
            want = serial[spec.key].iloc[a:b]
            assert out.columns[k].equals(want.columns)
            np.testing.assert_allclose(out.values[k], want.values, atol=1e-8, err_msg=spec.key)
        return len(restarts)

    assert chunk(0, 4) == 0  # a new solver
    assert chunk(8, 12) == 1  # not where the last one stopped (step 4): started over
    assert chunk(4, 8) == 2  # nor here (step 12)
    assert chunk(8, 12) == 2  # where it stopped: goes on


def test_results_come_straight_from_a_local_cluster(client):
    from types import SimpleNamespace

    from pp_islanded.batch.distributed import _direct

    assert _direct(client)  # the fixture's LocalCluster
    assert not _direct(SimpleNamespace(direct_to_workers=None, cluster=None))  # an address
    assert not _direct(SimpleNamespace(direct_to_workers=False, cluster=client.cluster))
    assert _direct(SimpleNamespace(direct_to_workers=True, cluster=None))


HEAP_PROBE = """
import resource, time
import numpy as np
from pp_islanded.batch.distributed import heap_allocations

def faults():  # page faults of 32 MB allocated, written and freed
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    a = np.ones(4_000_000)
    del a
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before

faults()
out = [faults()]
with heap_allocations(delay=0.5):
    faults()
    out.append(faults())
time.sleep(0.1)
out.append(faults())
time.sleep(1.0)
out.append(faults())
print(out)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc")
def test_heap_allocations_keep_the_heap_until_the_delay_ends():
    """Under Dask's nanny setting every large array is a fresh mmap (page faults for all of
    its pages: 7,800 for 32 MB, fewer with transparent huge pages); in the context and for
    its delay after it the heap is reused."""
    env = {**os.environ, "MALLOC_TRIM_THRESHOLD_": "65536"}
    run = subprocess.run(
        [sys.executable, "-c", HEAP_PROBE], env=env, capture_output=True, text=True, check=True
    )
    nanny, inside, after, released = ast.literal_eval(run.stdout.strip())
    assert min(nanny, released) > 10 * max(inside, after, 1)


@pytest.mark.slow  # a LocalCluster
def test_dask_equals_serial(cigre, profiles, client):
    serial = ppi.run_batch(cigre, profiles, progress=False, numba=False)
    assert serial["converged"].all()
    # the profiles travel in the task graph on purpose: no warning about its size
    with dask.config.set({"distributed.admin.large-graph-warning-threshold": "1kB"}):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            parallel = ppi.run_batch(cigre, profiles, progress=False, client=client, numba=False)
    assert_equal(parallel, serial)
    # each worker builds its solver once, then its chunks go through the block path
    assert serial["converged"].attrs["paths"] == {"block": STEPS - 1, "single": 1}
    paths = parallel["converged"].attrs["paths"]
    assert sum(paths.values()) == STEPS and paths["block"] >= STEPS - 2


@pytest.mark.slow  # a LocalCluster
def test_dask_failed_steps_as_serial(cigre, profiles, client):
    from test_batch import faulty

    bad = 100 + STEPS // 2
    faulty_profiles = faulty(cigre, profiles, bad)
    with pytest.warns(UserWarning, match=f"1 of {STEPS} time steps.*: {bad}\\. "):
        serial = ppi.run_batch(cigre, faulty_profiles, progress=False)
    with pytest.warns(UserWarning, match=f"1 of {STEPS} time steps.*: {bad}\\. "):
        parallel = ppi.run_batch(cigre, faulty_profiles, progress=False, client=client)
    assert not parallel["converged"].loc[bad]
    assert_equal(parallel, serial)
    with pytest.raises(ppi.IslandedNotConverged, match=f"time step {bad}"):
        ppi.run_batch(
            cigre, faulty_profiles, progress=False, client=client, raise_on_divergence=True
        )


def _worker_solvers():
    from pp_islanded.batch.distributed import _WORKER_SOLVERS

    return {key: id(solver) for key, (_, solver) in _WORKER_SOLVERS.items()}


@pytest.mark.slow  # a LocalCluster
def test_workers_keep_their_model_for_the_next_batch_of_the_same_net(cigre, profiles, client):
    from test_batch import make_profiles

    first = ppi.run_batch(cigre, profiles, progress=False, client=client, numba=False)
    kept = client.run(_worker_solvers)
    # another batch of the same net: each worker goes on with its solver (the model kept,
    # started cold), equal to a serial run
    other = make_profiles(cigre, STEPS, seed=5)
    again = ppi.run_batch(cigre, other, progress=False, client=client, numba=False)
    assert client.run(_worker_solvers) == kept
    assert_equal(again, ppi.run_batch(cigre, other, progress=False, numba=False))
    # any other change of the net: a new solver and the answer of the changed net
    changed = copy.deepcopy(cigre)
    changed.line.loc[changed.line.index[3], "length_km"] *= 2.0
    moved = ppi.run_batch(changed, profiles, progress=False, client=client, numba=False)
    now = client.run(_worker_solvers)
    assert all(set(now[w]).isdisjoint(kept[w]) for w in now)
    assert_equal(moved, ppi.run_batch(changed, profiles, progress=False, numba=False))
    assert np.abs(moved["res_bus.vm_pu"].values - first["res_bus.vm_pu"].values).max() > 1e-6


@pytest.mark.slow
def test_a_lost_worker_is_recomputed(cigre, profiles, client):
    from test_batch import make_profiles

    long = make_profiles(cigre, 2000, seed=4)  # the block path: ~0.1 s a chunk
    serial = ppi.run_batch(cigre, long, progress=False, numba=False)
    pids = client.run(os.getpid)
    killed = {}

    def kill_a_busy_worker():
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            busy = [a for a, keys in client.processing().items() if keys and a in pids]
            if busy:
                time.sleep(0.02)  # mid-chunk
                os.kill(pids[busy[0]], signal.SIGKILL)
                killed["at"] = time.monotonic()
                return
            time.sleep(0.02)

    killer = threading.Thread(target=kill_a_busy_worker)
    killer.start()
    parallel = ppi.run_batch(cigre, long, progress=False, client=client, numba=False)
    done = time.monotonic()
    killer.join()
    assert "at" in killed and killed["at"] < done, "no worker was lost during the run"
    assert_equal(parallel, serial)
    client.wait_for_workers(2, timeout=60)  # the nanny restarted the lost one
