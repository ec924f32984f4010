"""The one island finder on a pandapower net's tables: which in-service buses the in-service
lines, transformers, impedances and closed bus-bus switches join, before any conversion
(``net.island`` before a solve, the diagnostic). The solve's own partition is the model's,
on pandapower's converted branches (:func:`pp_islanded.ppc.pd2ppc.connected_islands`).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from pandapower.auxiliary import pandapowerNet
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components


def active_rows(net: pandapowerNet, element: str) -> pd.DataFrame:
    """The in-service rows of ``net[element]`` (all rows without an in_service column)."""
    tab = net.get(element)
    if not isinstance(tab, pd.DataFrame) or not len(tab):
        return pd.DataFrame()
    return tab[tab.in_service.values.astype(bool)] if "in_service" in tab else tab


def _open(net: pandapowerNet, et: str) -> pd.DataFrame:
    """The open switches of kind ``et`` (``"l"``, ``"t"``, ``"t3"``)."""
    sw = net.get("switch")
    if not isinstance(sw, pd.DataFrame) or not len(sw):
        return pd.DataFrame(columns=["bus", "element"])
    return sw[(sw.et.values == et) & ~sw.closed.values.astype(bool)]


def _cut(tab: pd.DataFrame, open_sw: pd.DataFrame) -> pd.DataFrame:
    """``tab`` without the rows an open switch cuts."""
    if not len(tab) or not len(open_sw):
        return tab
    return tab[~tab.index.isin(open_sw.element.values)]


def _trafo3w_pairs(net: pandapowerNet) -> list[tuple]:
    """hv-mv, hv-lv and mv-lv of each in-service 3-winding transformer, without the sides
    an open switch cuts off."""
    t3w = active_rows(net, "trafo3w")
    if not len(t3w):
        return []
    open_sw = _open(net, "t3")
    cut = set(zip(open_sw.element.values.tolist(), open_sw.bus.values.tolist(), strict=True))
    out = []
    for a, b in (("hv_bus", "mv_bus"), ("hv_bus", "lv_bus"), ("mv_bus", "lv_bus")):
        fa, fb = t3w[a].values, t3w[b].values
        rows = zip(t3w.index, fa, fb, strict=True)
        keep = np.array([(i, x) not in cut and (i, y) not in cut for i, x, y in rows], bool)
        out.append((fa[keep], fb[keep]))
    return out


def branch_pairs(net: pandapowerNet) -> tuple[np.ndarray, np.ndarray]:
    """From/to pandapower buses of what joins buses: in-service lines and transformers not
    cut by an open switch, 3-winding transformers (less the sides cut off), impedances and
    closed bus-bus switches."""
    lines = _cut(active_rows(net, "line"), _open(net, "l"))
    trafo = _cut(active_rows(net, "trafo"), _open(net, "t"))
    imp = active_rows(net, "impedance")
    pairs = [
        (lines.get("from_bus"), lines.get("to_bus")),
        (trafo.get("hv_bus"), trafo.get("lv_bus")),
        (imp.get("from_bus"), imp.get("to_bus")),
        *_trafo3w_pairs(net),
    ]
    sw = net.get("switch")
    if isinstance(sw, pd.DataFrame) and len(sw):
        bb = sw[(sw.et.values == "b") & sw.closed.values.astype(bool)]
        pairs.append((bb.bus, bb.element))
    used = [(a, b) for a, b in pairs if a is not None and len(a)]
    empty = np.zeros(0, dtype=np.int64)
    if not used:
        return empty, empty
    f = np.concatenate([np.asarray(a, dtype=np.int64) for a, _ in used])
    t = np.concatenate([np.asarray(b, dtype=np.int64) for _, b in used])
    return f, t


def bus_islands(net: pandapowerNet) -> pd.Series:
    """The island of each bus (``net.bus`` index): a label 0.. per connected set of
    in-service buses, -1 for out-of-service buses.

    Returns:
        int64 labels indexed like ``net.bus``; islands are numbered in the order of their
        first bus in ``net.bus``.
    """
    bus = net.bus.index.values.astype(np.int64)
    live = net.bus.in_service.values.astype(bool)
    pos = pd.Series(np.arange(len(bus)), index=bus)
    f, t = branch_pairs(net)
    fi, ti = pos.reindex(f).values, pos.reindex(t).values
    keep = ~(np.isnan(fi) | np.isnan(ti))
    fi, ti = fi[keep].astype(np.int64), ti[keep].astype(np.int64)
    keep = live[fi] & live[ti]
    n = len(bus)
    graph = coo_matrix((np.ones(int(keep.sum())), (fi[keep], ti[keep])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    out = np.full(n, -1, dtype=np.int64)
    if live.any():  # renumber the live components by their first bus
        _, first, inverse = np.unique(label[live], return_index=True, return_inverse=True)
        order = np.argsort(np.argsort(first))
        out[live] = order[inverse]
    return pd.Series(out, index=net.bus.index, name="island")


def bus_sets(net: pandapowerNet) -> list[set]:
    """The islands of :func:`bus_islands` as sets of ``net.bus`` indices (in order)."""
    label = bus_islands(net)
    live = label[label.values >= 0]
    return [set(group.index.tolist()) for _, group in live.groupby(live.values, sort=True)]
