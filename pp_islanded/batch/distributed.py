"""The batch path on a Dask cluster (``run_batch(..., client=Client)``).

The steps are split into consecutive chunks, one task each; the net (one pickled blob) and
each chunk's profiles travel in the task graph. Each worker runs the serial batch path
(:func:`~pp_islanded.batch.steps.run_steps`) on its chunks and returns their results as
plain tuples of arrays, gathered in step order; a lost worker's chunk is recomputed
elsewhere. The decisions and their measurements: ``docs/time-series.md`` ("Dask").
Needs the ``[dask]`` extra (``dask[distributed]``).
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import dataclasses
import functools
import hashlib
import os
import pickle
import threading
import uuid
from collections.abc import Sequence

import numpy as np
import pandas as pd

from pp_islanded.batch.profiles import ProfileTarget
from pp_islanded.batch.solver import OutputSpec, StepSolver
from pp_islanded.batch.steps import ChunkResult, progress_bar, run_steps

#: chunks per worker: more chunks balance the load, one sends each worker one task and
#: one result (1,001-node island, 2 workers, interleaved runs on 2026-12-20: 1.31x-1.66x
#: for one chunk, 1.34x-1.66x for two, 1.19x-1.32x for four; 1.41x against 1.62x for a
#: first and a last chunk of 64 steps around each worker's middle one, whose larger
#: profiles reached the worker after its last chunk's).
CHUNKS_PER_WORKER = 1
#: a chunk that raised (other than a failed step) is run again this often.
RETRIES = 2
#: Dask warns of task graphs above this size; the chunks' profiles are in the graph on
#: purpose (see :func:`run_distributed`).
_GRAPH_WARNING = "100 GiB"


#: per worker process: {solver key: (batch token, StepSolver)} of the last chunk run (one
#: kept; a solver is taken out while a chunk runs on it, so threads never share one).
_WORKER_SOLVERS: dict = {}


def solver_key(blob: bytes, targets, outputs, algorithm: str, options: dict) -> str:
    """What a worker's solver depends on besides the step values: the pickled net's bytes,
    the profiles' tables, columns and rows, the outputs, the algorithm and the options."""
    digest = hashlib.blake2b(blob, digest_size=20)
    layout = [(t.table, t.column, np.asarray(t.rows).tolist()) for t in targets]
    extra = (layout, list(outputs), algorithm, sorted(options.items()))
    digest.update(pickle.dumps(extra, protocol=pickle.HIGHEST_PROTOCOL))
    return digest.hexdigest()


#: glibc's mallopt parameters and its default mmap threshold [bytes].
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD, _MMAP_DEFAULT = -1, -3, 128 * 1024
#: a worker returns its freed memory this long after its last chunk [s]; a chunk that
#: starts within it reuses the heap (17,000 page faults fewer for a 750-step chunk of
#: the 1,001-node island: about 0.06 s).
RELEASE_DELAY_S = 10.0


class _Heap:
    """This process's glibc thresholds: raised while chunks run and for
    :data:`RELEASE_DELAY_S` after the last one, then restored (a timer)."""

    def __init__(self):
        self.lock = threading.Lock()
        self.running = 0
        self.raised = False
        self.timer: threading.Timer | None = None

    def enter(self, libc) -> None:
        with self.lock:
            if self.timer is not None:
                self.timer.cancel()
                self.timer = None
            if not self.raised:
                libc.mallopt(_M_MMAP_THRESHOLD, 1 << 28)
                libc.mallopt(_M_TRIM_THRESHOLD, 1 << 29)
                self.raised = True
            self.running += 1

    def leave(self, libc, trim: int, delay: float) -> None:
        with self.lock:
            self.running -= 1
            if self.running == 0:
                self.timer = threading.Timer(delay, self.release, args=(libc, trim))
                self.timer.daemon = True
                self.timer.start()

    def release(self, libc, trim: int) -> None:
        """Restore the thresholds and return the freed memory, unless a chunk runs."""
        with self.lock:
            if self.running or not self.raised:
                return
            libc.mallopt(_M_MMAP_THRESHOLD, _MMAP_DEFAULT)
            libc.mallopt(_M_TRIM_THRESHOLD, trim)
            libc.malloc_trim(0)
            self.raised = False
            self.timer = None


_HEAP = _Heap()


@functools.cache
def _glibc():
    """This process's glibc (looked up once: ``find_library`` runs ``ldconfig``), or None
    for other C libraries."""
    name = ctypes.util.find_library("c")
    if name:
        with contextlib.suppress(OSError, AttributeError):
            libc = ctypes.CDLL(name)
            libc.mallopt  # noqa: B018 - glibc only
            return libc
    return None


@contextlib.contextmanager
def heap_allocations(delay: float | None = None):
    """A context in which glibc serves large arrays from the heap and keeps freed memory,
    where the process was started with ``MALLOC_TRIM_THRESHOLD_`` (as Dask's nanny does);
    ``delay`` seconds (default :data:`RELEASE_DELAY_S`) after the last such context ends,
    the thresholds that variable set are restored and the freed memory is returned to the
    system. A no-op elsewhere (other allocators, the variable unset)."""
    trim = os.environ.get("MALLOC_TRIM_THRESHOLD_")
    libc = _glibc() if trim is not None and trim.isdigit() else None
    if libc is None:
        yield
        return
    _HEAP.enter(libc)
    try:
        yield
    finally:
        _HEAP.leave(libc, int(trim), RELEASE_DELAY_S if delay is None else delay)


def _run_chunk(
    net, key, inputs, outputs, algorithm, options, raise_on_divergence, warmup, token, after
):
    """One chunk on a worker: the serial batch path on this worker's solver of ``key``.

    A chunk that starts where this worker's last one stopped (``token``: the batch and
    this chunk's first step; ``after``: the batch and the step after its last) goes on
    with the solver there (skipping the warm-up step) where it has a block solver; a
    solver of an earlier batch or other steps with the same key keeps its model and starts
    over cold (:meth:`~pp_islanded.batch.solver.StepSolver.restart`); else a new one is
    built on the worker's own copy of the net (``net``: the net pickled). Returns the
    :class:`~pp_islanded.batch.steps.ChunkResult`'s fields as a tuple."""
    targets, steps = inputs
    last, solver = _WORKER_SOLVERS.pop(key, (None, None))
    _WORKER_SOLVERS.clear()  # another net's solver: its memory goes to this one
    with heap_allocations():
        if solver is not None and last == token and solver.block:
            targets = [t.chunk(warmup, len(t.values)) for t in targets]
            steps, warmup = steps[warmup:], 0
        elif solver is not None:
            solver.restart(targets)
        else:
            solver = StepSolver(pickle.loads(net), targets, outputs, algorithm, options)
        out = run_steps(solver, targets, steps, raise_on_divergence, warmup=warmup)
    _WORKER_SOLVERS[key] = (after, solver)
    # a plain tuple: Dask sends its arrays as flat frames (two 750-step chunks of the
    # 1,001-node island: 0.06 s against 0.16-0.22 s for the dataclass, which it pickles)
    return tuple(getattr(out, f.name) for f in dataclasses.fields(out))


def chunk_bounds(n_steps: int, n_chunks: int) -> list[tuple[int, int]]:
    """``n_chunks`` (at most ``n_steps``) consecutive (start, stop) ranges covering the steps."""
    n_chunks = max(1, min(n_chunks, n_steps))
    edges = np.linspace(0, n_steps, n_chunks + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True) if b > a]


def run_distributed(
    client,
    net,
    targets: Sequence[ProfileTarget],
    outputs: Sequence[OutputSpec],
    steps: pd.Index,
    algorithm: str,
    options: dict,
    raise_on_divergence: bool,
    progress: bool,
    n_chunks: int | None = None,
) -> list:
    """Run the steps in chunks on ``client``'s workers; the chunk results in step order.

    Args:
        client: a ``dask.distributed.Client``.
        net: the net without controllers (pickled once and sent to every worker; only
            read here).
        targets: the validated profiles.
        outputs: the logged result columns.
        steps: the step labels.
        algorithm: ``"newton"`` or ``"nested"``.
        options: further keywords of ``runpp_droop``.
        raise_on_divergence: a failed step raises (from the gather) instead of NaN.
        progress: a tqdm bar over the steps of finished chunks.
        n_chunks: number of chunks (default ``CHUNKS_PER_WORKER`` x workers).

    Returns:
        One :class:`~pp_islanded.batch.steps.ChunkResult` per chunk, in step order.
    """
    import dask
    from dask.distributed import as_completed

    workers = sorted(client.scheduler_info().get("workers", {}))
    if n_chunks is None:
        n_chunks = CHUNKS_PER_WORKER * max(1, len(workers))
    bounds = chunk_bounds(len(steps), n_chunks)
    if not bounds:
        return []
    batch = uuid.uuid4().hex
    # the net (one pickled blob: Dask would serialise each of its tables on its own, 0.29 s
    # against 0.02 s for the 1,001-node island) and each chunk's profiles go in the task
    # graph: each worker receives its own chunk's inputs only, and the scheduler keeps them,
    # so a chunk whose worker is lost is recomputed on another one (measured against
    # scattering every input to every worker: the first chunk starts 0.05 s after the call
    # against 0.08-0.24 s)
    blob = pickle.dumps(net, protocol=pickle.HIGHEST_PROTOCOL)
    key = solver_key(blob, targets, outputs, algorithm, options)
    with dask.config.set({"distributed.admin.large-graph-warning-threshold": _GRAPH_WARNING}):
        futures = {}
        for i, (a, b) in enumerate(bounds):
            start = max(a - 1, 0)
            # consecutive chunks go to one worker, where its solver goes on (any if lost)
            home = workers[i * len(workers) // len(bounds)] if workers else None
            futures[a, b] = client.submit(
                _run_chunk,
                blob,
                key,
                ([t.chunk(start, b) for t in targets], steps[start:b]),
                list(outputs),
                algorithm,
                options,
                raise_on_divergence,
                int(a > 0),
                f"{batch}:{a}",
                f"{batch}:{b}",
                pure=False,
                retries=RETRIES,
                workers=None if home is None else [home],
                allow_other_workers=True,
            )
    span = {f.key: ab for ab, f in futures.items()}
    results: dict = {}
    direct = _direct(client)
    try:
        with progress_bar(len(steps), progress) as bar:
            for fut in as_completed(list(futures.values())):
                a, b = span[fut.key]
                # each chunk's results come back while the others still run (raises the
                # chunk's error, e.g. IslandedNotConverged); the worker then frees them
                results[a] = ChunkResult(*client.gather(fut, direct=direct))
                futures.pop((a, b)).release()
                bar.update(b - a)
        return [results[a] for a in sorted(results)]
    finally:
        for f in futures.values():
            f.cancel()


def _direct(client) -> bool:
    """Whether results come straight from the workers: as the client's
    ``direct_to_workers`` says, by default where it runs a LocalCluster (two 750-step
    results of the 1,001-node island: 0.047 s against 0.084 s through the scheduler)."""
    direct = getattr(client, "direct_to_workers", None)
    if direct is None:
        from dask.distributed import LocalCluster

        direct = isinstance(getattr(client, "cluster", None), LocalCluster)
    return bool(direct)
