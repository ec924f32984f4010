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

from pp_islanded.ppc.islands import active_rows, bus_islands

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


def island_table_from_topology(net) -> pd.DataFrame:
    """``net.island`` before any solve: one row per island that holds an in-service droop
    unit (in the order of their first unit in ``net.droop``) or an ext_grid / slack gen,
    the numbering ``runpp_droop`` uses. ``ref_bus`` is the bus of the island's first unit
    or slack. Each converged solve rewrites the table from its result."""
    label = bus_islands(net)
    bus = net.bus.index.values.astype(np.int64)
    pos = pd.Series(np.arange(len(bus)), index=bus)
    sources = [active_rows(net, "droop").get("bus"), active_rows(net, "ext_grid").get("bus")]
    gen = active_rows(net, "gen")
    if "slack" in gen:
        sources.append(gen.bus[gen.slack.astype(bool)])
    src = np.concatenate([np.asarray(s, dtype=np.int64) for s in sources if s is not None])
    src = src[np.isin(src, bus)]
    lab = label.values[pos.reindex(src).values]
    src, lab = src[lab >= 0], lab[lab >= 0]  # sources on out-of-service buses hold nothing
    _, first = np.unique(lab, return_index=True)
    ref = src[np.sort(first)]
    return pd.DataFrame({"ref_bus": ref}, index=pd.RangeIndex(len(ref)))
