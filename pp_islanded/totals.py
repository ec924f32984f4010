"""Island totals of the elements pandapower counts in ``res_bus``.

``res_island.p_load_mw`` / ``q_load_mvar`` sum the consumers (load, asymmetric_load, storage,
ward, motor; load sign), ``p_sgen_mw`` / ``q_sgen_mvar`` the static generators (sgen,
asymmetric_sgen; generator sign), each from the element's own ``res_*`` table.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

#: Elements counted in ``res_island.p_load_mw`` / ``q_load_mvar`` (load sign).
CONSUMERS = ("load", "asymmetric_load", "storage", "ward", "motor")
#: Elements counted in ``res_island.p_sgen_mw`` / ``q_sgen_mvar`` (generator sign).
GENERATORS = ("sgen", "asymmetric_sgen")


def island_totals(net, model, elements: tuple[str, ...]) -> np.ndarray:
    """P + jQ [MW + j MVAr] of ``elements`` summed per island, from their ``res_*`` tables.

    Args:
        net: the solved net (``res_<element>`` written).
        model: the island model (its topology's ``bus_lookup`` and ``bus_island``).
        elements: element table names.
    """
    ni = model.n_island
    total = np.zeros(ni, dtype=complex)
    for element in elements:
        tab, res = net.get(element), net.get(f"res_{element}")
        if not isinstance(tab, pd.DataFrame) or not len(tab) or not isinstance(res, pd.DataFrame):
            continue
        if "p_mw" not in res or "q_mvar" not in res:
            continue
        res = res.reindex(tab.index)
        lb = model.topology.bus_lookup[tab.bus.values.astype(np.int64)]
        live = (lb >= 0) & (lb < model.n_bus)
        isl = model.topology.bus_island[lb[live]]
        p = np.nan_to_num(res.p_mw.values.astype(float)[live])
        q = np.nan_to_num(res.q_mvar.values.astype(float)[live])
        total += np.bincount(isl, weights=p, minlength=ni) + 1j * np.bincount(
            isl, weights=q, minlength=ni
        )
    return total
