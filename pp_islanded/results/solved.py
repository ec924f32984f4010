"""Write a :class:`~pp_islanded.solution.Solution` into the net's ``res_*`` tables.

Goes through pandapower's own result extraction (``_extract_results``) so that ``res_bus``,
``res_line``, ``res_trafo``, ``res_load``, ... mean what pandapower users expect; branch
flows come from the frequency-scaled admittances. Then adds what pandapower does not know:
the droop units' injections in ``res_bus`` (like an sgen's), the frequency law of shunts in
``res_shunt``, and the tables ``res_droop``, ``res_island`` and ``res_droop_history``.
A recycled solve writes the same tables vectorised (:mod:`pp_islanded.results.writer`,
from :func:`solved_ppc` and
:func:`~pp_islanded.results.droop.droop_and_island_columns`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from pandapower.auxiliary import _clean_up, pandapowerNet
from pandapower.pypower.idx_brch import PF, PT, QF, QT
from pandapower.pypower.idx_bus import PD, QD, VA, VM
from pandapower.pypower.idx_gen import GEN_BUS, PG, QG
from pandapower.pypower.pfsoln import _update_p, _update_q
from pandapower.results import _copy_results_ppci_to_ppc, _extract_results, init_results
from pandapower.results_bus import _set_buses_out_of_service

from pp_islanded.model import IslandModel, frequency_factor
from pp_islanded.results.droop import (
    RES_DROOP_COLUMNS,
    RES_ISLAND_COLUMNS,
    droop_and_island_columns,
    droop_index_of,
    island_frame,
)
from pp_islanded.results.output_writer import island_element_table, nan_unsolved_steps
from pp_islanded.solution import Solution
from pp_islanded.virtual_impedance import terminal_power


def _empty(columns: dict) -> pd.DataFrame:
    """An empty result table with the given {column: dtype} (from numpy arrays: a pandas
    Series per column costs ~0.06 ms each, 1 ms per table, on every call)."""
    return pd.DataFrame(
        {c: np.empty(0, dtype=d) for c, d in columns.items()}, index=pd.Index([], dtype=np.int64)
    )


def clear_results(net: pandapowerNet) -> None:
    """Reset every result table a call writes (NaN rows, or empty) and set
    ``net.converged = False``.

    Run at the start of every call, so a failed call can never leave results of an earlier
    one behind.
    """
    net["converged"] = False
    nan_unsolved_steps(net)  # a time series step that fails logs NaN, not 0
    init_results(net, "pf")
    net["res_droop"] = _empty(RES_DROOP_COLUMNS)
    net["res_island"] = _empty(RES_ISLAND_COLUMNS)
    net["res_droop_history"] = pd.DataFrame()


def previous_state(net: pandapowerNet) -> dict | None:
    """Bus voltages and island frequencies of the previous call, for ``init="results"``."""
    if not net.get("converged", False) or len(net.get("res_island", [])) == 0:
        return None
    prev = {
        "res_bus": net.res_bus[["vm_pu", "va_degree"]].copy(),
        "f_island": net.res_island.f_hz.values.copy(),
    }
    res_droop = net.get("res_droop")
    if isinstance(res_droop, pd.DataFrame) and "vm_internal_pu" in res_droop:
        prev["internal"] = res_droop[["vm_internal_pu", "va_internal_degree"]].copy()
    return prev


def start_from_previous(model: IslandModel, prev: dict | None) -> dict | None:
    """Map a :func:`previous_state` onto the model's ppci buses and islands."""
    if prev is None:
        return None
    res = prev["res_bus"]
    lookup = model.topology.bus_lookup[res.index.values]
    ok = lookup < model.n_bus
    vm = np.full(model.n_bus, np.nan)
    va = np.full(model.n_bus, np.nan)
    vm[lookup[ok]] = res.vm_pu.values[ok]
    va[lookup[ok]] = np.deg2rad(res.va_degree.values[ok])
    vi = model.units.virtual
    if vi is not None and "internal" in prev:  # internal buses behind virtual impedances
        e = prev["internal"].reindex(model.units.index[vi.unit])
        vm[vi.bus] = e.vm_internal_pu.values
        va[vi.bus] = np.deg2rad(e.va_internal_degree.values)
    f = np.full(model.n_island, np.nan)
    n = min(len(f), len(prev["f_island"]))
    f[:n] = prev["f_island"][:n]
    return {"vm": vm, "va": va, "f_island": f}


@dataclass
class Solved:
    """A converged solution as the result writers need it (ppc: the result ppc with VM, VA,
    branch flows PF..QT and gen PG, QG; the droop units' injections [MW, MVAr] at their
    terminal and internal buses; ``unit_pos``: their buses' positions in ``net.bus``)."""

    model: IslandModel
    V: np.ndarray
    f: np.ndarray
    ppc: dict
    s_from: np.ndarray
    s_to: np.ndarray
    p_state: np.ndarray
    q_state: np.ndarray
    p_mw: np.ndarray
    q_mvar: np.ndarray
    p_int: np.ndarray
    q_int: np.ndarray
    p_grid: np.ndarray
    unit_pos: np.ndarray


def unit_powers(model: IslandModel, sol: Solution) -> tuple:
    """The droop units at the solution: the model with the solved secondary signals, the
    active sets and P, Q [pu] leaving the units' sources (the one evaluation every writer
    of results uses).

    Returns:
        (model, p_state, q_state, p, q): ``model`` shifted by ``sol.secondary_signal``
        where secondary control is on; the int8 limit states per unit (0: on the law).
    """
    if model.secondary.any:  # the units' set-points as shifted by the solved signals
        model = model.with_secondary_signal(sol.secondary_signal)
    nd = len(model.units.bus)
    p_state = sol.p_state if sol.p_state is not None else np.zeros(nd, dtype=np.int8)
    q_state = sol.q_state if sol.q_state is not None else np.zeros(nd, dtype=np.int8)
    vm = np.abs(sol.V)
    p, q = model.droop_injection(vm, sol.f_island, p_state, q_state, sol.p_fix, sol.q_fix)[:2]
    return model, p_state, q_state, p, q


def solved_ppc(
    net: pandapowerNet, model: IslandModel, sol: Solution, unit_pos: np.ndarray | None = None
) -> Solved:
    """The result ppc of ``sol`` and the droop units' injections (the model is never
    written; pandapower's out-of-service buses get NaN voltages, as ``_extract_results``;
    ``unit_pos``: the units' bus positions in ``net.bus`` where known)."""
    base = model.base_mva
    model, p_state, q_state, p_d, q_d = unit_powers(model, sol)
    ppci = _result_copy(model.ppci)
    V = sol.V
    f = sol.f_island
    ppci["bus"][:, VM] = np.abs(V)
    ppci["bus"][:, VA] = np.rad2deg(np.angle(V))
    s_from, s_to = model.branch_flows(V, f)
    ppci["branch"][:, PF] = s_from.real * base
    ppci["branch"][:, QF] = s_from.imag * base
    ppci["branch"][:, PT] = s_to.real * base
    ppci["branch"][:, QT] = s_to.imag * base
    ppci["success"] = True
    ppci["iterations"] = sol.iterations
    ppci["et"] = sol.elapsed_s
    Ybus = sol.extra.get("ybus")  # Newton's Y_bus at the solution's f, where it kept it
    if Ybus is None or Ybus.shape != (model.n_bus, model.n_bus):
        Ybus = model.ybus(f)
    ppci["internal"]["Ybus"] = Ybus
    p_grid = _gen_results(model, ppci, V, Ybus, f, p_d, q_d)
    ppc = _copy_results_ppci_to_ppc(ppci, _result_copy(model.ppc), "pf")
    _set_buses_out_of_service(ppc)
    # droop units, injected like an sgen, at the terminal bus (differs from the internal
    # source's with a virtual impedance)
    p_t, q_t = terminal_power(model, V, f, p_d, q_d)
    return Solved(
        model=model,
        V=V,
        f=f,
        ppc=ppc,
        s_from=s_from,
        s_to=s_to,
        p_state=p_state,
        q_state=q_state,
        p_mw=p_t * base,
        q_mvar=q_t * base,
        p_int=p_d * base,
        q_int=q_d * base,
        p_grid=p_grid,
        unit_pos=(
            pd.Index(net.bus.index).get_indexer(model.units.bus_pp)
            if unit_pos is None
            else unit_pos
        ),
    )


def shunt_q_at_f(
    model: IslandModel, ppci_bus: np.ndarray, q_nom: np.ndarray, f: np.ndarray
) -> np.ndarray:
    """Q [MVAr] of shunts drawing ``q_nom`` at f_nom (pandapower's result) at their island's
    frequency ``f`` [Hz] (:func:`~pp_islanded.model.frequency_factor`; ``ppci_bus``: their
    ppci buses, dead ones keep ``q_nom``). ``q_nom`` (shunts x S) with ``f`` (islands x S)
    give S steps at once."""
    live = ppci_bus < model.n_bus
    k = np.ones(np.shape(q_nom))
    k[live] = np.asarray(f)[model.topology.bus_island[ppci_bus[live]]] / model.f_nom
    k = np.where(q_nom != 0, k, 1.0)
    return q_nom * frequency_factor(-q_nom, k)


def load_draws(model: IslandModel, V: np.ndarray, f: np.ndarray):
    """(load rows, S [MVA]) of what the dependent loads (net.load_dependency) and the loads
    with a series R-L impedance share (load_z_model="series_rl") actually draw at their
    bus's |V| and their island's f (pandapower's res_load holds p0 or its ZIP model)."""
    vm = np.abs(V)
    for rows, draw_of in (
        (model.loads.dep_load, model.loads.dependent_loads),
        (model.loads.rl_load, model.loads.load_draw),
    ):
        if len(rows):
            yield rows, draw_of(vm, f) * model.base_mva


def write_results(net: pandapowerNet, model: IslandModel, sol: Solution) -> Solved:
    """Fill ``res_*`` of ``net`` from the converged solution ``sol``.

    Returns:
        The :class:`Solved` the tables were written from.
    """
    solved = solved_ppc(net, model, sol)
    model = solved.model
    V, f = solved.V, solved.f
    ppc = solved.ppc
    for element in ("ext_grid", "gen"):  # only elements at out-of-service buses: no lookup
        lookups = net["_pd2ppc_lookups"]
        if len(net[element]) and lookups.get(element) is None:
            lookups[element] = np.full(int(net[element].index.max()) + 1, -1, dtype=np.int64)
    net["_ppc"] = ppc
    _extract_results(net, ppc)
    _clean_up(net)

    # shunts: pandapower evaluates them at f_nom; apply each one's frequency law
    if len(net.shunt):
        ppci_bus = model.topology.bus_lookup[net.shunt.bus.values.astype(np.int64)]
        q_nom = net.res_shunt.q_mvar.values.astype(float)
        net.res_shunt["q_mvar"] = shunt_q_at_f(model, ppci_bus, q_nom, f)

    for rows, draw in load_draws(model, V, f):  # res_bus sums these
        net.res_load.iloc[rows, net.res_load.columns.get_loc("p_mw")] = draw.real
        net.res_load.iloc[rows, net.res_load.columns.get_loc("q_mvar")] = draw.imag

    res_bus_p, res_bus_q = _element_bus_sums(net)
    np.subtract.at(res_bus_p, solved.unit_pos, solved.p_mw)
    np.subtract.at(res_bus_q, solved.unit_pos, solved.q_mvar)
    net.res_bus["p_mw"] = res_bus_p
    net.res_bus["q_mvar"] = res_bus_q
    droop, island = droop_and_island_columns(net, solved)
    net["res_droop"] = pd.DataFrame(droop, index=droop_index_of(net))
    net["res_island"] = island_frame(island, model.n_island)
    net["island"] = island_element_table(net.res_island)  # OutputWriter's index source
    net["res_droop_history"] = sol.history
    net["converged"] = True
    return solved


#: Element tables summed into res_bus p/q (consumption sign), as pandapower does.
BUS_ELEMENTS = (
    ("load", 1.0),
    ("motor", 1.0),
    ("storage", 1.0),
    ("ward", 1.0),
    ("xward", 1.0),
    ("shunt", 1.0),
    ("asymmetric_load", 1.0),
    ("sgen", -1.0),
    ("asymmetric_sgen", -1.0),
    ("gen", -1.0),
    ("ext_grid", -1.0),
)


def _element_bus_sums(net) -> tuple[np.ndarray, np.ndarray]:
    """res_bus p/q [MW, MVAr] as the sum of the element results at each bus.

    pandapower sums these itself, but a voltage-dependent load at an unsupplied bus
    (NaN voltage) poisons its cumulative sums for other buses; unsupplied loads draw 0.
    """
    bus_pos = pd.Index(net.bus.index)
    p = np.zeros(len(bus_pos))
    q = np.zeros(len(bus_pos))
    if len(net.load):
        net.res_load[["p_mw", "q_mvar"]] = net.res_load[["p_mw", "q_mvar"]].fillna(0.0)
    for table, sign in BUS_ELEMENTS:
        res = net.get(f"res_{table}")
        if table not in net or not len(net[table]) or res is None or not len(res):
            continue
        pos = bus_pos.get_indexer(net[table].bus.values)
        np.add.at(p, pos, sign * np.nan_to_num(res.p_mw.values.astype(float)))
        if "q_mvar" in res:
            np.add.at(q, pos, sign * np.nan_to_num(res.q_mvar.values.astype(float)))
    return p, q


def _result_copy(ppx: dict) -> dict:
    """A copy of a ppc / ppci dict whose tables and internal dict results may be written to
    (the other entries are shared, read only)."""
    out = dict(ppx)
    for key in ("bus", "branch", "gen"):
        if key in out:
            out[key] = out[key].copy()
    if isinstance(out.get("internal"), dict):
        out["internal"] = dict(out["internal"])
    return out


def _gen_results(
    model: IslandModel,
    ppci: dict,
    V: np.ndarray,
    Ybus,
    f: np.ndarray,
    p_d: np.ndarray,
    q_d: np.ndarray,
) -> np.ndarray:
    """Fill ``PG``, ``QG`` of the ppci gen table (ext_grids, gens) from the solution.

    The gens' injection at their bus is what balances it, S_gen = V conj(Y(f) V) -
    S_load(|V|, f) - S_droop [pu]; pandapower's own ``_update_q`` / ``_update_p`` then split
    it among the gens at one bus as ``pandapower.runpp`` does (Q equally / by Q range, P of
    a slack bus to its ext_grid(s) after the PV gens' fixed P).

    Returns:
        The slack elements' P + jQ [MVA] summed per island (generator sign).
    """
    on = model.topology.gen_on
    if not len(on):
        return np.zeros(model.n_island, dtype=complex)
    s_res = model.bus_residual(V, f, p_d, q_d, Ybus)
    return split_gen_injection(model, ppci, ppci["gen"], s_res)


def split_gen_injection(model: IslandModel, ppci: dict, gen: np.ndarray, s_res) -> np.ndarray:
    """Fill ``PG``, ``QG`` of ``gen`` (the ppci gen table or a copy of it, written here)
    from the gens' injection ``s_res`` [pu per ppci bus] as ``pandapower.runpp`` splits
    it: pandapower's own ``_update_q`` / ``_update_p`` (Q equally / by Q range among the
    gens at one bus, P of a slack bus to its ext_grid(s) after the PV gens' fixed P).

    Returns:
        The slack elements' P + jQ [MVA] summed per island (generator sign).
    """
    ni, base = model.n_island, model.base_mva
    bus = ppci["bus"].copy()
    bus[:, PD] = 0.0  # s_res already holds the loads (with their V and f dependence)
    bus[:, QD] = 0.0
    gbus = model.topology.gen_bus
    _update_q(base, bus, gen, gbus, s_res[gbus], model.topology.gen_on)
    ref_gens = np.asarray(ppci["internal"]["ref_gens"], dtype=np.int64)
    _update_p(base, bus, gen, model.topology.slack_bus, gbus, s_res, ref_gens)
    s_ref = gen[ref_gens, PG] + 1j * gen[ref_gens, QG]
    isl = model.topology.bus_island[gen[ref_gens, GEN_BUS].real.astype(np.int64)]
    return np.bincount(isl, weights=s_ref.real, minlength=ni) + 1j * np.bincount(
        isl, weights=s_ref.imag, minlength=ni
    )
