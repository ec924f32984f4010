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


#: What to do about a lossless frequency <= 0 (the message's end and the error's ``hint``).
LOSSLESS_FREQUENCY_HINT = (
    "if the load is too large (a load spike, e.g. this step of a time series), reduce it or "
    "add units; if the load is right, the droop gains are too steep for it: reduce "
    "mp_hz_per_mw or raise the units' p_ref_mw / f_ref_hz"
)


class ImpossibleFrequencyError(DroopInputError, IslandedNotConverged):
    """An island whose lossless frequency lies at or below 0 Hz: its load is more than its
    units' P-f droop laws supply above 0 Hz (a load spike, or gains too steep for the load;
    refused before iterating).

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
        self.hint = LOSSLESS_FREQUENCY_HINT


#: Below this |V| [pu] at the last iterate (or with a singular Jacobian, or a voltage
#: driven to <= 0 at positive frequencies) a failed solve reads as a voltage collapse.
COLLAPSE_VM_PU = 0.7

#: The hint of a failed solve past the loadability limit (no word of mp_hz_per_mw: the
#: frequency side is not what failed).
COLLAPSE_HINT = (
    "the island's load (active and reactive) is more than its feeders and its units' Q-V "
    "droop laws deliver: reduce the load (in a time series: this step's load spike) or add "
    "units; if the load is right, check nq_pu_per_mvar, q_ref_mvar, vm_ref_pu and "
    "q_min_mvar / q_max_mvar (pp_islanded.diagnostic(net) estimates the voltage of the Q-V "
    "laws)"
)


def not_converged_hint(algorithm: str) -> str:
    """The hint of a failed solve that is no voltage collapse, per ``algorithm``."""
    if algorithm == "nested":
        return (
            "the message says which loop stopped and what was tried; with a numeric k, "
            "k='auto' (the default) converges where the study's Q loop does not; vm_min_pu / "
            "vm_max_pu widen the slack-voltage search; algorithm='newton' solves the same model"
        )
    return (
        "check the island load against the droop units' ratings and the droop gains; "
        "try init='flat' or a larger max_iteration"
    )


def voltage_collapse_note(sol) -> str:
    """A sentence for a failed solve whose signature is a voltage collapse, else "".

    The signature (at positive, finite island frequencies): a singular Jacobian, a voltage
    driven to <= 0 (``the iteration diverged (non-positive frequency or voltage)``), or a
    lowest |V| below :data:`COLLAPSE_VM_PU` at the last iterate.

    Args:
        sol: the :class:`~pp_islanded.solution.Solution` of the failed solve (its
            ``message``, ``V`` [pu], ``f_island`` [Hz]).
    """
    f = np.asarray(sol.f_island, dtype=float)
    if f.size and not (np.isfinite(f).all() and (f > 0).all()):
        return ""  # the frequency side failed
    vm = np.abs(np.asarray(sol.V))
    vmin = float(np.nanmin(vm)) if vm.size and np.isfinite(vm).any() else float("nan")
    text = str(sol.message)
    singular = "singular Jacobian" in text
    driven = "non-positive frequency or voltage" in text
    low = np.isfinite(vmin) and vmin < COLLAPSE_VM_PU
    if not (singular or driven or low):
        return ""
    why = (
        "the Jacobian became singular"
        if singular
        else "a voltage was driven to <= 0"
        if driven
        else f"the voltages fell to {vmin:.3g} pu"
    )
    return (
        f"; the island is probably past its loadability limit (voltage collapse: {why}; "
        f"lowest |V| at the last iterate {vmin:.3g} pu)"
    )


def not_converged(model, sol, algorithm: str) -> IslandedNotConverged:
    """The :class:`IslandedNotConverged` of a failed solve: why it stopped, the largest
    mismatch and its bus (pandapower index, or the kind of internal bus), the island
    frequencies, a voltage-collapse note (:func:`voltage_collapse_note`) and the hint.

    Args:
        model: the :class:`~pp_islanded.model.IslandModel` solved (``n_bus``,
            ``ppci_to_pp_bus()``).
        sol: its failed :class:`~pp_islanded.solution.Solution`.
        algorithm: ``"newton"`` or ``"nested"``.
    """
    worst = int(model.ppci_to_pp_bus()[sol.worst_bus]) if model.n_bus else None
    where = (
        f"bus {worst}"
        if worst is not None and worst >= 0
        else (
            "an internal auxiliary bus (open-switch or 3-winding transformer star point, or "
            "a droop unit's internal bus behind its virtual impedance)"
        )
    )
    if worst is not None and worst < 0:
        worst = None
    note = voltage_collapse_note(sol)
    return IslandedNotConverged(
        f"Islanded power flow ({algorithm}) did not converge: {sol.message}{note}; "
        f"largest mismatch {sol.max_mismatch_mva:.3g} MVA at {where}, "
        f"island frequencies {[round(float(x), 6) for x in sol.f_island]} Hz.",
        algorithm=algorithm,
        iterations=sol.iterations,
        max_mismatch_mva=sol.max_mismatch_mva,
        worst_bus=worst,
        f_hz=sol.f_island,
        hint=COLLAPSE_HINT if note else not_converged_hint(algorithm),
    )
