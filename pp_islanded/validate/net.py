"""Validation of the net: the droop table's rows and buses, the grid elements, the load
dependencies and the elements islanded operation does not support."""

from __future__ import annotations

import numpy as np
import pandas as pd
from pandapower.auxiliary import pandapowerNet

from pp_islanded.exceptions import DroopInputError, input_error
from pp_islanded.schema import (
    DROOP_COLUMNS,
    LIMIT_COLUMNS,
    ORIGIN_COLUMNS,
    SECONDARY_COLUMNS,
    VIRTUAL_IMPEDANCE_COLUMNS,
    empty_droop_table,
)
from pp_islanded.validate.droop import (
    _as_float,
    check_set_point_bands,
    numeric_droop_columns,
    validate_limits,
    validate_participation,
    validate_virtual_impedance,
    validate_voltage_holding,
)
from pp_islanded.validate.elements import ELEMENT_CHECKS

#: Elements that islanded operation does not support yet: (table, why).
_UNSUPPORTED = (
    (
        "xward",
        "extended wards hold their internal bus voltage like a generator; they are not "
        "supported in islands yet (use a ward and an impedance)",
    ),
    ("dcline", "DC lines are not supported in islanded operation"),
    ("svc", "FACTS devices are not supported in islanded operation"),
    ("tcsc", "FACTS devices are not supported in islanded operation"),
    ("ssc", "FACTS devices are not supported in islanded operation"),
    ("vsc", "VSC converters are not supported in islanded operation"),
)


def validate_net(net: pandapowerNet) -> pd.DataFrame:
    """Check the net for an islanded power flow.

    Returns:
        The in-service rows of ``net.droop`` (a copy, numeric columns as float).

    Raises:
        DroopInputError: naming the table, row and column of the first problem.
    """
    return _validate(net, None)


def validation_refusals(net: pandapowerNet) -> list[DroopInputError]:
    """Every refusal of :func:`validate_net`, not only the first: its checks run one by one
    (the same checks, in the same order), a failed check is recorded and the checks that
    need its result are skipped (e.g. the droop gains when ``net.droop`` lacks a column).

    Returns:
        The :class:`DroopInputError` of each failed check (empty: the net passes).
    """
    errors: list[DroopInputError] = []
    _validate(net, errors)
    return errors


_FAILED = object()


def _validate(net, errors: list | None):
    """The checks of :func:`validate_net`: raise the first refusal (``errors`` None) or
    append each to ``errors`` and go on with the checks that do not depend on it."""

    def step(check, *args):
        if errors is None:
            return check(*args)
        try:
            return check(*args)
        except DroopInputError as err:
            errors.append(err)
            return _FAILED

    for _, check in ELEMENT_CHECKS:
        step(check, net)
    slack = step(_validate_grid_elements, net)
    if slack is _FAILED:  # an ext_grid / gen row is wrong: the net means to have a slack
        slack = any(t in net and len(net[t]) for t in ("ext_grid", "gen"))
    droop = step(_droop_table, net, slack)
    step(_check_bus_voltages, net.bus)
    active = _FAILED if droop is _FAILED else step(_in_service_rows, droop)
    if active is not _FAILED:
        bus_int = step(_droop_buses, active, net.bus)
        numeric = step(numeric_droop_columns, active)
        virtual = step(validate_virtual_impedance, active)
        if all(x is not _FAILED for x in (bus_int, numeric, virtual)):
            step(validate_voltage_holding, active, bus_int, numeric, virtual)
        if numeric is not _FAILED:
            step(check_set_point_bands, active, numeric, net.f_hz)
        limits = step(validate_limits, active)
        participation = step(validate_participation, active)
    step(_validate_load_dependency, net)
    step(_check_unsupported, net)
    if active is not _FAILED and len(active) == 0 and not slack:
        step(_refuse_no_unit)
    if errors:
        return None
    out = active.copy()
    out["bus"] = bus_int
    for columns in (numeric, limits, virtual):
        for column, values in columns.items():
            out[column] = values
    out["participation"] = participation
    return out


def _refuse_no_unit() -> None:
    raise input_error(
        "droop",
        None,
        "in_service",
        "no in-service droop unit: an islanded net needs at least one grid-forming unit per "
        "island (or an in-service ext_grid / slack gen)",
    )


def _droop_table(net, slack: bool) -> pd.DataFrame:
    """``net.droop`` with its required columns and a unique index (an empty table for a
    grid-connected net without one)."""
    if "droop" not in net or not isinstance(net["droop"], pd.DataFrame):
        if not slack:
            raise input_error(
                "droop",
                None,
                None,
                "the net has no droop table; add "
                "grid-forming units with "
                "pp_islanded.create_droop (or an in-service "
                "ext_grid for a grid-connected net)",
            )
        return empty_droop_table()
    droop = net["droop"]
    optional = (*LIMIT_COLUMNS, *VIRTUAL_IMPEDANCE_COLUMNS, *SECONDARY_COLUMNS, *ORIGIN_COLUMNS)
    for column in DROOP_COLUMNS:
        if column not in droop.columns and column not in optional:
            raise input_error(
                "droop",
                None,
                column,
                "required column is missing (a net saved by an older version?)",
            )
    if droop.index.has_duplicates:
        dup = droop.index[droop.index.duplicated()][0]
        raise input_error("droop", dup, None, "duplicate row index")
    return droop


def _check_bus_voltages(bus: pd.DataFrame) -> None:
    vn = bus.vn_kv.values
    bad_vn = ~(np.isfinite(vn.astype(float)) & (vn.astype(float) > 0))
    if bad_vn.any():
        row = bus.index[bad_vn][0]
        raise input_error("bus", row, "vn_kv", f"must be > 0 kV, got {bus.vn_kv.at[row]!r}")


def _in_service_rows(droop: pd.DataFrame) -> pd.DataFrame:
    in_service = droop.in_service
    flags = in_service.map(lambda v: isinstance(v, (bool, np.bool_))).values.astype(bool)
    if not flags.all():
        row = droop.index[~flags][0]
        raise input_error(
            "droop", row, "in_service", f"must be True or False, got {in_service.at[row]!r}"
        )
    return droop[in_service.values.astype(bool)]


def validate_droop_rows(net: pandapowerNet, rows: pd.DataFrame) -> None:
    """Check droop rows before :func:`~pp_islanded.create.create_droops` adds them, with
    the rules and messages of :func:`validate_net` (``in_service``, the bus reference, the
    numeric columns, gains, set-point bands, virtual impedance, limits, participation).
    Out-of-service rows are checked too: a mistake is refused where it is made. Rules that
    need the whole net (a bus out of service, two voltage-holding units at one bus, the
    islands) stay with the solve.

    Raises:
        DroopInputError: naming ``droop``, the row and the column.
    """
    _in_service_rows(rows)
    _existing_buses(rows, net.bus)
    check_set_point_bands(rows, numeric_droop_columns(rows), float(net.f_hz))
    validate_virtual_impedance(rows)
    validate_limits(rows)
    validate_participation(rows)


def _existing_buses(active: pd.DataFrame, bus: pd.DataFrame) -> np.ndarray:
    """The units' buses as integers of existing buses."""
    raw_bus = active.bus
    bus_num = pd.to_numeric(raw_bus, errors="coerce").astype(float)
    is_bool = raw_bus.map(lambda v: isinstance(v, (bool, np.bool_))).values.astype(bool)
    bad = is_bool | ~np.isfinite(bus_num.values) | (bus_num.values % 1 != 0)
    if bad.any():
        row = active.index[bad][0]
        raise input_error(
            "droop", row, "bus", f"must be an integer bus index, got {raw_bus.at[row]!r}"
        )
    bus_int = bus_num.values.astype(np.int64)
    exists = np.isin(bus_int, bus.index.values)
    if not exists.all():
        row = active.index[~exists][0]
        raise input_error(
            "droop", row, "bus", f"bus {bus_int[~exists][0]} does not exist in net.bus"
        )
    return bus_int


def _droop_buses(active: pd.DataFrame, bus: pd.DataFrame) -> np.ndarray:
    """The units' buses as integers: existing, in-service buses."""
    bus_int = _existing_buses(active, bus)
    bus_on = bus.in_service.reindex(bus_int).values.astype(bool)
    if not bus_on.all():
        row = active.index[~bus_on][0]
        raise input_error(
            "droop",
            row,
            "bus",
            f"bus {bus_int[~bus_on][0]} is out of service (take the unit out of service too)",
        )
    return bus_int


def _check_unsupported(net) -> None:
    bus = net.bus
    for table, why in _UNSUPPORTED:
        if table not in net or not len(net[table]):
            continue
        tab = net[table]
        on = tab.in_service.values.astype(bool) if "in_service" in tab else np.ones(len(tab), bool)
        if "bus" in tab:
            on &= np.isin(tab.bus.values, bus.index[bus.in_service.values])
        if on.any():
            raise input_error(table, tab.index[on][0], "in_service", why)


def _validate_load_dependency(net) -> None:
    """``net.load_dependency`` (optional; nets without it work unchanged): every row names
    an existing load, at most one row per load, finite numeric exponents and k's."""
    table = net.get("load_dependency")
    if not isinstance(table, pd.DataFrame) or not len(table):
        return
    validate_load_dependency_table(table, net.load.index)


def validate_load_dependency_table(table: pd.DataFrame, load_index: pd.Index) -> None:
    """The rules of ``net.load_dependency`` on a table (the net's, or the rows
    :func:`~pp_islanded.create.create_load_dependencies` is about to write) whose loads
    must lie in ``load_index``.

    Raises:
        DroopInputError: naming ``load_dependency``, the row and the column.
    """
    for column in ("load", "vm_exponent_p", "vm_exponent_q", "kpf", "kqf"):
        if column not in table:
            raise input_error("load_dependency", None, column, "required column is missing")
    raw = table["load"]
    numeric_load = pd.to_numeric(raw, errors="coerce")
    as_float = numeric_load.values.astype(float)
    bad = ~np.isfinite(as_float) | (as_float != np.round(as_float))
    if bad.any():
        row = table.index[np.flatnonzero(bad)[0]]
        raise input_error(
            "load_dependency", row, "load", f"must be an integer load index, got {raw.at[row]!r}"
        )
    loads = as_float.astype(np.int64)
    missing = ~np.isin(loads, np.asarray(load_index))
    if missing.any():
        i = int(np.flatnonzero(missing)[0])
        raise input_error(
            "load_dependency", table.index[i], "load", f"load {loads[i]} does not exist in net.load"
        )
    dup = pd.Index(loads).duplicated()
    if dup.any():
        i = int(np.flatnonzero(dup)[0])
        first = table.index[int(np.flatnonzero(loads == loads[i])[0])]
        first = first.item() if isinstance(first, np.generic) else first
        raise input_error(
            "load_dependency",
            table.index[i],
            "load",
            f"load {loads[i]} already has a dependency (row {first!r}): at most one row per load",
        )
    for column in ("vm_exponent_p", "vm_exponent_q", "kpf", "kqf"):
        values = pd.to_numeric(table[column], errors="coerce").values.astype(float)
        bad = ~np.isfinite(values)
        if bad.any():
            row = table.index[np.flatnonzero(bad)[0]]
            raise input_error(
                "load_dependency",
                row,
                column,
                f"must be a finite number, got {table[column].at[row]!r}",
            )


def _numeric(
    table: str, tab: pd.DataFrame, column: str, *, positive: bool = False, allow_nan: bool = False
) -> np.ndarray:
    """``tab[column]`` as floats; refuses non-numeric, booleans, +-inf, NaN (unless
    ``allow_nan``) and, with ``positive``, values <= 0, naming table, row and column."""
    raw = tab[column]
    values, given, bad = _as_float(raw)
    bad = bad | (~given & (not allow_nan))
    if positive:
        bad |= np.isfinite(values) & (values <= 0)
    if bad.any():
        row = tab.index[bad][0]
        what = "a finite number" + (" > 0" if positive else "") + (" or NaN" if allow_nan else "")
        raise input_error(table, row, column, f"must be {what}, got {raw.at[row]!r}")
    return values


def _validate_grid_elements(net) -> bool:
    """Check the in-service ``ext_grid`` and ``gen`` rows at in-service buses (elements at
    out-of-service buses are ignored, as pandapower does).

    ext_grid: ``vm_pu`` finite > 0 [pu], ``va_degree`` finite [deg]. gen: ``p_mw`` finite
    [MW], ``vm_pu`` finite > 0 [pu], ``scaling`` finite, ``min_q_mvar`` / ``max_q_mvar``
    finite or NaN (no limit) with ``min_q_mvar <= max_q_mvar``.

    Returns:
        Whether the net holds an in-service ext_grid or slack gen (a grid-connected island).
    """
    bus = net.bus
    has = [t for t in ("ext_grid", "gen") if t in net and len(net[t])]
    if not has:  # the common islanded case: nothing to check
        return False
    live_bus = bus.index[bus.in_service.values.astype(bool)]

    def active(table: str) -> pd.DataFrame:
        if table not in has:
            return net.bus.iloc[0:0]
        tab = net[table]
        flags = tab.in_service.map(lambda v: isinstance(v, (bool, np.bool_))).values
        if not flags.astype(bool).all():
            row = tab.index[~flags.astype(bool)][0]
            raise input_error(
                table, row, "in_service", f"must be True or False, got {tab.in_service.at[row]!r}"
            )
        on = tab.in_service.values.astype(bool) & np.isin(tab.bus.values, live_bus)
        return tab[on]

    eg = active("ext_grid")
    if len(eg):
        _numeric("ext_grid", eg, "vm_pu", positive=True)
        _numeric("ext_grid", eg, "va_degree")
    gen = active("gen")
    slack_gen = False
    if len(gen):
        _numeric("gen", gen, "p_mw")
        _numeric("gen", gen, "vm_pu", positive=True)
        if "scaling" in gen:
            _numeric("gen", gen, "scaling")
        lims = {
            c: _numeric("gen", gen, c, allow_nan=True) if c in gen else np.full(len(gen), np.nan)
            for c in ("min_q_mvar", "max_q_mvar")
        }
        bad = lims["min_q_mvar"] > lims["max_q_mvar"]
        if bad.any():
            row = gen.index[bad][0]
            raise input_error(
                "gen",
                row,
                "min_q_mvar",
                f"min_q_mvar = {lims['min_q_mvar'][bad][0]:g} MVAr is greater "
                f"than max_q_mvar = {lims['max_q_mvar'][bad][0]:g} MVAr",
            )
        if "slack" in gen:
            slack_gen = bool(gen.slack.fillna(False).astype(bool).any())
    return bool(len(eg)) or slack_gen
