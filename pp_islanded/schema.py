"""The columns and dtypes of the tables the package adds to a net (``net.droop``,
``net.load_dependency``): one schema that ``create``, ``validate`` and the model all read.
"""

from __future__ import annotations

import pandas as pd

#: Columns of ``net.droop`` and their dtypes (the order is the table's column order).
DROOP_COLUMNS: dict[str, str] = {
    "name": "object",
    "bus": "uint32",
    "mp_hz_per_mw": "float64",
    "nq_pu_per_mvar": "float64",
    "p_ref_mw": "float64",
    "q_ref_mvar": "float64",
    "f_ref_hz": "float64",
    "vm_ref_pu": "float64",
    "in_service": "bool",
    "p_min_mw": "float64",
    "p_max_mw": "float64",
    "q_min_mvar": "float64",
    "q_max_mvar": "float64",
    "sn_mva": "float64",
    "r_virtual_ohm": "float64",
    "x_virtual_ohm": "float64",
    "participation": "float64",
    "element": "object",
    "element_index": "Int64",
}

#: Optional limit columns of ``net.droop`` (NaN = no limit). Nets saved before they existed
#: lack them; validation then reads them as NaN.
LIMIT_COLUMNS: tuple[str, ...] = ("p_min_mw", "p_max_mw", "q_min_mvar", "q_max_mvar", "sn_mva")

#: Optional virtual impedance columns of ``net.droop`` [ohm at the unit's bus vn_kv; the
#: reactance is given at net.f_hz and scales with f]; NaN or 0 (both) = no virtual impedance.
#: Nets saved before they existed lack them; validation then reads them as NaN.
VIRTUAL_IMPEDANCE_COLUMNS: tuple[str, ...] = ("r_virtual_ohm", "x_virtual_ohm")
#: Optional secondary-control columns of ``net.droop``: ``participation`` (float >= 0, the
#: unit's weight in its island's secondary frequency control, NaN = 1/mp_hz_per_mw, 0 = the
#: unit does not take part; see ``runpp_droop(secondary="frequency")``). Nets saved before
#: it existed lack it; it is then read as NaN.
SECONDARY_COLUMNS: tuple[str, ...] = ("participation",)
#: Optional origin columns of ``net.droop``: the pandapower element a unit was converted
#: from (``element``: "sgen", "gen", "storage" or "ext_grid"; ``element_index``: its row;
#: None/<NA> for units created directly; see :func:`pp_islanded.convert_to_droop`).
ORIGIN_COLUMNS: tuple[str, ...] = ("element", "element_index")


def empty_droop_table() -> pd.DataFrame:
    """An empty ``net.droop`` table with the package's columns and dtypes."""
    return pd.DataFrame({c: pd.Series(dtype=d) for c, d in DROOP_COLUMNS.items()})


#: Columns of ``net.load_dependency`` and their dtypes.
LOAD_DEPENDENCY_COLUMNS = {
    "load": "uint32",
    "vm_exponent_p": "float64",
    "vm_exponent_q": "float64",
    "kpf": "float64",
    "kqf": "float64",
    "in_service": "bool",
}


def empty_load_dependency_table() -> pd.DataFrame:
    """An empty ``net.load_dependency`` table with the package's columns and dtypes."""
    return pd.DataFrame({c: pd.Series(dtype=d) for c, d in LOAD_DEPENDENCY_COLUMNS.items()})
