"""Exceptions raised by pp_islanded."""

from __future__ import annotations

import re

import numpy as np
from pandapower.auxiliary import LoadflowNotConverged

#: numpy >= 2 scalar reprs (``np.float64(-0.4)``, ``np.int64(22)``, ``np.True_``,
#: ``np.str_('a')``) inside a message, and what they read as in plain Python.
_NUMPY_REPR = re.compile(
    r"np\.(?:float|int|uint|complex|bool|str|bytes)\w*\(((?:[^()]|\([^()]*\))*)\)"
)
_NUMPY_BOOL = re.compile(r"np\.(True|False)_")


def plain(value):
    """``value`` with numpy scalars, arrays and containers of them as plain Python (float,
    int, bool, str, list), so that ``repr``/f-strings show ``-0.4`` and ``[22, 23]``."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return type(value)(plain(v) for v in value)
    if isinstance(value, dict):
        return {plain(k): plain(v) for k, v in value.items()}
    return value


def plain_text(message: str) -> str:
    """``message`` with numpy scalar reprs written as plain numbers: ``np.float64(-0.4)``
    -> ``-0.4``, ``[np.int64(22), np.int64(23)]`` -> ``[22, 23]``, ``np.True_`` -> ``True``."""
    return _NUMPY_BOOL.sub(r"\1", _NUMPY_REPR.sub(r"\1", message))


class DroopInputError(ValueError):
    """Invalid input for an islanded power flow.

    The message names the table, the row index and the column at fault, e.g.
    ``net.droop row 3, column 'mp_hz_per_mw': must be finite and >= 0, got nan``.

    Attributes:
        table: name of the net table (``"droop"``, ``"bus"``, ...), or None for an option.
        row: the row index in that table, or None.
        column: the column name (or option name), or None.
    """

    def __init__(self, message: str, table: str | None = None, row=None, column: str | None = None):
        super().__init__(plain_text(str(message)))
        self.table = table
        self.row = plain(row)
        self.column = column


def input_error(
    table: str | None, row: object, column: str | None, problem: str
) -> DroopInputError:
    """Build a :class:`DroopInputError` whose message names table, row and column."""
    row = plain(row)
    where = f"net.{table}"
    if row is not None:
        where += f" row {row!r}"
    if column is not None:
        where += f", column '{column}'"
    return DroopInputError(f"{where}: {problem}", table=table, row=row, column=column)


class NetInUseError(RuntimeError):
    """A second thread tried to solve a net while another thread was solving it.

    A net belongs to one thread at a time: give each thread its own ``copy.deepcopy(net)``
    or use :func:`pp_islanded.run_batch` (``client=...`` for parallel workers). Raised
    before the refused call touches the net.
    """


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

    def __init__(
        self,
        message: str,
        *,
        algorithm: str,
        iterations: int,
        max_mismatch_mva: float = float("nan"),
        worst_bus=None,
        f_hz=None,
        hint: str = "",
    ):
        full = plain_text(str(message))
        if hint:
            full += f" Hint: {hint}"
        super().__init__(full)
        self.algorithm = algorithm
        self.iterations = iterations
        self.max_mismatch_mva = max_mismatch_mva
        self.worst_bus = worst_bus
        self.f_hz = list(f_hz) if f_hz is not None else []
        self.hint = hint


class IslandInfeasible(IslandedNotConverged):
    """An island's load cannot be balanced within its droop units' active power limits.

    Raised when every unit of the island would sit at a P limit (no unit left to set the
    frequency) and the units' limits cannot cover the island's demand: before iterating when
    the lossless balance (loads at 1 pu) already lies outside [sum p_min, sum p_max], or
    during the iteration when losses push the demand over.

    Attributes (besides :class:`IslandedNotConverged`'s):
        island: the island number (``net.res_island`` order).
        shortfall_mw: demand minus what the limited units can give [MW]; > 0 generation is
            missing (demand above sum of p_max), < 0 surplus (demand below sum of p_min).
        demand_mw: the island's active power demand used for the check [MW] (lossless
            before iterating; load plus losses during the iteration).
        limit_mw: the sum of the units' active power limits that bounds it [MW].
    """

    def __init__(
        self,
        message: str,
        *,
        island: int,
        shortfall_mw: float,
        demand_mw: float,
        limit_mw: float,
        **kwargs,
    ):
        super().__init__(message, **kwargs)
        self.island = island
        self.shortfall_mw = shortfall_mw
        self.demand_mw = demand_mw
        self.limit_mw = limit_mw


def island_infeasible(
    island: int,
    demand_mw: float,
    limit_mw: float,
    lossless: bool,
    *,
    algorithm: str,
    iterations: int,
    f_hz: np.ndarray | None = None,
) -> IslandInfeasible:
    """Build an :class:`IslandInfeasible` whose message names the island and the shortfall."""
    shortfall = demand_mw - limit_mw
    what = "load without losses (loads at 1 pu)" if lossless else "load plus losses"
    if shortfall > 0:
        text = (
            f"exceeds the sum of its droop units' p_max_mw ({limit_mw:.6g} MW) by "
            f"{shortfall:.6g} MW (shortfall)"
        )
        hint = "raise p_max_mw / sn_mva of the island's units, add a unit or shed load"
    else:
        text = (
            f"is below the sum of its droop units' p_min_mw ({limit_mw:.6g} MW) by "
            f"{-shortfall:.6g} MW (surplus)"
        )
        hint = "lower p_min_mw of the island's units or add load"
    return IslandInfeasible(
        f"Island {island} cannot be balanced within the droop units' active power limits: "
        f"its {what}, {demand_mw:.6g} MW, {text}; every unit would sit at its limit and none "
        f"would set the frequency.",
        island=island,
        shortfall_mw=shortfall,
        demand_mw=demand_mw,
        limit_mw=limit_mw,
        algorithm=algorithm,
        iterations=iterations,
        f_hz=f_hz,
        hint=hint,
    )


class ImpossibleFrequencyError(DroopInputError, IslandedNotConverged):
    """Droop gains that put an island's lossless frequency at or below 0 Hz (refused before
    iterating).

    Both a :class:`DroopInputError` (the gains are wrong: it names table ``droop``, a row of
    the island and column ``mp_hz_per_mw``) and an :class:`IslandedNotConverged` (so that
    pandapower's ``run_timeseries(..., continue_on_divergence=True)`` records a step whose
    load makes it impossible as a failed step instead of stopping).

    Attributes (besides :class:`DroopInputError`'s):
        island: the island number.
        f_hz: the lossless frequency of each island [Hz] (list).
    """

    def __init__(self, message: str, *, table: str, row, column: str, island: int, f_hz):
        DroopInputError.__init__(self, message, table=table, row=row, column=column)
        self.island = island
        self.algorithm = None
        self.iterations = 0
        self.max_mismatch_mva = float("nan")
        self.worst_bus = None
        self.f_hz = [float(x) for x in f_hz]
        self.hint = "reduce mp_hz_per_mw or raise the units' p_ref_mw / f_ref_hz"
