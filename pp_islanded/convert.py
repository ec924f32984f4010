"""Turn the generators a pandapower net already has into droop units, and back.

:func:`convert_to_droop` replaces in-service ``sgen``, ``gen``, ``storage`` or ``ext_grid``
rows by ``net.droop`` units with the usual governor and AVR droop in percent of each
unit's rating, takes the elements out of service and records their origin in the droop
columns ``element`` and ``element_index`` (their former ``in_service`` in the small table
``net.droop_origin``). :func:`revert_droop` undoes it.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np
import pandas as pd
from pandapower.auxiliary import pandapowerNet

from pp_islanded.create import create_droops
from pp_islanded.exceptions import DroopInputError, input_error
from pp_islanded.results.output_writer import island_table_from_topology

#: Elements :func:`convert_to_droop` converts.
CONVERTIBLE = ("sgen", "gen", "storage", "ext_grid")

#: The table of the converted elements' former ``in_service`` (index: ``net.droop`` rows).
ORIGIN_TABLE = "droop_origin"


def _column(tab: pd.DataFrame, name: str, default: float = np.nan) -> np.ndarray:
    """``tab[name]`` as float (``default`` where the column is missing)."""
    if name not in tab:
        return np.full(len(tab), default)
    return pd.to_numeric(tab[name], errors="coerce").astype(float).values


def _per_element(value, n: int, name: str) -> np.ndarray:
    """A scalar or one value per element, as a float array of length ``n``."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        return np.full(n, float(arr))
    if arr.shape != (n,):
        raise DroopInputError(f"option '{name}': {arr.size} values for {n} elements", column=name)
    return arr


def _check_element(element) -> None:
    if element not in CONVERTIBLE:
        raise DroopInputError(
            f"option 'element': {element!r} cannot be converted; choose one of {CONVERTIBLE}",
            column="element",
        )


def _rows(net: pandapowerNet, element: str, index) -> pd.DataFrame:
    """The element rows to convert (index None: all in service at in-service buses)."""
    _check_element(element)
    tab = net[element]
    if index is None:
        live = net.bus.index[net.bus.in_service.values.astype(bool)]
        on = tab.in_service.values.astype(bool) & np.isin(tab.bus.values, live)
        return tab[on]
    index = pd.Index(np.atleast_1d(np.asarray(index)))
    missing = ~index.isin(tab.index)
    if missing.any():
        raise input_error(element, index[missing].tolist(), None, "no such row")
    if index.has_duplicates:
        raise input_error(element, index[index.duplicated()].tolist(), None, "given twice")
    return tab.loc[index]


def _setpoints(net: pandapowerNet, element: str, rows: pd.DataFrame):
    """(p_mw, q_mvar) [MW, MVAr] of the elements in generator sign (scaling applied) and
    the rows without a value of their own (an ext_grid without ``res_ext_grid.p_mw``)."""
    n = len(rows)
    scaling = np.nan_to_num(_column(rows, "scaling", 1.0), nan=1.0)
    if element == "ext_grid":
        res = net.get("res_ext_grid")
        p = np.full(n, np.nan)
        if isinstance(res, pd.DataFrame) and "p_mw" in res and len(res):
            p = pd.to_numeric(res.p_mw.reindex(rows.index), errors="coerce").to_numpy(float)
        missing = ~np.isfinite(p)
        return np.where(missing, 0.0, p), np.zeros(n), missing
    p = _column(rows, "p_mw", 0.0) * scaling
    q = np.zeros(n) if element == "gen" else _column(rows, "q_mvar", 0.0) * scaling
    if element == "storage":  # pandapower's storage is in load sign (charging > 0)
        p, q = -p, -q
    return p, q, np.zeros(n, dtype=bool)


def _limits(element: str, rows: pd.DataFrame) -> dict[str, np.ndarray]:
    """The droop limits [MW, MVAr, MVA] from the elements' own limit columns."""
    p_min, p_max = _column(rows, "min_p_mw"), _column(rows, "max_p_mw")
    q_min, q_max = _column(rows, "min_q_mvar"), _column(rows, "max_q_mvar")
    if element == "storage":  # load sign -> generator sign
        p_min, p_max, q_min, q_max = -p_max, -p_min, -q_max, -q_min
    return {
        "p_min_mw": p_min,
        "p_max_mw": p_max,
        "q_min_mvar": q_min,
        "q_max_mvar": q_max,
        "sn_mva": _column(rows, "sn_mva"),
    }


def convert_to_droop(
    net: pandapowerNet,
    element: str,
    index: Sequence[int] | int | None = None,
    p_droop_percent: float = 4.0,
    q_droop_percent: float = 4.0,
    sn_mva: float | Sequence[float] | None = None,
    f_ref_hz: float | Sequence[float] | None = None,
    vm_ref_pu: float | Sequence[float] | None = None,
    limits: bool = True,
) -> pd.Index:
    """Replace generators of a pandapower net by droop units (``net.droop``).

    Each converted element becomes one droop unit at its bus with the droop in percent of
    its rating S [MVA]: ``mp_hz_per_mw = p_droop_percent / 100 * net.f_hz / S`` and
    ``nq_pu_per_mvar = q_droop_percent / 100 / S`` (a 4 % droop: the unit's full rating
    moves f by 4 % of f_nom, its voltage by 0.04 pu). The rating S is ``sn_mva`` if given,
    else the element's ``sn_mva``, else its ``max_p_mw``, else ``|p_mw|``.

    Set-points (generator sign): ``p_ref_mw`` = the element's ``p_mw * scaling`` (a storage's
    load-sign values are negated; an ext_grid: its ``res_ext_grid.p_mw`` from a previous
    ``pandapower.runpp``, else 0), ``q_ref_mvar`` = ``q_mvar * scaling`` (gen, ext_grid: 0),
    ``f_ref_hz`` = ``net.f_hz`` and ``vm_ref_pu`` = the element's ``vm_pu`` (gen, ext_grid)
    or 1.0, unless given. ``limits=True`` copies ``max_p_mw``/``min_p_mw``,
    ``max_q_mvar``/``min_q_mvar`` (a storage's mirrored to generator sign) and the element's
    own ``sn_mva`` into the unit's limits (NaN: none). The elements are taken out of
    service; the droop rows name them in ``element`` and ``element_index``, and
    ``net.droop_origin`` (index: the droop rows) keeps their former ``in_service`` for
    :func:`revert_droop`.

    An ext_grid has no rating and its ``max_p_mw`` is often a placeholder (MATPOWER-based
    nets: e.g. 9999 MW), its ``p_mw`` is only known from a previous ``pandapower.runpp``:
    where the rating comes from ``max_p_mw`` or ``|p_mw|`` or ``p_ref_mw`` is 0 for want of
    ``res_ext_grid``, one ``UserWarning`` lists the rows and what was assumed.

    Args:
        net: the pandapower net (changed in place).
        element: ``"sgen"``, ``"gen"``, ``"storage"`` or ``"ext_grid"``.
        index: the rows to convert; None: every in-service row at an in-service bus.
        p_droop_percent: P-f droop [% of f_nom at the full rating], >= 0.
        q_droop_percent: Q-V droop [% of 1 pu at the full rating], >= 0.
        sn_mva: rating [MVA] for all (scalar) or each element; None: the rule above.
        f_ref_hz: frequency [Hz] at p_ref_mw (scalar or per element); None: ``net.f_hz``.
        vm_ref_pu: voltage [pu] at q_ref_mvar (scalar or per element); None: see above.
        limits: copy the elements' limits into the droop units.

    Returns:
        The indices of the new ``net.droop`` rows (one per element, in the given order).

    Raises:
        DroopInputError: unknown element or row, or an element without a rating > 0 (names
            the table, the row and ``sn_mva``); the net is then unchanged.
    """
    for name, value in (("p_droop_percent", p_droop_percent), ("q_droop_percent", q_droop_percent)):
        if not (np.isfinite(value) and value >= 0):
            raise DroopInputError(f"option '{name}': must be >= 0 %, got {value!r}", column=name)
    rows = _rows(net, element, index)
    n = len(rows)
    if n == 0:
        return pd.Index([], dtype=np.int64)
    p, q, no_p = _setpoints(net, element, rows)
    rating, source = _rating(rows, p, sn_mva)
    bad = ~(np.isfinite(rating) & (rating > 0))
    if bad.any():
        row = rows.index[bad][0]
        raise input_error(
            element,
            row,
            "sn_mva",
            f"no rating > 0 to derive the droop gains from (sn_mva, max_p_mw and |p_mw| "
            f"give {rating[bad][0]!r}); pass sn_mva=... to convert_to_droop",
        )
    if element == "ext_grid":
        _warn_assumed(rows.index, rating, source, no_p)
    f_nom = float(net.f_hz)
    if vm_ref_pu is None:
        vm = _column(rows, "vm_pu", 1.0) if element in ("gen", "ext_grid") else np.ones(n)
    else:
        vm = _per_element(vm_ref_pu, n, "vm_ref_pu")
    extra = _limits(element, rows) if limits else {}
    new = create_droops(
        net,
        rows.bus.values.astype(np.int64),
        p_droop_percent / 100.0 * f_nom / rating,
        q_droop_percent / 100.0 / rating,
        p_ref_mw=p,
        q_ref_mvar=q,
        f_ref_hz=f_nom if f_ref_hz is None else _per_element(f_ref_hz, n, "f_ref_hz"),
        vm_ref_pu=vm,
        name=rows.name.values if "name" in rows else None,
        element=np.full(n, element, dtype=object),
        element_index=rows.index.values.astype(np.int64),
        **extra,
    )
    _record_origin(net, new, rows.in_service.to_numpy(bool))
    net[element].loc[rows.index, "in_service"] = False
    return pd.Index(new)


def _rating(rows: pd.DataFrame, p: np.ndarray, sn_mva) -> tuple[np.ndarray, np.ndarray]:
    """The rating [MVA] per element and where it came from (``"sn_mva"``, ``"max_p_mw"``,
    ``"|p_mw|"``; ``"argument"``: ``sn_mva=`` given)."""
    n = len(rows)
    if sn_mva is not None:
        return _per_element(sn_mva, n, "sn_mva"), np.full(n, "argument", dtype=object)
    rating = _column(rows, "sn_mva")
    source = np.full(n, "sn_mva", dtype=object)
    for name, fallback in (("max_p_mw", np.abs(_column(rows, "max_p_mw"))), ("|p_mw|", np.abs(p))):
        usable = np.isfinite(rating) & (rating > 0)
        rating = np.where(usable, rating, fallback)
        source = np.where(usable, source, name)
    return rating, source


def _rows_text(index) -> str:
    """``row 3`` or ``rows 3, 4``."""
    rows = np.asarray(index).tolist()
    return f"row{'s' * (len(rows) > 1)} {', '.join(str(i) for i in rows)}"


def _warn_assumed(index: pd.Index, rating, source, no_p) -> None:
    """Say which placeholders an ext_grid conversion took (an ext_grid has no rating, and
    MATPOWER-derived nets fill max_p_mw with placeholders such as 9999 MW)."""
    said = []
    for name in ("max_p_mw", "|p_mw|"):
        mask = source == name
        if mask.any():
            values = ", ".join(f"{v:g}" for v in rating[mask])
            said.append(
                f"the rating sn_mva of {_rows_text(index[mask])} is its {name} ({values} MVA)"
            )
    if no_p.any():
        said.append(
            f"p_ref_mw = 0 for {_rows_text(index[no_p])}: no res_ext_grid.p_mw of a "
            f"previous pandapower.runpp"
        )
    if said:
        warnings.warn(
            f"convert_to_droop('ext_grid') assumed: {'; '.join(said)}. Pass sn_mva=... "
            f"(the units' rating) and run pandapower.runpp first, or set "
            f"net.droop.p_ref_mw afterwards",
            UserWarning,
            stacklevel=3,
        )


def _record_origin(net: pandapowerNet, droop_rows, in_service: np.ndarray) -> None:
    """Keep the converted elements' former ``in_service`` for :func:`revert_droop`."""
    new = pd.DataFrame({"in_service": in_service.astype(bool)}, index=pd.Index(droop_rows))
    old = net.get(ORIGIN_TABLE)
    if isinstance(old, pd.DataFrame) and len(old):
        new = pd.concat([old[~old.index.isin(new.index)], new])
    net[ORIGIN_TABLE] = new


def revert_droop(net: pandapowerNet, element: str | None = None) -> pd.Index:
    """Undo :func:`convert_to_droop`: the converted elements back, their droop units gone.

    Every ``net.droop`` row converted from an element (its ``element`` and
    ``element_index`` set), of ``element`` or of any kind, is removed with its
    ``res_droop`` row and its record in ``net.droop_origin`` (``net.island`` is rebuilt,
    as :func:`~pp_islanded.create_droops` does); the element gets back the
    ``in_service`` it had before the conversion (True where no record is left, e.g. a net
    saved before the record existed). A later ``pandapower.runpp`` then gives the original
    result. Units created directly (no ``element``) stay.

    Args:
        net: the pandapower net (changed in place).
        element: ``"sgen"``, ``"gen"``, ``"storage"`` or ``"ext_grid"``; None: all.

    Returns:
        The indices of the removed ``net.droop`` rows.

    Raises:
        DroopInputError: unknown element, or a unit whose element row is no longer in the
            net (names the droop row and ``element_index``); the net is then unchanged.
    """
    if element is not None:
        _check_element(element)
    droop = net.get("droop")
    if not isinstance(droop, pd.DataFrame) or "element" not in droop or not len(droop):
        return pd.Index([], dtype=np.int64)
    kinds = CONVERTIBLE if element is None else (element,)
    origin = droop["element_index"] if "element_index" in droop else pd.Series(pd.NA, droop.index)
    picked = droop.element.isin(kinds).to_numpy(bool) & origin.notna().to_numpy(bool)
    units = droop.index[picked]
    record = net.get(ORIGIN_TABLE)
    if not isinstance(record, pd.DataFrame) or "in_service" not in record:
        record = pd.DataFrame({"in_service": pd.Series(dtype=bool)})
    restore: dict[tuple[str, int], bool] = {}
    for d in units[::-1]:  # the first conversion of an element holds its original state
        kind, row = droop.element.at[d], int(origin.at[d])
        if row not in net[kind].index:
            raise input_error(
                "droop", d, "element_index", f"net.{kind} has no row {row} to put back"
            )
        restore[kind, row] = bool(record.in_service.get(d, True))
    for (kind, row), state in restore.items():
        net[kind].at[row, "in_service"] = state
    net["droop"] = droop.drop(units)
    res = net.get("res_droop")
    if isinstance(res, pd.DataFrame) and len(res):
        net["res_droop"] = res.drop(res.index.intersection(units))
    net["island"] = island_table_from_topology(net)  # as create_droops keeps it
    if ORIGIN_TABLE in net:
        left = record[~record.index.isin(units)]
        if len(left):
            net[ORIGIN_TABLE] = left
        else:
            del net[ORIGIN_TABLE]
    return pd.Index(units)
