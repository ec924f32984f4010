"""Exceptions raised by pp_islanded."""

from __future__ import annotations

import numpy as np
from pandapower.auxiliary import LoadflowNotConverged


class DroopInputError(ValueError):
    """Invalid input for an islanded power flow.

    The message names the table, the row index and the column at fault, e.g.
    ``net.droop row 3, column 'mp_hz_per_mw': must be finite and >= 0, got nan``.

    Attributes:
        table: name of the net table (``"droop"``, ``"bus"``, ...), or None for an option.
        row: the row index in that table, or None.
        column: the column name (or option name), or None.
    """

    def __init__(self, message: str, table: str | None = None, row=None,
                 column: str | None = None):
        super().__init__(message)
        self.table = table
        self.row = row
        self.column = column


def input_error(table: str, row, column: str | None, problem: str) -> DroopInputError:
    """Build a :class:`DroopInputError` whose message names table, row and column."""
    if isinstance(row, np.generic):
        row = row.item()
    elif isinstance(row, list):
        row = [r.item() if isinstance(r, np.generic) else r for r in row]
    where = f"net.{table}"
    if row is not None:
        where += f" row {row!r}"
    if column is not None:
        where += f", column '{column}'"
    return DroopInputError(f"{where}: {problem}", table=table, row=row, column=column)


class IslandedNotConverged(LoadflowNotConverged):
    """The islanded power flow did not converge.

    A subclass of pandapower's ``LoadflowNotConverged``, so ``except LoadflowNotConverged``
    in existing workflows (e.g. pandapower time series) keeps working.

    Attributes:
        algorithm: ``"newton"`` or ``"nested"``.
        iterations: number of iterations (Newton steps or inner power flows) performed.
        max_mismatch_mva: largest bus power mismatch at the last iterate, in MVA.
        worst_bus: pandapower index of the bus with the largest mismatch (or None).
        f_hz: last frequency of each island (list), in Hz.
        hint: a suggestion what to try next.
    """

    def __init__(self, message: str, *, algorithm: str, iterations: int,
                 max_mismatch_mva: float = float("nan"), worst_bus=None,
                 f_hz=None, hint: str = ""):
        full = message
        if hint:
            full += f" Hint: {hint}"
        super().__init__(full)
        self.algorithm = algorithm
        self.iterations = iterations
        self.max_mismatch_mva = max_mismatch_mva
        self.worst_bus = worst_bus
        self.f_hz = list(f_hz) if f_hz is not None else []
        self.hint = hint
