"""The batch fast path: one model, per step only the injections and set-points replaced.

:class:`FastPath` takes over from the first cold step of a :class:`StepSolver`: it keeps
the model that :func:`~pp_islanded.runpp_droop` cached on the working copy
(:mod:`pp_islanded.recycle`), builds each step's model with
:meth:`~pp_islanded.model.IslandModel.with_injections` (no validation, conversion or
build: the profiles were validated up front), solves with Newton warm-started from the
previous step and takes the logged columns from the recycle path's writer
(:mod:`pp_islanded.result_writer`, the tables ``runpp_droop`` writes, computed from the
solution) without writing any ``res_*`` table. It is only used where that writer covers the
net and its columns equal what ``runpp_droop`` wrote for the first step; otherwise the
solver keeps calling ``runpp_droop``.
"""

from __future__ import annotations

import numpy as np

from pp_islanded import recycle
from pp_islanded.newton import solve_newton
from pp_islanded.result_steps import steps_of_solved
from pp_islanded.results import solved_ppc
from pp_islanded.solution import Solution


class FastPath:
    """Per-step solves on the model cached on ``net`` (see the module docstring).

    Args:
        net: the solver's working copy, just solved cold by ``runpp_droop``.
        specs: the logged columns (:class:`~pp_islanded.batch.solver.OutputSpec`).
        columns: their element index per key.
        options: the keywords of ``runpp_droop`` (tolerance, max_iteration, numba, ...).
    """

    def __init__(self, net, specs, columns: dict, options: dict):
        self.net = net
        self.specs = list(specs)
        self.cache = recycle.cache_of(net)
        entry = self.cache.entry
        if entry is None:
            raise ValueError("no cached model")
        if not entry.writer:
            raise ValueError("no result writer covers the net")
        self.writer = entry.writer
        model = entry.model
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
        lookups = entry.private["_pd2ppc_lookups"]
        self.lookup = np.asarray(lookups["bus"])
        self.n_ppc = model.ppc["bus"].shape[0]
        droop = net.get("droop")
        self.droop_pos = (
            droop.index.get_indexer(model.units.index)
            if droop is not None and len(model.units.index)
            else np.zeros(0, dtype=np.int64)
        )

    def _model(self):
        entry = self.cache.entry
        model = entry.model
        droop = self.net.get("droop")
        base = model.base_mva
        pos = self.droop_pos
        sp = {}
        if len(pos):
            sp = {
                "p_ref": droop.p_ref_mw.to_numpy(float)[pos] / base,
                "q_ref": droop.q_ref_mvar.to_numpy(float)[pos] / base,
                "f_ref": droop.f_ref_hz.to_numpy(float)[pos],
                "vm_ref": droop.vm_ref_pu.to_numpy(float)[pos],
            }
        s_new = recycle._pq_mw(self.net, entry.private["_is_elements"], self.lookup, self.n_ppc)
        new = model.with_injections(
            s_new - entry.pq["s"], net=self.net, load_z_model=entry.z_model, **sp
        )
        return new, s_new

    def solve_model(self, model, tolerance_mva: float) -> Solution | None:
        """Newton on ``model`` from the cached previous state (None: it failed)."""
        entry = self.cache.entry
        if entry is None or entry.start is None:
            return None
        o = self.options
        sol = solve_newton(
            model,
            tolerance_mva=tolerance_mva,
            max_iteration=o.get("max_iteration", 30),
            init="results",
            start=entry.start,
            numba=o.get("numba", True),
            enforce_q_lims=bool(o.get("enforce_q_lims", False)),
            history=False,
        )
        return sol if sol.converged else None

    def solve(self, tolerance_mva: float) -> list[np.ndarray] | None:
        """Solve the step written into the net; None where the warm solve failed (the
        caller then solves it through ``runpp_droop``)."""
        entry = self.cache.entry
        if entry is None:
            return None
        model, s_new = self._model()
        sol = self.solve_model(model, tolerance_mva)
        if sol is None:
            return None
        # the cached model is now this step's: its injection digest no longer matches
        entry.model, entry.pq = model, {"s": s_new}
        entry.fp = recycle.Fingerprint(entry.fp.topology, "")
        entry.start = {"vm": np.abs(sol.V), "va": np.angle(sol.V), "f_island": sol.f_island}
        return self.extract(model, sol)

    def extract(self, model, sol: Solution) -> list[np.ndarray]:
        """The logged columns of ``sol``, as ``runpp_droop`` writes them (the writer's,
        only the tables logged)."""
        solved = solved_ppc(self.net, model, sol, self.writer.unit_pos)
        tables = self.writer.step_values(self.net, steps_of_solved(solved), self.want)
        return [column[0] for column in self.logged(tables, 1)]

    @property
    def want(self) -> dict[str, set[str]]:
        """The logged columns per result table."""
        out: dict[str, set[str]] = {}
        for spec in self.specs:
            out.setdefault(spec.table, set()).add(spec.column)
        return out

    def logged(self, tables: dict, steps: int) -> list[np.ndarray]:
        """The logged columns (steps x columns each, NaN at rows the tables lack) of the
        writer's ``tables`` (:meth:`~pp_islanded.result_writer.FastWriter.step_values`,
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
