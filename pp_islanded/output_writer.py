"""pandapower's ``OutputWriter`` with ``run=runpp_droop``.

- ``OutputWriter.log_variable("res_island", "f_hz")`` without ``index=`` takes its columns
  from ``net.island`` (pandapower reads the index of ``net.<x>`` for ``res_<x>``; islands
  had no input table, hence ``KeyError: 'island'``). ``create_droop(s)`` writes
  ``net.island`` from the net's topology and every converged solve rewrites it (one row
  per island, ``ref_bus``).
- A step that does not converge is logged as NaN, not 0: pandapower initialises its
  result arrays with zeros and, on a failed step, writes NaN only into its "Parameters"
  table; the first ``runpp_droop`` call of a time series fills the arrays with NaN, so a
  step keeps NaN unless a converged solve logs it.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

_MARK = "_pp_islanded_nan_results"


def island_element_table(res_island: pd.DataFrame) -> pd.DataFrame:
    """``net.island``: one row per island of the last converged solve (``res_island``'s
    index), ``ref_bus`` its angle reference bus."""
    return pd.DataFrame({"ref_bus": res_island.ref_bus.values}, index=res_island.index.copy())


def nan_unsolved_steps(net) -> None:
    """Fill the result arrays of the net's pandapower ``OutputWriter`` with NaN once per
    time series run (a no-op without an OutputWriter), so that steps whose power flow
    fails stay NaN instead of pandapower's initial 0."""
    table = net.get("output_writer")
    if not isinstance(table, pd.DataFrame) or "object" not in table or not len(table):
        return
    writer = table.object.iloc[0]
    arrays = getattr(writer, "np_results", None)
    if not isinstance(arrays, dict) or getattr(writer, _MARK, None) == id(arrays):
        return
    for values in arrays.values():
        if isinstance(values, np.ndarray) and values.dtype.kind == "f":
            values.fill(np.nan)
    setattr(writer, _MARK, id(arrays))


def _active(net, element: str) -> pd.DataFrame:
    tab = net.get(element)
    if not isinstance(tab, pd.DataFrame) or not len(tab):
        return pd.DataFrame()
    return tab[tab.in_service.values.astype(bool)] if "in_service" in tab else tab


def _branch_pairs(net) -> tuple[np.ndarray, np.ndarray]:
    """From/to pandapower buses of the in-service branches that join buses: lines (unless
    an open line switch cuts them), transformers, impedances and closed bus-bus switches."""
    sw = net.switch if isinstance(net.get("switch"), pd.DataFrame) else pd.DataFrame()
    lines = _active(net, "line")
    if len(sw) and len(lines):
        cut = sw[(sw.et == "l") & ~sw.closed.astype(bool)].element.values
        lines = lines[~lines.index.isin(cut)]
    pairs = [(lines.get("from_bus"), lines.get("to_bus"))]
    trafo, t3w = _active(net, "trafo"), _active(net, "trafo3w")
    pairs += [(trafo.get("hv_bus"), trafo.get("lv_bus")), (t3w.get("hv_bus"), t3w.get("mv_bus"))]
    pairs += [(t3w.get("hv_bus"), t3w.get("lv_bus"))]
    imp = _active(net, "impedance")
    pairs.append((imp.get("from_bus"), imp.get("to_bus")))
    if len(sw):
        bb = sw[(sw.et == "b") & sw.closed.astype(bool)]
        pairs.append((bb.bus, bb.element))
    f = [np.asarray(a, dtype=np.int64) for a, b in pairs if a is not None and len(a)]
    t = [np.asarray(b, dtype=np.int64) for a, b in pairs if a is not None and len(a)]
    empty = np.zeros(0, dtype=np.int64)
    return (np.concatenate(f), np.concatenate(t)) if f else (empty, empty)


def island_table_from_topology(net) -> pd.DataFrame:
    """``net.island`` before any solve: one row per island that holds an in-service droop
    unit (in the order of their first unit in ``net.droop``) or an ext_grid / slack gen,
    the numbering ``runpp_droop`` uses. ``ref_bus`` is the bus of the island's first unit
    or slack. Each converged solve rewrites the table from its result."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    bus = net.bus.index.values.astype(np.int64)
    pos = pd.Series(np.arange(len(bus)), index=bus)
    f, t = _branch_pairs(net)
    keep = np.isin(f, bus) & np.isin(t, bus)
    fi, ti = pos.reindex(f[keep]).values, pos.reindex(t[keep]).values
    graph = coo_matrix((np.ones(len(fi)), (fi, ti)), shape=(len(bus), len(bus)))
    _, label = connected_components(graph, directed=False)
    sources = [_active(net, "droop").get("bus"), _active(net, "ext_grid").get("bus")]
    gen = _active(net, "gen")
    if "slack" in gen:
        sources.append(gen.bus[gen.slack.astype(bool)])
    src = np.concatenate([np.asarray(s, dtype=np.int64) for s in sources if s is not None])
    src = src[np.isin(src, bus)]
    _, first = np.unique(label[pos.reindex(src).values], return_index=True)
    ref = src[np.sort(first)]
    return pd.DataFrame({"ref_bus": ref}, index=pd.RangeIndex(len(ref)))
