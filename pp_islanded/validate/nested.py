"""Input checks of ``algorithm="nested"`` (to be folded into the validate package).

Each function takes what it checks and raises :class:`~pp_islanded.exceptions.DroopInputError`
naming the table, row and column (or the option) at fault; the nested solver calls them and
writes no messages of its own.
"""

from __future__ import annotations

import numbers

import numpy as np
import pandas as pd
from pandapower.auxiliary import pandapowerNet

from pp_islanded.exceptions import DroopInputError, input_error


def _flag(series: pd.Series) -> np.ndarray:
    """A boolean column with NaN/None read as False."""
    return series.astype(object).where(series.notna(), False).astype(bool).values


def check_scalable(net: pandapowerNet) -> None:
    """Refuse what cannot be rescaled to the island frequency element by element.

    Raises:
        DroopInputError: a closed bus-bus switch with ``z_ohm > 0`` or an in-service
            transformer with ``tap_dependency_table`` True.
    """
    sw = net.switch
    if len(sw):
        z = pd.to_numeric(sw.z_ohm, errors="coerce").fillna(0.0).values
        bad = (sw.et.values == "b") & _flag(sw.closed) & (z > 0)
        if bad.any():
            raise input_error(
                "switch",
                sw.index[bad][0],
                "z_ohm",
                "closed bus-bus switches with z_ohm > 0 cannot be rescaled to the island "
                "frequency (pandapower splits z_ohm into r and x by one global "
                "switch_rx_ratio); algorithm='nested' does not support them, use "
                "algorithm='newton' or model the switch as an impedance or line",
            )
    for table in ("trafo", "trafo3w"):
        tab = net[table]
        if not len(tab) or "tap_dependency_table" not in tab:
            continue
        bad = _flag(tab.tap_dependency_table) & _flag(tab.in_service)
        if bad.any():
            raise input_error(
                table,
                tab.index[bad][0],
                "tap_dependency_table",
                "transformers whose vk/vkr come from a tap characteristic table cannot be "
                "rescaled to the island frequency element by element; algorithm='nested' "
                "does not support them, use algorithm='newton'",
            )


def check_voltage_holding(
    droop_index: np.ndarray,
    units: np.ndarray,
    first: np.ndarray,
    all_units: np.ndarray,
    limited: np.ndarray,
) -> None:
    """Refuse two voltage-holding units (nq = 0) in one island and Q limits on such a unit.

    Args:
        droop_index: the ``net.droop`` index of each model unit.
        units: the nq = 0 units of the islands without a grid (model positions).
        first: positions in ``units`` of the first unit of each island.
        all_units: every nq = 0 unit (model positions).
        limited: per ``all_units``, whether it has a Q limit (q_min, q_max or sn).

    Raises:
        DroopInputError: naming the unit's row and column ``nq_pu_per_mvar``.
    """
    if len(first) < len(units):
        u = int(units[np.setdiff1d(np.arange(len(units)), first)[0]])
        raise input_error(
            "droop",
            droop_index[u],
            "nq_pu_per_mvar",
            "algorithm='nested' supports one unit with nq_pu_per_mvar = 0 per "
            "island (its bus holds the temporary slack); use algorithm='newton'",
        )
    if limited.any():
        u = int(all_units[np.flatnonzero(limited)[0]])
        raise input_error(
            "droop",
            droop_index[u],
            "nq_pu_per_mvar",
            "algorithm='nested' does not support Q limits (q_min_mvar, "
            "q_max_mvar, sn_mva) on a unit with nq_pu_per_mvar = 0; use "
            "algorithm='newton'",
        )


def check_slack_bus_count(slack_bus, n_island: int) -> np.ndarray:
    """The ``slack_bus`` option as an array with one entry per island.

    Raises:
        DroopInputError: not one bus per energised island (option ``slack_bus``).
    """
    buses = np.atleast_1d(np.asarray(slack_bus, dtype=object))
    if len(buses) != n_island:
        raise DroopInputError(
            f"option 'slack_bus': the net has {n_island} energised island(s); give "
            f"{'one bus index' if n_island == 1 else 'one bus index per island'} "
            f"(got {slack_bus!r})",
            column="slack_bus",
        )
    return buses


def check_slack_bus(net: pandapowerNet, b, lookup: int | None, n_bus: int) -> None:
    """One entry ``b`` of the ``slack_bus`` option: an in-service, energised bus.

    Args:
        net: the net.
        b: the given bus.
        lookup: its model ppci bus (None: not checked yet, only the type and index are).
        n_bus: the number of model buses (a lookup beyond: not energised).

    Raises:
        DroopInputError: not a bus index, or out of service / not energised.
    """
    if lookup is None:
        ok_type = isinstance(b, (int, np.integer)) and not isinstance(b, (bool, np.bool_))
        if not ok_type or int(b) not in net.bus.index:
            raise DroopInputError(
                f"option 'slack_bus': {b!r} is not a bus index of net.bus", column="slack_bus"
            )
        return
    if not bool(net.bus.in_service.at[int(b)]) or lookup >= n_bus:
        raise DroopInputError(
            f"option 'slack_bus': bus {int(b)} is out of service or not "
            "energised (no droop unit in its island)",
            column="slack_bus",
        )


def check_slack_island_unique(isl: int, seen: set) -> None:
    """Raises DroopInputError where a second slack bus is given for island ``isl``."""
    if isl in seen:
        raise DroopInputError(
            f"option 'slack_bus': two slack buses in island {isl}; give one bus per island",
            column="slack_bus",
        )


def check_search_bound(name: str, value) -> None:
    """Option ``vm_min_pu`` / ``vm_max_pu``: a finite number > 0 [pu] or None.

    Raises:
        DroopInputError: naming the option.
    """
    if value is None:
        return
    if (
        isinstance(value, bool)
        or not isinstance(value, numbers.Real)
        or not np.isfinite(value)
        or value <= 0
    ):
        raise DroopInputError(
            f"option '{name}': must be a finite number > 0 [pu] or None, got {value!r}",
            column=name,
        )


def check_search_interval(lo: np.ndarray, hi: np.ndarray) -> None:
    """The slack-voltage search interval [lo, hi] [pu] per island must not be empty.

    Raises:
        DroopInputError: naming option ``vm_min_pu``.
    """
    if np.any(lo >= hi):
        raise DroopInputError(
            f"options 'vm_min_pu' < 'vm_max_pu' required, got [{lo.min():g}, {hi.max():g}] pu",
            column="vm_min_pu",
        )
