"""The one seam of the batch path: :class:`StepSolver` solves one time step.

``StepSolver(net, targets, outputs, ...)`` owns a private working copy of the net;
``solve(step_values)`` writes one step's injections and set-points into it, solves and
returns the requested result columns as float arrays. Every solve goes through the working
copy's :class:`~pp_islanded.engine.Engine`: the first step (and any step after a failure)
through its pipeline (:meth:`~pp_islanded.engine.Engine.run`, which caches the model), the
later steps through the :class:`~pp_islanded.batch.fast.FastPath` where it supports the
outputs and profiles (the engine's warm step on the cached model, the logged columns
computed without writing ``res_*``), else the pipeline with ``init="results"``. A failed
warm step is retried cold, so a fault never leaks into the steps after it. The batch loop,
the Dask chunks and the result assembly only call ``solve``, ``reset`` and read
``columns``.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from pp_islanded.batch.block_model import unsupported
from pp_islanded.batch.fast import FastPath
from pp_islanded.batch.profiles import ProfileTarget
from pp_islanded.engine import Engine, default_options, merged_options
from pp_islanded.exceptions import DroopInputError, IslandedNotConverged, input_error

#: Results logged by default, as pandapower's OutputWriter keys ("res_table.column").
DEFAULT_OUTPUT: tuple[str, ...] = (
    "res_island.f_hz",
    "res_bus.vm_pu",
    "res_bus.va_degree",
    "res_droop.p_mw",
    "res_droop.q_mvar",
    "res_line.loading_percent",
)

#: Profile tables the fast path updates (others, e.g. ext_grid.vm_pu: the engine's pipeline
#: per step).
FAST_TABLES = ("load", "sgen", "storage", "droop")

#: The fast path takes over where its re-solve of the first step gives the columns
#: ``runpp_droop`` wrote to this (pu, degree, MW, MVAr, Hz, percent): its columns come from
#: the same writer, so what differs is the cold solve's own accuracy (its last iterate
#: within tolerance_mva, e.g. 1.6e-10 degree with an isochronous unit) against the warm one.
#: Percent columns (line loading) 100 times that: 1.3e-8 percent on the CIGRE island with an
#: isochronous unit, whose cold solve stops at a mismatch of 6e-11 MVA.
REPRODUCE_ATOL = 1e-9


@dataclass(frozen=True)
class OutputSpec:
    """One logged result column: ``net[table][column]`` at ``index`` (None: every row)."""

    table: str
    column: str
    index: tuple | None = None

    @property
    def key(self) -> str:
        """``"res_table.column"``, the key in the result dict."""
        return f"{self.table}.{self.column}"


def parse_output(output) -> list[OutputSpec]:
    """``output`` of :func:`run_batch` as :class:`OutputSpec` s.

    Accepts None (:data:`DEFAULT_OUTPUT`), or a sequence of ``"res_table.column"`` strings,
    ``(res_table, column)`` or ``(res_table, column, index)`` tuples.
    """
    if output is None:
        output = DEFAULT_OUTPUT
    if isinstance(output, str):
        output = [output]
    specs = []
    for item in output:
        if isinstance(item, str):
            table, _, column = item.partition(".")
            index = None
        elif isinstance(item, Sequence) and len(item) in (2, 3):
            table, column = item[0], item[1]
            index = None if len(item) == 2 or item[2] is None else tuple(np.atleast_1d(item[2]))
        else:
            raise DroopInputError(f"output: cannot read {item!r}", column="output")
        if not str(table).startswith("res_") or not column:
            raise DroopInputError(
                f"output: {item!r} is not 'res_table.column' (e.g. 'res_bus.vm_pu')",
                table=str(table),
                column=str(column) or None,
            )
        specs.append(OutputSpec(str(table), str(column), index))
    keys = [s.key for s in specs]
    if len(set(keys)) != len(keys):
        raise DroopInputError(f"output: a result column is logged twice: {keys}", column="output")
    return specs


def without_controllers(net):
    """A shallow copy of ``net`` whose controller table is empty (their data sources stay
    behind); its tables are ``net``'s own, so it is only read or copied."""
    shallow = copy.copy(net)
    if "controller" in shallow:
        shallow["controller"] = net["controller"].iloc[0:0]
    return shallow


def working_copy(net):
    """A deep copy of ``net`` without its controllers (their data sources stay behind)."""
    return copy.deepcopy(without_controllers(net))


class StepSolver:
    """Solves the steps of a batch one at a time on a private working copy of a net.

    Args:
        net: the working copy (the solver writes into it; see :func:`working_copy`).
        targets: the validated profiles (their ``table``, ``column`` and ``rows``).
        outputs: the result columns to return.
        algorithm: ``"newton"`` or ``"nested"``.
        options: further keywords of :func:`~pp_islanded.runpp_droop`, valid
            (:func:`~pp_islanded.validate.validate_options`; ``init`` is the solver's).
    """

    def __init__(
        self,
        net,
        targets: Sequence[ProfileTarget],
        outputs: Sequence[OutputSpec],
        algorithm: str = "newton",
        options: dict | None = None,
    ):
        self.net = net
        self.targets = list(targets)
        self.outputs = list(outputs)
        self.algorithm = algorithm
        kwargs = {k: v for k, v in (options or {}).items() if k != "init"}
        self.options = merged_options(kwargs, algorithm=algorithm)
        self.kwargs = {k: v for k, v in kwargs.items() if k not in default_options}
        self.engine = Engine.of(net)
        self._base = {}
        for t in self.targets:
            if (t.table, t.column) not in self._base:
                self._base[t.table, t.column] = net[t.table][t.column].to_numpy(np.float64).copy()
        self._new_run()

    def _new_run(self) -> None:
        """The state a run of steps builds up, as before its first step."""
        self.columns: dict[str, pd.Index] | None = None
        self._warm = False
        self._fast = None  # the FastPath after the first cold step (False: not usable)
        self.block_reason: str | None = None  # why the block path is not taken
        self.block = None  # the BlockSolver (batch.block) once made, False: not usable
        if self.algorithm != "newton":
            self.block_reason = f"algorithm={self.algorithm!r} (the block path is Newton's)"

    def reset(self) -> None:
        """Start the next step cold (``init="auto"``), e.g. after a failed step."""
        self._warm = False

    def restart(self, targets: Sequence[ProfileTarget]) -> None:
        """Start over on the same net as a new solver would, keeping the model
        the engine cached on it (a Dask worker's next batch of the same net): the
        next step is solved cold, then the fast path and the block solver are made again
        from it. ``targets``: the new batch's profiles, laid out as the last ones (same
        tables, columns and rows)."""
        self.targets = list(targets)
        self.engine.forget_start()  # no warm start from the last batch's last step
        self._new_run()

    def _write(self, step_values: Sequence[np.ndarray]) -> None:
        columns = {key: base.copy() for key, base in self._base.items()}
        for t, values in zip(self.targets, step_values, strict=True):
            columns[t.table, t.column][t.rows] = values
        for (table, column), values in columns.items():
            self.net[table][column] = values

    def _read(self) -> list[np.ndarray]:
        if self.columns is None:
            self.columns = {}
            for spec in self.outputs:
                table = self.net.get(spec.table)
                if not isinstance(table, pd.DataFrame) or spec.column not in table:
                    raise input_error(spec.table, None, spec.column, "output: no such result")
                index = table.index if spec.index is None else pd.Index(spec.index)
                self.columns[spec.key] = index
        out = []
        for spec in self.outputs:
            series = self.net[spec.table][spec.column]
            index = self.columns[spec.key]
            if not series.index.equals(index):
                series = series.reindex(index)
            out.append(series.to_numpy(dtype=np.float64, na_value=np.nan))
        return out

    def solve(self, step_values: Sequence[np.ndarray]) -> list[np.ndarray]:
        """Solve one step.

        Args:
            step_values: one array per target (its values at this step, in its unit).

        Returns:
            One float array per output (its ``columns``).

        A warm start that fails is retried cold, so a step converges exactly where a
        separate ``runpp_droop`` of it converges.

        Raises:
            IslandedNotConverged: the step did not converge or is infeasible (cold); the
                next step then starts cold.
        """
        self._write(step_values)
        if self._warm and self._fast:
            out = self._fast.solve()
            if out is not None:
                return out
        elif self._warm:
            try:  # the engine's recycled solve (warm, to its warm tolerance)
                self.engine.run(self.net, {**self.options, "init": "results"}, self.kwargs)
                return self._read()
            except IslandedNotConverged:
                pass  # solve this step cold, as on its own
        self._warm = False
        self.engine.run(self.net, {**self.options, "init": "auto"}, self.kwargs)
        self._warm = True
        out = self._read()
        if self._fast is None and self.algorithm == "newton":
            self._fast = self._try_fast(out)
        return out

    def _try_fast(self, written: list[np.ndarray]):
        """The :class:`~pp_islanded.batch.fast.FastPath` where it reproduces the columns
        ``runpp_droop`` just wrote (to :data:`REPRODUCE_ATOL`, NaNs alike), else False
        (never again; ``block_reason`` then says why)."""
        entry = self.engine.entry
        reason = None if entry is None else self._no_fast_reason()
        if entry is None or reason:
            self.block_reason = reason or "the engine cached no model of the net"
            return False
        try:
            fast = FastPath(self.engine, self.net, self.outputs, self.columns, self.options)
        except ValueError as err:  # no result writer, or none with a logged column
            self.block_reason = f"the fast path cannot log its columns ({err})"
            return False
        model = entry.model
        tol = self.engine.warm_tolerance(self.options["tolerance_mva"])
        sol = self.engine.solve_warm(model, self.options, tol)
        if sol is None:
            self.block_reason = "the fast path did not converge on the first step"
            return False
        got = fast.extract(model, sol)
        for spec, a, b in zip(self.outputs, got, written, strict=True):
            atol = REPRODUCE_ATOL * (100.0 if spec.column.endswith("_percent") else 1.0)
            if a.shape != b.shape or not np.allclose(a, b, rtol=0, atol=atol, equal_nan=True):
                features = unsupported(model, self.options)
                self.block_reason = (
                    f"the fast path does not reproduce {spec.key} of the first step"
                    + (f" (the model has {features})" if features else "")
                )
                return False
        return fast

    def _no_fast_reason(self) -> str | None:
        """What keeps the fast (and so the block) path off (None: nothing)."""
        keys = list(dict.fromkeys(t.key for t in self.targets if t.table not in FAST_TABLES))
        if keys:
            return f"profile{'s' * (len(keys) > 1)} {', '.join(map(repr, keys))}"
        return None
