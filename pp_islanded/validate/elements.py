"""Validation of the grid element tables: unique indices, bus references, the numeric
columns the model reads, line lengths and zero-impedance branches.

Runs on every :func:`~pp_islanded.runpp_droop` call (a time series calls it per step), so
the happy path is a few vectorised numpy tests per column: float columns are tested with
``np.isfinite`` on their values, object columns are converted only when they are not float.
Each failure raises a :class:`~pp_islanded.exceptions.DroopInputError` naming table, row
and column.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from pp_islanded.exceptions import input_error

#: Tables whose row index must be unique (besides ``bus`` and ``droop``).
INDEXED_TABLES = (
    "load",
    "sgen",
    "storage",
    "gen",
    "ext_grid",
    "shunt",
    "ward",
    "xward",
    "motor",
    "asymmetric_load",
    "asymmetric_sgen",
    "line",
    "trafo",
    "trafo3w",
    "impedance",
    "switch",
    "dcline",
)

#: The columns of each table that name a bus.
BUS_COLUMNS = {
    "line": ("from_bus", "to_bus"),
    "impedance": ("from_bus", "to_bus"),
    "dcline": ("from_bus", "to_bus"),
    "trafo": ("hv_bus", "lv_bus"),
    "trafo3w": ("hv_bus", "mv_bus", "lv_bus"),
    "switch": ("bus",),
    **{
        t: ("bus",)
        for t in INDEXED_TABLES
        if t not in ("line", "impedance", "dcline", "trafo", "trafo3w", "switch")
    },
}

#: The numeric columns the model reads, per table, with their rule: "finite" (any finite
#: number), "nonneg" (finite >= 0), "positive" (finite > 0), "positive_or_nan" (finite > 0
#: or NaN: not given). Missing columns are skipped (pandapower's defaults apply).
NUMERIC_COLUMNS = {
    "load": (("p_mw", "finite"), ("q_mvar", "finite"), ("scaling", "finite")),
    "sgen": (("p_mw", "finite"), ("q_mvar", "finite"), ("scaling", "finite")),
    "storage": (("p_mw", "finite"), ("q_mvar", "finite"), ("scaling", "finite")),
    "shunt": (("p_mw", "finite"), ("q_mvar", "finite"), ("vn_kv", "positive_or_nan")),
    "ward": (
        ("ps_mw", "finite"),
        ("qs_mvar", "finite"),
        ("pz_mw", "finite"),
        ("qz_mvar", "finite"),
    ),
    "line": (
        ("length_km", "positive"),
        ("r_ohm_per_km", "nonneg"),
        ("x_ohm_per_km", "finite"),
        ("c_nf_per_km", "finite"),
        ("g_us_per_km", "finite"),
        ("parallel", "positive"),
    ),
    "trafo": (
        ("sn_mva", "positive"),
        ("vn_hv_kv", "positive"),
        ("vn_lv_kv", "positive"),
        ("vk_percent", "positive"),
        ("vkr_percent", "nonneg"),
        ("pfe_kw", "finite"),
        ("i0_percent", "finite"),
        ("shift_degree", "finite"),
        ("parallel", "positive"),
    ),
    "trafo3w": tuple(
        (f"{c}_{w}_{u}", rule)
        for w in ("hv", "mv", "lv")
        for c, u, rule in (("sn", "mva", "positive"), ("vn", "kv", "positive"))
    )
    + tuple(
        (f"{c}_{w}_percent", rule)
        for w in ("hv", "mv", "lv")
        for c, rule in (("vk", "positive"), ("vkr", "nonneg"))
    ),
    "impedance": (
        ("rft_pu", "finite"),
        ("xft_pu", "finite"),
        ("rtf_pu", "finite"),
        ("xtf_pu", "finite"),
        ("sn_mva", "positive"),
    ),
}

#: Tables whose rows are all checked: pandapower sums every row's injection times its
#: in_service flag (a NaN of an out-of-service load is NaN at its bus); the branch tables'
#: out-of-service rows are dropped unread, so only their in-service rows are checked.
ALL_ROWS = frozenset({"load", "sgen", "storage", "shunt", "ward"})

_WHAT = {
    "finite": "a finite number",
    "nonneg": "a finite number >= 0",
    "positive": "a finite number > 0",
    "positive_or_nan": "a finite number > 0 or NaN",
}


def check_unique_index(net, table: str) -> None:
    """The row index of ``net[table]`` must be unique (pandapower looks rows up by it)."""
    tab = net.get(table)
    if isinstance(tab, pd.DataFrame) and len(tab) and not tab.index.is_unique:
        dup = tab.index[tab.index.duplicated()][0]
        raise input_error(table, dup, None, "duplicate row index")


def check_bus_references(net, table: str) -> None:
    """Every bus column of ``net[table]`` names an existing bus (every row: pandapower
    looks up out-of-service rows too); a bus-bus switch's ``element`` as well."""
    tab = net.get(table)
    if not isinstance(tab, pd.DataFrame) or not len(tab):
        return
    bus_index = net.bus.index
    for column in BUS_COLUMNS[table]:
        if column in tab:
            _check_bus_column(table, tab, column, tab[column].values, bus_index)
    if table == "switch" and "et" in tab and "element" in tab:
        bb = tab.et.values == "b"
        if bb.any():
            _check_bus_column(table, tab[bb], "element", tab.element.values[bb], bus_index)


def _missing(values: np.ndarray, bus_index: pd.Index) -> np.ndarray:
    """Mask of ``values`` that are not in ``bus_index`` (a binary search where the index
    is sorted, as pandapower's usually is: cheaper than ``np.isin``)."""
    if not bus_index.is_monotonic_increasing:
        return ~np.isin(values, bus_index.values)
    idx = bus_index.values
    pos = np.minimum(np.searchsorted(idx, values), len(idx) - 1)
    return idx[pos] != values if len(idx) else np.ones(len(values), dtype=bool)


def _check_bus_column(table: str, tab, column: str, values, bus_index: pd.Index) -> None:
    if values.dtype.kind not in "iu":
        num = pd.to_numeric(pd.Series(values), errors="coerce").values.astype(float)
        bad = ~np.isfinite(num) | (num % 1 != 0)
        if bad.any():
            row = tab.index[bad][0]
            raise input_error(
                table, row, column, f"must be an integer bus index, got {values[bad][0]!r}"
            )
        values = num.astype(np.int64)
    missing = _missing(values, bus_index)
    if missing.any():
        i = int(np.flatnonzero(missing)[0])
        raise input_error(
            table, tab.index[i], column, f"bus {int(values[i])} does not exist in net.bus"
        )


def _in_service(tab: pd.DataFrame, rows: np.ndarray) -> np.ndarray:
    """``rows`` (bool mask) restricted to the in-service rows of ``tab``."""
    if "in_service" not in tab:
        return rows
    return rows & tab.in_service.values.astype(bool)


def _column_values(tab: pd.DataFrame, column: str) -> tuple[np.ndarray, np.ndarray]:
    """(values as float, bad: anything but a real number) of a column. Numeric dtypes are
    read as they are; in an object column text (also "0.1": pandapower computes with the
    values as stored), booleans and None are bad."""
    raw = tab[column].values
    if raw.dtype.kind in "fiu":
        return raw.astype(float, copy=False), np.zeros(len(raw), dtype=bool)
    series = tab[column]
    real = series.map(
        lambda v: (
            isinstance(v, (int, float, np.integer, np.floating))
            and not isinstance(v, (bool, np.bool_))
        )
    ).values.astype(bool)
    num = pd.to_numeric(series.where(real), errors="coerce").astype(float).values
    return num, ~real


def check_numeric_columns(net, table: str) -> None:
    """The numeric columns of ``net[table]`` that the model reads (:data:`NUMERIC_COLUMNS`)
    follow their rule in every row (:data:`ALL_ROWS`) or every in-service row."""
    tab = net.get(table)
    if not isinstance(tab, pd.DataFrame) or not len(tab):
        return
    for column, rule in NUMERIC_COLUMNS[table]:
        if column not in tab:
            continue
        values, bad = _column_values(tab, column)
        finite = np.isfinite(values)
        bad = bad | (~finite if rule != "positive_or_nan" else np.isinf(values))
        if rule in ("positive", "positive_or_nan"):
            bad |= finite & (values <= 0)
        elif rule == "nonneg":
            bad |= finite & (values < 0)
        if not bad.any():
            continue
        if table not in ALL_ROWS:
            bad = _in_service(tab, bad)
        if bad.any():
            row = tab.index[bad][0]
            got = tab[column].at[row]
            raise input_error(table, row, column, f"must be {_WHAT[rule]}, got {got!r}")


def check_zero_impedance(net, table: str) -> None:
    """No in-service line with r = x = 0 and no in-service impedance with rft = xft = 0
    or rtf = xtf = 0: a branch without impedance has no admittance (pandapower cannot
    solve it either); a closed bus-bus switch joins two buses without one."""
    tab = net.get(table)
    if not isinstance(tab, pd.DataFrame) or not len(tab):
        return
    if table == "line":
        pairs = (("r_ohm_per_km", "x_ohm_per_km"),)
    else:
        pairs = (("rft_pu", "xft_pu"), ("rtf_pu", "xtf_pu"))
    for r_col, x_col in pairs:
        if r_col not in tab or x_col not in tab:
            continue
        zero = (tab[r_col].values == 0) & (tab[x_col].values == 0)
        zero = _in_service(tab, zero) if zero.any() else zero
        if zero.any():
            raise input_error(
                table,
                tab.index[zero][0],
                x_col,
                f"{r_col} = {x_col} = 0: a branch without impedance cannot be solved (no "
                "admittance); join the two buses with a closed bus-bus switch "
                "(pp.create_switch(net, from_bus, to_bus, et='b')) or give it an impedance",
            )


def element_checks() -> list[tuple[str, object]]:
    """The element checks in the order :func:`validate_elements` runs them, as
    ``(name, check(net))`` pairs; each is independent of the others (the diagnostic runs
    them one by one to collect every refusal)."""
    checks: list[tuple[str, object]] = [("bus index", lambda net: check_unique_index(net, "bus"))]
    for table in INDEXED_TABLES:
        checks.append((f"{table} index", lambda net, t=table: check_unique_index(net, t)))
    for table in BUS_COLUMNS:
        checks.append((f"{table} buses", lambda net, t=table: check_bus_references(net, t)))
    for table in NUMERIC_COLUMNS:
        checks.append((f"{table} values", lambda net, t=table: check_numeric_columns(net, t)))
    for table in ("line", "impedance"):
        checks.append((f"{table} impedance", lambda net, t=table: check_zero_impedance(net, t)))
    return checks


#: :func:`element_checks`, built once.
ELEMENT_CHECKS = element_checks()


def validate_elements(net) -> None:
    """Check the grid element tables (unique indices, bus references, numeric columns,
    line lengths, zero-impedance branches).

    Raises:
        DroopInputError: naming the table, row and column of the first problem.
    """
    for _, check in ELEMENT_CHECKS:
        check(net)
