"""The columns of ``res_droop`` and ``res_island``: what pandapower's result tables do not
hold (each unit's injection, limit states and internal source; each island's frequency,
totals and secondary control), from a :class:`~pp_islanded.results.Solved` solution or
the :class:`~pp_islanded.results.steps.Steps` of S solved steps (every column rows x S), for
the cold write (:mod:`pp_islanded.results.solved`) and the result writer
(:mod:`pp_islanded.results.writer`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pandas as pd
from pandapower.auxiliary import pandapowerNet

from pp_islanded.model import IslandModel
from pp_islanded.results.totals import CONSUMERS, GENERATORS, island_totals
from pp_islanded.sparse import group_sum

if TYPE_CHECKING:
    from pp_islanded.results.solved import Solved
    from pp_islanded.results.steps import Steps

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


def _rows(values: np.ndarray, tail: tuple) -> np.ndarray:
    """``values`` (one per row) against the trailing step axis ``tail`` (() or (S,))."""
    return np.asarray(values).reshape(np.shape(values)[:1] + (1,) * len(tail))


def unit_shift(solved: Solved | Steps) -> np.ndarray:
    """Each unit's secondary shift of its output [MW] (of the internal source's P, which its
    droop law sets, behind a virtual impedance); units (x S)."""
    model = solved.model
    if not model.secondary.any:
        return np.zeros(np.shape(solved.p_int))
    p, f, base = solved.p_int / model.base_mva, solved.f, model.base_mva
    if p.ndim == 1:
        return model.secondary_unit_shift(p, f) * base
    steps = [model.secondary_unit_shift(p[:, s], f[:, s]) for s in range(p.shape[1])]
    return np.stack(steps, axis=1) * base


def droop_columns(
    net: pandapowerNet, solved: Solved | Steps, droop_pos: np.ndarray | None = None
) -> dict[str, np.ndarray]:
    """The columns of ``res_droop`` (one row per ``net.droop`` row; ``droop_pos``: the units'
    rows in ``net.droop`` where known). ``solved``: one solve, or S steps (its arrays with a
    trailing step axis: the columns are rows x S)."""
    model = solved.model
    V = solved.V
    droop_index = droop_index_of(net)
    pos = droop_index.get_indexer(model.units.index) if droop_pos is None else droop_pos
    shape = (len(droop_index),) + np.shape(solved.p_mw)[1:]
    tail = shape[1:]
    columns = {
        "p_mw": np.zeros(shape),
        "q_mvar": np.zeros(shape),
        "vm_pu": np.full(shape, np.nan),
        "va_degree": np.full(shape, np.nan),
        "island": np.full(shape, -1, dtype=np.int64),
    }
    columns["p_mw"][pos] = solved.p_mw
    columns["q_mvar"][pos] = solved.q_mvar
    columns["vm_pu"][pos] = np.abs(V[model.units.term_bus])
    columns["va_degree"][pos] = np.rad2deg(np.angle(V[model.units.term_bus]))
    columns["island"][pos] = _rows(model.units.island, tail)
    for name, st, side in (
        ("at_p_min", solved.p_state, -1),
        ("at_p_max", solved.p_state, 1),
        ("at_q_min", solved.q_state, -1),
        ("at_q_max", solved.q_state, 1),
    ):
        columns[name] = np.zeros(shape, dtype=bool)
        columns[name][pos] = st == side
    # the internal source the droop laws act on (= the terminal without virtual impedance)
    for name, values in (
        ("p_internal_mw", solved.p_int),
        ("q_internal_mvar", solved.q_int),
        ("vm_internal_pu", np.abs(V[model.units.bus])),
        ("va_internal_degree", np.rad2deg(np.angle(V[model.units.bus]))),
    ):
        columns[name] = np.zeros(shape) if name.startswith(("p_", "q_")) else np.full(shape, np.nan)
        columns[name][pos] = values
    columns["p_shift_mw"] = np.zeros(shape)
    columns["p_shift_mw"][pos] = unit_shift(solved)
    return columns


def solved_island_columns(
    net: pandapowerNet, solved: Solved | Steps, results: dict | None = None
) -> dict[str, np.ndarray]:
    """The columns of ``res_island`` of ``solved`` (one solve, or S steps: rows x S);
    ``results``: element results for the island totals, as :func:`island_totals`."""
    model = solved.model
    s_loss = solved.s_from + solved.s_to
    if model.units.virtual is not None:  # the virtual impedances are the units', not the net's
        s_loss = s_loss.copy()
        s_loss[model.units.virtual.branch] = 0.0
    return island_columns(
        net,
        model,
        solved.f,
        solved.p_mw,
        solved.q_mvar,
        s_loss,
        unit_shift(solved),
        solved.p_grid,
        results,
    )


def droop_and_island_columns(
    net: pandapowerNet,
    solved: Solved | Steps,
    results: dict | None = None,
    droop_pos: np.ndarray | None = None,
) -> tuple[dict, dict]:
    """The columns of ``res_droop`` (:func:`droop_columns`) and ``res_island``
    (:func:`solved_island_columns`)."""
    return droop_columns(net, solved, droop_pos), solved_island_columns(net, solved, results)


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
    f: np.ndarray,
    p_d: np.ndarray,
    q_d: np.ndarray,
    s_loss: np.ndarray,
    shift: np.ndarray,
    s_grid: np.ndarray | None = None,
    results: dict | None = None,
) -> dict:
    """One row per energised island: frequency ``f`` [Hz], size, droop output, load,
    losses, the secondary control's target and shift (``shift`` [MW] per unit), and whether
    it is grid-connected with the exchange of its slack elements [MW, MVAr]. With a
    trailing step axis on ``f``, ``p_d``, ... (S steps) every column is islands x S."""
    ni = model.n_island
    tail = np.shape(f)[1:]
    if s_grid is None:
        s_grid = np.zeros((ni, *tail), dtype=complex)
    base = model.base_mva
    ref_pp = model.ppci_to_pp_bus()[model.topology.ref_bus]
    load_isl = island_totals(net, model, CONSUMERS, results, tail)
    sgen_isl = island_totals(net, model, GENERATORS, results, tail)
    pp_lookup = model.topology.bus_lookup[net.bus.index.values]
    n_bus = np.bincount(model.topology.bus_island[pp_lookup[pp_lookup < model.n_bus]], minlength=ni)
    uisl, bisl = model.units.island, model.topology.branch_island
    f_target = np.asarray(model.secondary.f_target, dtype=np.float64)

    def each(values):  # a per-island constant on every step
        return np.broadcast_to(_rows(values, tail), (ni, *tail))

    columns = {
        "f_hz": np.asarray(f, dtype=np.float64),
        "ref_bus": each(ref_pp.astype(np.int64)),
        "n_bus": each(n_bus.astype(np.int64)),
        "n_droop": each(np.bincount(uisl, minlength=ni).astype(np.int64)),
        "p_droop_mw": group_sum(uisl, p_d, ni),
        "q_droop_mvar": group_sum(uisl, q_d, ni),
        "p_load_mw": load_isl.real,
        "q_load_mvar": load_isl.imag,
        "p_sgen_mw": sgen_isl.real,
        "q_sgen_mvar": sgen_isl.imag,
        "p_loss_mw": group_sum(bisl, s_loss.real, ni) * base,
        "q_loss_mvar": group_sum(bisl, s_loss.imag, ni) * base,
        "f_target_hz": each(f_target),
        "p_shift_mw": group_sum(uisl, shift, ni),
        "restored": _rows(np.isfinite(f_target), tail)
        & (np.abs(f - _rows(f_target, tail)) <= RESTORED_TOL_HZ),
        "grid_connected": each(np.asarray(model.topology.grid, dtype=bool)),
        "p_grid_mw": s_grid.real,
        "q_grid_mvar": s_grid.imag,
    }
    return {c: np.asarray(v).astype(RES_ISLAND_COLUMNS[c], copy=True) for c, v in columns.items()}
