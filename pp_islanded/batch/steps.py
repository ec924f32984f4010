"""The step loop of ``run_batch``: steps of one chunk in order, through the block path where
the model allows it and one by one through the step solver otherwise.

Used by the serial run (:mod:`pp_islanded.batch.core`) and by each Dask worker
(:mod:`pp_islanded.batch.distributed`) on its chunk; :class:`ChunkResult` is what a chunk
returns.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from pp_islanded.batch.block import BlockSolver
from pp_islanded.batch.profiles import ProfileTarget, step_label
from pp_islanded.batch.solver import StepSolver
from pp_islanded.exceptions import IslandedNotConverged


@dataclass
class ChunkResult:
    """The results of consecutive steps: ``values[k]`` (steps x columns[k]) per output."""

    values: list[np.ndarray | None]
    columns: list[pd.Index | None]
    converged: np.ndarray
    errors: dict[int, str]
    paths: dict[str, int] = field(default_factory=dict)
    slow: str | None = None  # why its steps went one by one (None: the block path ran)


def run_steps(
    solver: StepSolver,
    targets: Sequence[ProfileTarget],
    steps: pd.Index,
    raise_on_divergence: bool = False,
    advance: Callable[[int], None] | None = None,
    warmup: int = 0,
    block: bool = True,
) -> ChunkResult:
    """Solve ``steps`` (positions 0..n-1 of every target's values) in step order.

    The first step goes through ``solver`` (:class:`StepSolver`); from then on, where the
    model allows it, chunks of steps go through the block path
    (:class:`~pp_islanded.batch.block.BlockSolver`), and the steps it leaves unsolved go
    through ``solver`` one at a time.

    Args:
        solver: the step solver (owns the working net).
        targets: the profiles, ``values`` aligned with ``steps``.
        steps: the step labels (for messages).
        raise_on_divergence: raise at the first failed step instead of going on.
        advance: called with the number of steps done (progress bar; per step or chunk).
        warmup: the first ``warmup`` steps only warm the solver up (a Dask chunk starts at
            the step before its first, as the serial run would reach it): solved, not
            returned.
        block: allow the block path (False: every step through ``solver``); the block
            solver is kept as ``solver.block`` (a later call on the same solver reuses it).

    Returns:
        A :class:`ChunkResult`; rows of failed steps (and all rows before the first
        converged step allocated them) are NaN.
    """
    loop = _Loop(solver, targets, steps, warmup, raise_on_divergence)
    for i in range(warmup):
        loop.solve(i - warmup, keep=False)
    n = loop.n
    i = 0
    while i < n:
        if block and solver.block is None and loop.last is not None and solver._fast:
            solver.block = BlockSolver.create(solver, *loop.last) or False
        blk = solver.block if block else False
        if not blk:
            loop.solve(i)
            done = 1
        else:
            j = min(n, i + blk.chunk)
            got, ok = blk.solve_chunk([t.values[warmup + i : warmup + j] for t in targets])
            rows = np.flatnonzero(ok)
            loop.store(i + rows, [g[rows] for g in got], "block")
            for m in np.flatnonzero(~ok):  # the per-step path, unchanged
                loop.solve(i + int(m))
            done = j - i
        i += done
        if advance is not None:
            advance(done)
    result = loop.result()
    if result.paths["single"] > 1 and not (block and solver.block):
        result.slow = solver.block_reason if block else "block=False"
    return result


class _Loop:
    """The results of :func:`run_steps` and the per-step solve of one step."""

    def __init__(self, solver, targets, steps, warmup: int, raise_on_divergence: bool):
        self.solver, self.targets, self.steps = solver, targets, steps
        self.warmup, self.raise_on_divergence = warmup, raise_on_divergence
        self.n = len(steps) - warmup
        self.values: list[np.ndarray | None] = [None] * len(solver.outputs)
        self.converged = np.zeros(self.n, dtype=bool)
        self.errors: dict[int, str] = {}
        self.paths = {"block": 0, "single": 0}
        self.last = None  # (values, columns) of the last step solved through ``solver``

    def store(self, rows, res: Sequence[np.ndarray], path: str) -> None:
        """Write the columns ``res`` of the steps ``rows`` (positions)."""
        for k, arr in enumerate(res):
            if self.values[k] is None:
                self.values[k] = np.full((self.n, arr.shape[-1]), np.nan)
            self.values[k][rows] = arr
        self.converged[rows] = True
        self.paths[path] += int(np.size(rows))

    def solve(self, i: int, keep: bool = True) -> None:
        """Solve step ``i`` (position among the returned steps; negative: a warm-up step,
        ``keep=False``) through the step solver."""
        vals = [t.values[self.warmup + i] for t in self.targets]
        try:
            res = self.solver.solve(vals)
        except IslandedNotConverged as err:
            self.solver.reset()
            self.last = None
            if not keep:
                return
            if self.raise_on_divergence:
                label = step_label(self.steps[self.warmup + i])
                err.args = (f"run_batch, time step {label!r}: {err.args[0]}", *err.args[1:])
                err.time_step = label
                raise
            self.errors[i] = str(err)  # position within the returned steps
            self.paths["single"] += 1  # a failed step counts under the path it failed on
            return
        self.last = (vals, res)
        if keep:
            self.store(i, res, "single")

    def result(self) -> ChunkResult:
        solver = self.solver
        columns = [None] * len(solver.outputs)
        if solver.columns is not None:
            columns = [solver.columns[s.key] for s in solver.outputs]
        return ChunkResult(self.values, columns, self.converged, self.errors, self.paths)


def progress_bar(total: int, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, disable=not enabled, unit="step", desc="run_batch", leave=True)
