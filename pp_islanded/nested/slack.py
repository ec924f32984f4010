"""Where each island's temporary slack sits, and the search interval of its voltage."""

from __future__ import annotations

import warnings

import numpy as np
import pandapower as pp
from pandapower.auxiliary import pandapowerNet

from pp_islanded.model import IslandModel
from pp_islanded.validate.nested import (
    check_search_bound,
    check_search_interval,
    check_slack_bus,
    check_slack_bus_count,
    check_slack_island_unique,
    check_voltage_holding,
)

#: Half-width [pu] added below min(vm_ref) and above max(vm_ref) for the default V_sb
#: search interval (the study's [0.8, 1.2] pu for vm_ref = 1).
VM_SEARCH_MARGIN_PU = 0.2

#: Largest first step of V_sb [pu]; later steps may grow to twice the previous one.
FIRST_STEP_PU = 0.05


def voltage_holding_units(model: IslandModel) -> tuple[np.ndarray, np.ndarray]:
    """The voltage-holding units (nq = 0) and their islands, for the nested method.

    It places each island's slack at the bus of its nq = 0 unit with V_sb = vm_ref (no
    bisection) and gives the slack's Q to that unit, so it supports one such unit per island
    and no Q limits on it (``q_min_mvar``, ``q_max_mvar``, ``sn_mva``): refused otherwise.
    In a grid-connected island (not returned here) each such unit is a pandapower gen at
    vm_ref on the working copy, whose Q goes to the unit (any number per island).
    """
    all_units = np.flatnonzero(model.units.vfix)
    units = all_units[~model.topology.grid[model.units.island[all_units]]]  # grid islands: as a gen
    isl = model.units.island[units]
    _, first = np.unique(isl, return_index=True)
    lim = model.units.limits
    limited = (
        np.isfinite(lim.q_min[all_units])
        | np.isfinite(lim.q_max[all_units])
        | np.isfinite(lim.sn[all_units])
    )
    check_voltage_holding(model.units.index, units, first, all_units, limited)
    return units, isl


def slack_buses(net: pandapowerNet, model: IslandModel, slack_bus) -> np.ndarray:
    """The pandapower bus of each island's temporary slack (validated); in a
    grid-connected island the bus of its (first) ext_grid / slack gen, which is the slack."""
    ref_pp = model.ppci_to_pp_bus()[model.topology.ref_bus]
    if slack_bus is None:
        out = ref_pp
    else:
        out = _given_slack_buses(net, model, slack_bus)
        moved = model.topology.grid & (out != ref_pp)
        if moved.any():
            warnings.warn(
                f"option 'slack_bus' ignored in the grid-connected island(s) "
                f"{np.flatnonzero(moved).tolist()}: their ext_grid / slack gen is the "
                f"slack",
                UserWarning,
                stacklevel=4,
            )
        out = np.where(model.topology.grid, ref_pp, out)
    return out


def pv_slack(model: IslandModel, candidate: np.ndarray, pinned: np.ndarray) -> np.ndarray:
    """Per island: the position in ``model.topology.pv_bus`` of the PV gen bus that carries the
    temporary slack (the first in ppci order not ``pinned`` at a Q limit), -1 where none or
    the island is not a ``candidate``."""
    out = np.full(model.n_island, -1, dtype=np.int64)
    isl = model.topology.pv_island
    take = np.flatnonzero(candidate[isl] & ~pinned)
    if not len(take):
        return out
    u, first = np.unique(isl[take], return_index=True)
    out[u] = take[first]
    return out


def pin_gens(net: pandapowerNet, model: IslandModel, pos: np.ndarray, upper: np.ndarray) -> None:
    """Pin the gens at the PV buses ``model.topology.pv_bus[pos]`` of ``net`` (a private copy) at
    their Q limit (``upper``: max_q_mvar, else min_q_mvar): each becomes an sgen with its
    P (p_mw * scaling) and that Q, the gen is taken out of service (a PQ bus, as
    pandapower's ``enforce_q_lims`` makes it; starting the inner power flows with it as a
    PV bus at a far-off slack voltage could diverge)."""
    gen = net.gen
    lk = model.topology.bus_lookup[gen.bus.values.astype(np.int64)]
    on = gen.in_service.values.astype(bool) & (lk < model.n_bus)
    default = float(net["_options"].get("q_lim_default", 1e9))
    for p, up in zip(pos, upper, strict=True):
        rows = gen.index[on & (lk == model.topology.pv_bus[p])]
        column = "max_q_mvar" if up else "min_q_mvar"
        q = gen.loc[rows, column].astype(float).fillna(default if up else -default).values
        scale = gen.loc[rows, "scaling"].astype(float).values if "scaling" in gen else 1.0
        pp.create_sgens(
            net,
            gen.loc[rows, "bus"].values,
            p_mw=gen.loc[rows, "p_mw"].astype(float).values * scale,
            q_mvar=q,
            name=[f"gen {r} at its Q limit" for r in rows],
        )
        net.gen.loc[rows, "in_service"] = False


def _given_slack_buses(net: pandapowerNet, model: IslandModel, slack_bus) -> np.ndarray:
    """The ``slack_bus`` option, one pandapower bus per island (validated)."""
    buses = check_slack_bus_count(slack_bus, model.n_island)
    out = np.empty(model.n_island, dtype=np.int64)
    seen: set = set()
    for b in buses:
        check_slack_bus(net, b, None, model.n_bus)
        lk = int(model.topology.bus_lookup[int(b)])
        check_slack_bus(net, b, lk, model.n_bus)
        isl = int(model.topology.bus_island[lk])
        check_slack_island_unique(isl, seen)
        seen.add(isl)
        out[isl] = int(b)
    return out


def search_interval(model: IslandModel, options: dict) -> tuple[np.ndarray, np.ndarray]:
    """[V_lb, V_ub] [pu] of each island's slack voltage bisection."""
    ni = model.n_island
    lo = np.full(ni, np.inf)
    hi = np.full(ni, -np.inf)
    np.minimum.at(lo, model.units.island, model.units.vm_ref)
    np.maximum.at(hi, model.units.island, model.units.vm_ref)
    none = ~np.isfinite(lo)  # an island without droop unit (grid-connected): unused
    lo[none], hi[none] = 1.0, 1.0
    lo -= VM_SEARCH_MARGIN_PU
    hi += VM_SEARCH_MARGIN_PU
    for name, arr in (("vm_min_pu", lo), ("vm_max_pu", hi)):
        value = options.get(name)
        check_search_bound(name, value)
        if value is not None:
            arr[:] = float(value)
    check_search_interval(lo, hi)
    return lo, hi


def start_voltage(model: IslandModel, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """V_sb [pu] per island at which the units' Q-V laws cover the loads' reactive demand
    at 1 pu, every bus at one voltage (clipped to the search interval [lo, hi])."""
    ni = model.n_island
    s = model.load_injection(np.ones(model.n_bus))
    q_dem = -np.bincount(model.topology.bus_island, weights=s.imag, minlength=ni)
    a = np.bincount(model.units.island, weights=model.units.inv_nq, minlength=ni)
    b = np.bincount(
        model.units.island,
        weights=model.units.q_ref + model.units.vm_ref * model.units.inv_nq,
        minlength=ni,
    )
    with np.errstate(divide="ignore", invalid="ignore"):
        v = np.where(a > 0, (b - q_dem) / a, 0.5 * (lo + hi))
    return np.clip(v, lo, hi)
