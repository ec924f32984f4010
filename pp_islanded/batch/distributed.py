"""The batch path on a Dask cluster (``run_batch(..., client=Client)``).

The steps are split into consecutive chunks (:data:`CHUNKS_PER_WORKER`, consecutive ones
on one worker); the working net travels once to every worker, as the result of one task there
(:func:`_hold`, so a lost copy is recomputed). Each worker builds its
:class:`~pp_islanded.batch.solver.StepSolver` (the model, the block solver) once per
batch and keeps it for its further chunks of that batch (:data:`_WORKER_SOLVERS`); it
runs the serial batch path (:func:`~pp_islanded.batch.core.run_steps`, the block path
where it applies) on its chunks, which are gathered in step order. A worker's first chunk
but the batch's first starts cold one step early (that step only warms it up), so its
steps are solved as in the serial run and equal it to the solver's accuracy. A chunk
whose worker is lost is recomputed on another worker by the scheduler; a chunk that
raises is retried (``retries``). Needs the ``[dask]`` extra (``dask[distributed]``).
"""

from __future__ import annotations

import uuid
from collections.abc import Sequence

import numpy as np
import pandas as pd

from pp_islanded.batch.profiles import ProfileTarget
from pp_islanded.batch.solver import OutputSpec

#: chunks per worker: more chunks balance the load, one (measured: 1.6x against 1.0x with
#: two on the 1,001-node island) sends each worker one task and one result.
CHUNKS_PER_WORKER = 1
#: a chunk that raised (other than a failed step) is run again this often.
RETRIES = 2


#: per worker process: {batch token: StepSolver} of the batch running (one kept; a solver
#: is taken out while a chunk runs on it, so threads of one worker never share one).
_WORKER_SOLVERS: dict = {}


def _hold(net):
    """The task whose result is the working net on the cluster (recomputable)."""
    return net


def _run_chunk(
    net, targets, outputs, steps, algorithm, options, raise_on_divergence, warmup, token
):
    """One chunk on a worker: the serial batch path, on this worker's solver of the batch
    where it has one with a block solver (then the warm-up step is skipped), else on a new
    one built on a copy of the net."""
    import copy

    from pp_islanded.batch.core import run_steps
    from pp_islanded.batch.solver import StepSolver

    solver = _WORKER_SOLVERS.pop(token, None)
    if solver is not None and solver.block:
        targets = [t.chunk(warmup, len(t.values)) for t in targets]
        steps, warmup = steps[warmup:], 0
    else:
        solver = StepSolver(copy.deepcopy(net), targets, outputs, algorithm, options)
    out = run_steps(solver, targets, steps, raise_on_divergence, warmup=warmup)
    _WORKER_SOLVERS.clear()
    _WORKER_SOLVERS[token] = solver
    return out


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
        net: the working copy of the net (sent once to every worker).
        targets: the validated profiles.
        outputs: the logged result columns.
        steps: the step labels.
        algorithm: ``"newton"`` or ``"nested"``.
        options: further keywords of ``runpp_droop``.
        raise_on_divergence: a failed step raises (from the gather) instead of NaN.
        progress: a tqdm bar over the steps of finished chunks.
        n_chunks: number of chunks (default ``CHUNKS_PER_WORKER`` x workers).

    Returns:
        One :class:`~pp_islanded.batch.core.ChunkResult` per chunk, in step order.
    """
    from dask.distributed import as_completed

    from pp_islanded.batch.core import _progress_bar

    workers = sorted(client.scheduler_info().get("workers", {}))
    if n_chunks is None:
        n_chunks = CHUNKS_PER_WORKER * max(1, len(workers))
    bounds = chunk_bounds(len(steps), n_chunks)
    if not bounds:
        return []
    token = uuid.uuid4().hex
    # one copy of the net per worker (a task each: recomputed where its worker is lost);
    # consecutive chunks go to one worker, where its solver goes on (any worker if lost)
    home = [
        workers[i * len(workers) // len(bounds)] if workers else None for i in range(len(bounds))
    ]
    held = {
        w: client.submit(
            _hold,
            net,
            pure=False,
            retries=RETRIES,
            workers=None if w is None else [w],
            allow_other_workers=True,
        )
        for w in dict.fromkeys(home)
    }
    futures = [
        client.submit(
            _run_chunk,
            held[home[i]],
            [t.chunk(max(a - 1, 0), b) for t in targets],
            list(outputs),
            steps[max(a - 1, 0) : b],
            algorithm,
            options,
            raise_on_divergence,
            int(a > 0),
            token,
            pure=False,
            retries=RETRIES,
            workers=None if home[i] is None else [home[i]],
            allow_other_workers=True,
        )
        for i, (a, b) in enumerate(bounds)
    ]
    sizes = {f.key: b - a for f, (a, b) in zip(futures, bounds, strict=True)}
    try:
        with _progress_bar(len(steps), progress) as bar:
            for fut in as_completed(futures):
                if fut.status == "error":
                    fut.result()  # raises the chunk's error (e.g. IslandedNotConverged)
                bar.update(sizes[fut.key])
        return client.gather(futures)
    finally:
        for f in [*futures, *held.values()]:
            f.cancel()
