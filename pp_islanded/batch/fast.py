"""The batch fast path: one model, per step only the injections and set-points replaced.

:class:`FastPath` takes over from the first cold step of a :class:`StepSolver`: each step
is the engine's warm step on its cached model
(:meth:`~pp_islanded.engine.Engine.solve_step`: no validation, conversion or build, the
profiles were validated up front), and the logged columns come from the recycle path's
writer (:mod:`pp_islanded.results.writer`, the tables ``runpp_droop`` writes, computed from
the solution) without writing any ``res_*`` table. It is only used where that writer
covers the net and its columns equal what ``runpp_droop`` wrote for the first step;
otherwise the solver keeps running the engine's pipeline.
"""

from __future__ import annotations

import numpy as np

from pp_islanded.engine import Engine
from pp_islanded.results.solved import solved_ppc
from pp_islanded.results.steps import steps_of_solved
from pp_islanded.solution import Solution


class FastPath:
    """Per-step solves on the model cached on ``net`` (see the module docstring).

    Args:
        engine: the working copy's engine, which just solved it cold.
        net: the solver's working copy.
        specs: the logged columns (:class:`~pp_islanded.batch.solver.OutputSpec`).
        columns: their element index per key.
        options: the keywords of ``runpp_droop`` (tolerance, max_iteration, numba, ...).
    """

    def __init__(self, engine: Engine, net, specs, columns: dict, options: dict):
        self.engine = engine
        self.net = net
        self.specs = list(specs)
        entry = engine.entry
        if entry is None:
            raise ValueError("no cached model")
        if not entry.writer:
            raise ValueError("no result writer covers the net")
        self.writer = entry.writer
        self.options = options
        self.columns = columns
        # each logged column's rows in its table as the writer returns it (-1: missing)
        self.rows = {}
        for spec in self.specs:
            index, names = self.writer.tables.get(spec.table, (None, ()))
            if spec.column in names:
                self.rows[spec.key] = index.get_indexer(columns[spec.key])
            elif len(columns[spec.key]):  # (an empty table logs nothing)
                raise ValueError(f"the result writer has no {spec.key}")
        self.want: dict[str, set[str]] = {}  # the logged columns per result table
        for spec in self.specs:
            self.want.setdefault(spec.table, set()).add(spec.column)

    def solve(self) -> list[np.ndarray] | None:
        """Solve the step written into the net; None where the warm solve failed (the
        caller then solves it through the engine's pipeline)."""
        got = self.engine.solve_step(self.net, self.options)
        return None if got is None else self.extract(*got)

    def extract(self, model, sol: Solution) -> list[np.ndarray]:
        """The logged columns of ``sol``, as ``runpp_droop`` writes them (the writer's,
        only the tables logged)."""
        solved = solved_ppc(self.net, model, sol, self.writer.unit_pos)
        tables = self.writer.step_values(self.net, steps_of_solved(solved), self.want)
        return [column[0] for column in self.logged(tables, 1)]

    def logged(self, tables: dict, steps: int) -> list[np.ndarray]:
        """The logged columns (steps x columns each, NaN at rows the tables lack) of the
        writer's ``tables`` (:meth:`~pp_islanded.results.writer.FastWriter.step_values`,
        rows x steps)."""
        out = []
        for spec in self.specs:
            if spec.key not in self.rows:  # an empty table
                out.append(np.empty((steps, 0)))
                continue
            column = np.asarray(tables[spec.table][spec.column], dtype=np.float64)
            rows = self.rows[spec.key]
            got = column[np.maximum(rows, 0)]
            got[rows < 0] = np.nan
            out.append(got.T)
        return out
