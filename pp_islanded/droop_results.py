"""The columns of ``res_droop`` and ``res_island``: what pandapower's result tables do not
hold (each unit's injection, limit states and internal source; each island's frequency,
totals and secondary control), from a :class:`~pp_islanded.results.Solved` solution, for
both result writers (:mod:`pp_islanded.results`, :mod:`pp_islanded.result_writer`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pandas as pd
from pandapower.auxiliary import pandapowerNet

from pp_islanded.model import IslandModel
from pp_islanded.solution import Solution
from pp_islanded.totals import CONSUMERS, GENERATORS, island_totals

if TYPE_CHECKING:
    from pp_islanded.results import Solved

RES_DROOP_COLUMNS = {
    "p_mw": "float64",
    "q_mvar": "float64",
    "vm_pu": "float64",
    "va_degree": "float64",
    "island": "int64",
    "at_p_min": "bool",
    "at_p_max": "bool",
    "at_q_min": "bool",
    "at_q_max": "bool",
    "p_internal_mw": "float64",
    "q_internal_mvar": "float64",
    "vm_internal_pu": "float64",
    "va_internal_degree": "float64",
    "p_shift_mw": "float64",
}
RES_ISLAND_COLUMNS = {
    "f_hz": "float64",
    "ref_bus": "int64",
    "n_bus": "int64",
    "n_droop": "int64",
    "p_droop_mw": "float64",
    "q_droop_mvar": "float64",
    "p_load_mw": "float64",
    "q_load_mvar": "float64",
    "p_sgen_mw": "float64",
    "q_sgen_mvar": "float64",
    "p_loss_mw": "float64",
    "q_loss_mvar": "float64",
    "f_target_hz": "float64",
    "p_shift_mw": "float64",
    "restored": "bool",
    "grid_connected": "bool",
    "p_grid_mw": "float64",
    "q_grid_mvar": "float64",
}

#: |f - f_target| [Hz] below which an island counts as restored (``res_island.restored``).
RESTORED_TOL_HZ = 1e-9


def droop_index_of(net: pandapowerNet) -> pd.Index:
    """The index of ``res_droop``: ``net.droop``'s (empty without a droop table)."""
    droop = net.get("droop")
    return droop.index if isinstance(droop, pd.DataFrame) else pd.Index([], dtype=np.int64)


def droop_and_island_columns(
    net: pandapowerNet,
    solved: Solved,
    sol: Solution,
    results: dict | None = None,
    droop_pos: np.ndarray | None = None,
) -> tuple[dict, dict]:
    """The columns of ``res_droop`` (one row per ``net.droop`` row) and ``res_island``
    (``results``: element results for the island totals, as :func:`island_totals`;
    ``droop_pos``: the units' rows in ``net.droop`` where known)."""
    model = solved.model
    V = solved.V
    base = model.base_mva
    nd = len(model.units.bus)
    droop_index = droop_index_of(net)
    pos = droop_index.get_indexer(model.units.index) if droop_pos is None else droop_pos
    n = len(droop_index)
    columns = {
        "p_mw": np.zeros(n),
        "q_mvar": np.zeros(n),
        "vm_pu": np.full(n, np.nan),
        "va_degree": np.full(n, np.nan),
        "island": np.full(n, -1, dtype=np.int64),
    }
    columns["p_mw"][pos] = solved.p_mw
    columns["q_mvar"][pos] = solved.q_mvar
    columns["vm_pu"][pos] = np.abs(V[model.units.term_bus])
    columns["va_degree"][pos] = np.rad2deg(np.angle(V[model.units.term_bus]))
    columns["island"][pos] = model.units.island
    for name, st, side in (
        ("at_p_min", solved.p_state, -1),
        ("at_p_max", solved.p_state, 1),
        ("at_q_min", solved.q_state, -1),
        ("at_q_max", solved.q_state, 1),
    ):
        columns[name] = np.zeros(n, dtype=bool)
        columns[name][pos] = st == side
    # the internal source the droop laws act on (= the terminal without virtual impedance)
    for name, values in (
        ("p_internal_mw", solved.p_int),
        ("q_internal_mvar", solved.q_int),
        ("vm_internal_pu", np.abs(V[model.units.bus])),
        ("va_internal_degree", np.rad2deg(np.angle(V[model.units.bus]))),
    ):
        columns[name] = np.zeros(n) if name.startswith(("p_", "q_")) else np.full(n, np.nan)
        columns[name][pos] = values
    # secondary frequency control: each unit's shift of its output [MW] (of the internal
    # source's P, which its droop law sets, behind a virtual impedance)
    shift = (
        model.secondary_unit_shift(solved.p_int / base, solved.f) * base
        if model.secondary.any
        else np.zeros(nd)
    )
    columns["p_shift_mw"] = np.zeros(n)
    columns["p_shift_mw"][pos] = shift
    s_loss = solved.s_from + solved.s_to
    if model.units.virtual is not None:  # the virtual impedances are the units', not the net's
        s_loss = s_loss.copy()
        s_loss[model.units.virtual.branch] = 0.0
    island = island_columns(
        net, model, sol, solved.p_mw, solved.q_mvar, s_loss, shift, solved.p_grid, results
    )
    return columns, island


def island_frame(columns: dict, n_island: int) -> pd.DataFrame:
    """``res_island`` from :func:`island_columns` (index ``island``, the dtypes of
    :data:`RES_ISLAND_COLUMNS`)."""
    table = pd.DataFrame(columns, index=pd.RangeIndex(n_island, name="island"))
    # cast only the columns whose dtype differs (astype of every column costs ~0.03 ms each)
    dtypes = table.dtypes
    cast = {c: d for c, d in RES_ISLAND_COLUMNS.items() if str(dtypes[c]) != d}
    return table.astype(cast) if cast else table


def island_columns(
    net: pandapowerNet,
    model: IslandModel,
    sol: Solution,
    p_d: np.ndarray,
    q_d: np.ndarray,
    s_loss: np.ndarray,
    shift: np.ndarray,
    s_grid: np.ndarray | None = None,
    results: dict | None = None,
) -> dict:
    """One row per energised island: frequency, size, droop output, load, losses, the
    secondary control's target and shift (``shift`` [MW] per unit), and whether it is
    grid-connected with the exchange of its slack elements [MW, MVAr]."""
    if s_grid is None:
        s_grid = np.zeros(model.n_island, dtype=complex)
    ni = model.n_island
    base = model.base_mva
    ref_pp = model.ppci_to_pp_bus()[model.topology.ref_bus]
    load_isl = island_totals(net, model, CONSUMERS, results)
    sgen_isl = island_totals(net, model, GENERATORS, results)
    pp_lookup = model.topology.bus_lookup[net.bus.index.values]
    n_bus = np.bincount(model.topology.bus_island[pp_lookup[pp_lookup < model.n_bus]], minlength=ni)
    columns = {
        "f_hz": np.asarray(sol.f_island, dtype=np.float64),
        "ref_bus": ref_pp.astype(np.int64),
        "n_bus": n_bus.astype(np.int64),
        "n_droop": np.bincount(model.units.island, minlength=ni).astype(np.int64),
        "p_droop_mw": np.bincount(model.units.island, weights=p_d, minlength=ni),
        "q_droop_mvar": np.bincount(model.units.island, weights=q_d, minlength=ni),
        "p_load_mw": load_isl.real,
        "q_load_mvar": load_isl.imag,
        "p_sgen_mw": sgen_isl.real,
        "q_sgen_mvar": sgen_isl.imag,
        "p_loss_mw": np.bincount(model.topology.branch_island, weights=s_loss.real, minlength=ni)
        * base,
        "q_loss_mvar": np.bincount(model.topology.branch_island, weights=s_loss.imag, minlength=ni)
        * base,
        "f_target_hz": np.asarray(model.secondary.f_target, dtype=np.float64),
        "p_shift_mw": np.bincount(model.units.island, weights=shift, minlength=ni),
        "restored": np.isfinite(model.secondary.f_target)
        & (np.abs(sol.f_island - model.secondary.f_target) <= RESTORED_TOL_HZ),
        "grid_connected": np.asarray(model.topology.grid, dtype=bool),
        "p_grid_mw": s_grid.real,
        "q_grid_mvar": s_grid.imag,
    }
    return {c: np.asarray(v).astype(RES_ISLAND_COLUMNS[c], copy=False) for c, v in columns.items()}
