"""pandapower's ``OutputWriter`` with ``run=runpp_droop``.

- ``OutputWriter.log_variable("res_island", "f_hz")`` without ``index=`` takes its columns
  from ``net.island`` (pandapower reads the index of ``net.<x>`` for ``res_<x>``; islands
  had no input table, hence ``KeyError: 'island'``). Every converged solve writes
  ``net.island`` (one row per island, ``ref_bus``), so solve once before creating the
  OutputWriter, or pass ``index=``.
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
