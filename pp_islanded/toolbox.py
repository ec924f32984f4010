"""pandapower toolbox operations that keep ``net.droop`` consistent.

pandapower's toolbox functions that renumber, drop, select or merge buses update the bus
references of the element tables pandapower knows (``pandapower.toolbox.element_bus_tuples``)
but not ``net.droop``: after them its ``bus`` column is stale, or silently points at a
different bus. Call the functions of this module instead; each runs the pandapower
operation and keeps ``net.droop`` (and the ``res_droop`` / ``res_island`` results where they
still make sense) correct::

    import pp_islanded.toolbox as ptb
    lookup = ptb.create_continuous_bus_index(net)
    ptb.drop_buses(net, [4, 5])
    sub = ptb.select_subnet(net, [0, 1, 2, 3])
    merged = ptb.merge_nets(net_a, net_b)

Why wrappers and not pandapower's element registry: see the documentation (Getting
started, Toolbox).

Every function first checks that each droop unit refers to an existing bus and raises
:class:`~pp_islanded.exceptions.DroopInputError` (table ``droop``, the row, column ``bus``)
otherwise: mapping an already stale reference through a new bus numbering could turn it into
a valid-looking but wrong one.
"""

from __future__ import annotations

import copy
from collections.abc import Iterable, Mapping

import numpy as np
import pandapower.toolbox as pp_toolbox
import pandas as pd
from pandapower.auxiliary import pandapowerNet
from pandapower.groups import detach_from_groups

from pp_islanded.exceptions import input_error
from pp_islanded.run import runpp_droop
from pp_islanded.schema import DROOP_COLUMNS, empty_droop_table

__all__ = [
    "create_continuous_bus_index",
    "drop_buses",
    "merge_nets",
    "reindex_buses",
    "select_subnet",
]

#: Tables this package adds to a net (input and results); handled here, hidden from
#: pandapower's select/merge.
_PACKAGE_TABLES = ("droop", "res_droop", "res_island", "res_droop_history")


# ---------------------------------------------------------------------- helpers
def _has_droop(net: pandapowerNet) -> bool:
    return "droop" in net and isinstance(net["droop"], pd.DataFrame)


def _check_droop_buses(net: pandapowerNet, name: str = "droop") -> None:
    """Raise DroopInputError if a droop unit (in service or not) refers to a missing bus."""
    if not _has_droop(net) or not len(net["droop"]):
        return
    droop = net["droop"]
    if "bus" not in droop.columns:
        raise input_error(name, None, "bus", "required column is missing")
    buses = pd.to_numeric(droop.bus, errors="coerce").astype(float).values
    exists = np.isfinite(buses) & np.isin(buses, net.bus.index.values.astype(float))
    if not exists.all():
        row = droop.index[~exists][0]
        raise input_error(
            name,
            row,
            "bus",
            f"bus {droop.bus.at[row]!r} does not exist in "
            "net.bus (a stale reference; fix it before "
            "renumbering, dropping or merging buses)",
        )


def _mapped(values: Iterable, lookup: Mapping) -> np.ndarray:
    """``values`` mapped through ``lookup``; values without an entry are kept."""
    return np.array([lookup.get(int(v), int(v)) for v in values], dtype=np.int64)


def _with_droop_dtypes(table: pd.DataFrame) -> pd.DataFrame:
    """``table`` with the package's column order and dtypes (extra columns kept at the end;
    columns it lacks, e.g. of a net saved by an older version, are not added)."""
    order = [c for c in DROOP_COLUMNS if c in table.columns]
    table = table[order + [c for c in table.columns if c not in DROOP_COLUMNS]].copy()
    for column in order:
        try:
            table[column] = table[column].astype(DROOP_COLUMNS[column])
        except (TypeError, ValueError):  # leave a bad value for validation to name
            pass
    return table


def _without_package_tables(net: pandapowerNet) -> pandapowerNet:
    """A shallow copy of ``net`` without this package's tables (the DataFrames are shared:
    only pass it to pandapower functions that copy before they modify)."""
    return pandapowerNet({k: v for k, v in net.items() if k not in _PACKAGE_TABLES})


# ---------------------------------------------------------------------- renumbering
def reindex_buses(
    net: pandapowerNet, bus_lookup: dict[int, int], allow_duplicate_index: bool = False
) -> dict[int, int]:
    """``pandapower.toolbox.reindex_buses`` that also renumbers ``net.droop.bus``.

    Args:
        net: the net, changed in place.
        bus_lookup: old bus index -> new bus index. As in pandapower, buses missing from it
            keep their index and are added to it (identity).
        allow_duplicate_index: passed to pandapower.

    Returns:
        The completed lookup (pandapower's return value).

    Also maps ``net.res_island.ref_bus``. Raises DroopInputError (nothing changed) if a
    droop unit refers to a bus that does not exist.
    """
    _check_droop_buses(net)
    lookup = pp_toolbox.reindex_buses(net, bus_lookup, allow_duplicate_index=allow_duplicate_index)
    _map_droop_buses(net, lookup)
    return lookup


def create_continuous_bus_index(
    net: pandapowerNet, start: int = 0, store_old_index: bool = False
) -> dict[int, int]:
    """``pandapower.toolbox.create_continuous_bus_index`` that also renumbers
    ``net.droop.bus``.

    The buses are sorted by index and numbered ``start, start + 1, ...``.

    Args:
        net: the net, changed in place.
        start: the first new bus index.
        store_old_index: if True, pandapower keeps the old index in ``net.bus.old_index``.

    Returns:
        pandapower's mapping old bus index -> new bus index.

    Raises DroopInputError (nothing changed) if a droop unit refers to a bus that does not
    exist.
    """
    _check_droop_buses(net)
    lookup = pp_toolbox.create_continuous_bus_index(
        net, start=start, store_old_index=store_old_index
    )
    _map_droop_buses(net, lookup)
    return lookup


def _map_droop_buses(net: pandapowerNet, lookup: Mapping) -> None:
    if _has_droop(net) and len(net["droop"]):
        net["droop"]["bus"] = _mapped(net["droop"].bus.values, lookup).astype(DROOP_COLUMNS["bus"])
    res_island = net.get("res_island")
    if isinstance(res_island, pd.DataFrame) and len(res_island) and "ref_bus" in res_island:
        net["res_island"]["ref_bus"] = _mapped(res_island.ref_bus.values, lookup)


# ---------------------------------------------------------------------- dropping
def drop_buses(net: pandapowerNet, buses: Iterable[int], drop_elements: bool = True) -> None:
    """``pandapower.toolbox.drop_buses`` that also drops the droop units at those buses.

    Args:
        net: the net, changed in place.
        buses: indices of the buses to drop.
        drop_elements: as in pandapower: if True, the elements connected to the buses are
            dropped too, and so are the droop units at them (with their ``res_droop`` rows
            and group memberships). If False, like pandapower's elements, the droop units
            stay and refer to missing buses (``runpp_droop`` then refuses the net).

    Raises DroopInputError (nothing changed) if a droop unit already refers to a bus that
    does not exist.
    """
    buses = list(buses)
    if not len(buses):
        return
    _check_droop_buses(net)
    pp_toolbox.drop_buses(net, buses, drop_elements=drop_elements)
    if not drop_elements or not _has_droop(net) or not len(net["droop"]):
        return
    at = net["droop"].index[net["droop"].bus.isin(buses).values]
    if not len(at):
        return
    if "group" in net and len(net["group"]):
        detach_from_groups(net, "droop", at)
    net["droop"] = net["droop"].drop(at)
    res = net.get("res_droop")
    if isinstance(res, pd.DataFrame) and len(res):
        net["res_droop"] = res.drop(res.index.intersection(at))


# ---------------------------------------------------------------------- selecting
def select_subnet(
    net: pandapowerNet,
    buses: Iterable[int],
    include_switch_buses: bool = False,
    include_results: bool = False,
    keep_everything_else: bool = False,
) -> pandapowerNet:
    """``pandapower.toolbox.select_subnet`` whose subnet keeps the droop units at its buses.

    Args:
        net: the net (not changed).
        buses: the buses to keep.
        include_switch_buses, include_results, keep_everything_else: as in pandapower.

    Returns:
        The subnet. It always has a ``droop`` table: the rows of ``net.droop`` at the
        subnet's buses (index, columns and dtypes kept; empty if none). With
        ``include_results`` it also gets their ``res_droop`` rows (whose ``island`` column
        refers to the islands of ``net``); ``res_island`` and ``res_droop_history`` are
        not carried over (island numbers change): run ``runpp_droop`` on the subnet.

    (pandapower's own ``select_subnet`` drops ``net.droop`` without ``keep_everything_else``,
    copies it unchanged, with rows at missing buses, with it, and raises a KeyError with
    ``include_results`` on a solved net because ``res_droop`` has no ``droop`` table to
    follow.)
    """
    _check_droop_buses(net)
    sub = pp_toolbox.select_subnet(
        _without_package_tables(net),
        buses,
        include_switch_buses=include_switch_buses,
        include_results=include_results,
        keep_everything_else=keep_everything_else,
    )
    if _has_droop(net):
        droop = net["droop"]
        sub["droop"] = droop[droop.bus.isin(sub.bus.index).values].copy()
    else:
        sub["droop"] = empty_droop_table()
    res = net.get("res_droop")
    if include_results and isinstance(res, pd.DataFrame):
        sub["res_droop"] = res.loc[res.index.intersection(sub["droop"].index)].copy()
    return sub


# ---------------------------------------------------------------------- merging
def merge_nets(
    net1: pandapowerNet,
    net2: pandapowerNet,
    validate: bool = False,
    merge_results: bool = True,
    tol: float = 1e-9,
    std_prio_on_net1: bool = True,
    return_net2_reindex_lookup: bool = False,
    net2_reindex_log_level: str | None = "info",
    **runpp_kwargs,
) -> pandapowerNet | tuple[pandapowerNet, dict]:
    """``pandapower.toolbox.merge_nets`` that merges the droop tables too.

    The merged ``droop`` table holds net1's rows unchanged and then net2's rows with their
    buses mapped as pandapower maps net2's buses; net2 droop indices that exist in net1 are
    renumbered after the largest index (pandapower's rule for element indices).

    Args:
        net1, net2: the nets (not changed).
        validate: unlike pandapower (whose check runs ``pandapower.runpp``, which an islanded
            net without ext_grid fails), False by default; if True, ``runpp_droop`` is run
            on copies of net1, net2 and the merged net and the bus voltages and droop
            powers of the merged net must equal those of the inputs to ``tol`` (the merge
            puts no branch between the two nets, so every island keeps its solution).
        merge_results: as in pandapower (this package's result tables are never merged:
            the merged net has no ``res_droop``, ``res_island``, ``res_droop_history``).
        tol: tolerance of ``validate`` [pu, MW, MVAr].
        std_prio_on_net1, net2_reindex_log_level: as in pandapower.
        return_net2_reindex_lookup: if True, also return pandapower's dict of lookups
            (old -> new index of net2's elements per element type, e.g. ``"bus"``), with
            ``"droop"`` for renumbered droop units.
        **runpp_kwargs: passed to ``runpp_droop`` when ``validate``.

    Returns:
        The merged net, or ``(merged net, lookups)``.

    (pandapower's own ``merge_nets`` concatenates the droop tables but keeps net2's
    original bus numbers: where net2's buses were renumbered its units then sit at net1's
    buses of the same number, silently, and net2's islands have no droop unit.)
    """
    _check_droop_buses(net1)
    _check_droop_buses(net2)
    merged, lookups = pp_toolbox.merge_nets(
        _without_package_tables(net1),
        _without_package_tables(net2),
        validate=False,
        merge_results=merge_results,
        tol=tol,
        std_prio_on_net1=std_prio_on_net1,
        return_net2_reindex_lookup=True,
        net2_reindex_log_level=net2_reindex_log_level,
    )
    d1 = net1["droop"] if _has_droop(net1) else empty_droop_table()
    d2 = net2["droop"].copy() if _has_droop(net2) else empty_droop_table()
    if len(d2):
        d2["bus"] = _mapped(d2.bus.values, lookups.get("bus", {}))
        clash = d2.index.isin(d1.index)
        if clash.any():
            start = (
                int(
                    max(
                        d1.index.max(), d2.index[~clash].max() if (~clash).any() else d1.index.max()
                    )
                )
                + 1
            )
            old = d2.index[clash]
            lookups["droop"] = {int(o): start + i for i, o in enumerate(old)}
            d2.index = pd.Index(_mapped(d2.index.values, lookups["droop"]))
    parts = [t for t in (d1, d2) if len(t)]
    droop = pd.concat(parts, sort=False) if parts else empty_droop_table()
    merged["droop"] = _with_droop_dtypes(droop)
    if validate:
        _validate_merge(net1, net2, merged, lookups, tol, **runpp_kwargs)
    if return_net2_reindex_lookup:
        return merged, lookups
    return merged


def _validate_merge(
    net1: pandapowerNet,
    net2: pandapowerNet,
    merged: pandapowerNet,
    lookups: dict,
    tol: float,
    **runpp_kwargs,
) -> None:
    """Raise UserWarning (pandapower's exception for this check) if the merged net's
    islanded solution differs from the inputs'."""
    solved = []
    for net in (net1, net2):
        work = copy.deepcopy(net)
        runpp_droop(work, **runpp_kwargs)
        solved.append(work)
    check = copy.deepcopy(merged)
    runpp_droop(check, **runpp_kwargs)
    bus2 = _mapped(solved[1].bus.index.values, lookups.get("bus", {}))
    droop2 = _mapped(solved[1].droop.index.values, lookups.get("droop", {}))
    pairs = [
        (
            solved[0].bus.index.values,
            solved[0].res_bus,
            solved[0].droop.index.values,
            solved[0].res_droop,
        ),
        (bus2, solved[1].res_bus, droop2, solved[1].res_droop),
    ]
    dev = 0.0
    for bus, res_bus, droop, res_droop in pairs:
        for got, want in (
            (check.res_bus.vm_pu.loc[bus], res_bus.vm_pu),
            (check.res_droop.p_mw.loc[droop], res_droop.p_mw),
            (check.res_droop.q_mvar.loc[droop], res_droop.q_mvar),
        ):
            a, b = got.values.astype(float), want.values.astype(float)
            both_nan = np.isnan(a) & np.isnan(b)
            diff = np.where(both_nan, 0.0, np.abs(a - b))
            dev = max(dev, float(np.max(np.nan_to_num(diff, nan=np.inf), initial=0.0)))
    if dev > tol:
        raise UserWarning(f"Deviation in bus voltages or droop powers after merging: {dev:.3g}")
