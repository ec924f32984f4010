"""Island totals of the elements pandapower counts in ``res_bus``.

``res_island.p_load_mw`` / ``q_load_mvar`` sum the consumers (load, asymmetric_load, storage,
ward, motor; load sign), ``p_sgen_mw`` / ``q_sgen_mvar`` the static generators (sgen,
asymmetric_sgen; generator sign), each from the element's own ``res_*`` table.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from pp_islanded.sparse import group_sum

#: Elements counted in ``res_island.p_load_mw`` / ``q_load_mvar`` (load sign).
CONSUMERS = ("load", "asymmetric_load", "storage", "ward", "motor")
#: Elements counted in ``res_island.p_sgen_mw`` / ``q_sgen_mvar`` (generator sign).
GENERATORS = ("sgen", "asymmetric_sgen")


def island_totals(
    net, model, elements: tuple[str, ...], results: dict | None = None, tail: tuple = ()
) -> np.ndarray:
    """P + jQ [MW + j MVAr] of ``elements`` summed per island, from their ``res_*`` tables.

    Args:
        net: the solved net (``res_<element>`` written).
        model: the island model (its topology's ``bus_lookup`` and ``bus_island``).
        elements: element table names.
        results: ``{"res_<element>": {"p_mw": array, "q_mvar": array}}`` in the element
            tables' row order, used in place of the net's tables (the result writer
            computes them before it writes any table); elements missing there are read
            from the net.
        tail: the trailing step axis of ``results`` (``(S,)``: their arrays and the totals
            are rows x S; ``()``: one solve).
    """
    ni = model.n_island
    total = np.zeros((ni, *tail), dtype=complex)
    for element in elements:
        tab = net.get(element)
        if not isinstance(tab, pd.DataFrame) or not len(tab):
            continue
        given = (results or {}).get(f"res_{element}")
        if given is not None:
            p_all, q_all = given["p_mw"], given["q_mvar"]
        else:
            res = net.get(f"res_{element}")
            if not isinstance(res, pd.DataFrame) or "p_mw" not in res or "q_mvar" not in res:
                continue
            res = res.reindex(tab.index)
            p_all, q_all = res.p_mw.values.astype(float), res.q_mvar.values.astype(float)
            p_all, q_all = (a.reshape(len(a), *(1,) * len(tail)) for a in (p_all, q_all))
        lb = model.topology.bus_lookup[tab.bus.values.astype(np.int64)]
        live = (lb >= 0) & (lb < model.n_bus)
        isl = model.topology.bus_island[lb[live]]
        p = np.nan_to_num(p_all[live])
        q = np.nan_to_num(q_all[live])
        total = total + (group_sum(isl, p, ni) + 1j * group_sum(isl, q, ni))
    return total
