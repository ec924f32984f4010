"""Topology: the islands, their reference buses, the slack (ext_grid, slack gen) and PV gens.

Islands are numbered in the order of their first droop unit in ``net.droop``, then the
islands with a slack but no droop unit. The angle reference of an island is the bus of its
first droop unit (0 degrees) or, in a grid-connected island, its first slack bus at that
slack's ``va_degree``. Gens per bus as pandapower's Newton solver: the voltage set-point is
the gen table's VG, a PV bus injects the sum of its gens' P and, with ``enforce_q_lims``,
keeps their summed Q within [sum QMIN, sum QMAX].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from pandapower.auxiliary import pandapowerNet
from pandapower.pypower.idx_bus import BUS_TYPE, PV, REF, VA, VM
from pandapower.pypower.idx_gen import GEN_BUS, GEN_STATUS, PG, QMAX, QMIN, VG

from pp_islanded.model.frozen import Part
from pp_islanded.ppc.pd2ppc import connected_islands


@dataclass(frozen=True, eq=False)
class Topology(Part):
    """Islands and grid elements in ppci indexing (powers in pu of ``net.sn_mva``).

    Attributes:
        n_bus, n_island: sizes.
        bus_lookup: pandapower bus -> ppci bus (a copy of pandapower's lookup).
        pp_bus: the (first) pandapower bus of each ppci bus (-1: internal buses).
        bus_island, branch_island: island of each ppci bus / branch.
        ref_bus, ref_va: reference bus [ppci] and its angle [rad] per island.
        grid: per island, True where a slack makes it grid-connected (f = net.f_hz).
        gen_on, gen_bus: in-service ppci gen rows and their buses.
        slack_bus, slack_island, slack_vm, slack_va: slack buses, |V| [pu], angle [rad].
        slack_extra: slack buses other than their island's reference.
        pv_bus, pv_island, pv_p, pv_qmin, pv_qmax, pv_vm: PV buses, their gens' summed P,
            Q limits [pu] and voltage set-point [pu].
    """

    n_bus: int
    n_island: int
    bus_lookup: np.ndarray
    pp_bus: np.ndarray
    bus_island: np.ndarray
    branch_island: np.ndarray
    ref_bus: np.ndarray
    ref_va: np.ndarray
    grid: np.ndarray
    gen_on: np.ndarray
    gen_bus: np.ndarray
    slack_bus: np.ndarray
    slack_island: np.ndarray
    slack_vm: np.ndarray
    slack_va: np.ndarray
    slack_extra: np.ndarray
    pv_bus: np.ndarray
    pv_island: np.ndarray
    pv_p: np.ndarray
    pv_qmin: np.ndarray
    pv_qmax: np.ndarray
    pv_vm: np.ndarray

    def ppci_to_pp_bus(self) -> np.ndarray:
        """The (first) pandapower bus index of each ppci bus (a writable copy; -1 for
        internal buses: buses fused by closed bus-bus switches share one ppci bus)."""
        return self.pp_bus.copy()


def _pp_bus_of(net, lookup: np.ndarray, nb: int) -> np.ndarray:
    pp = net.bus.index.values
    lk = lookup[pp]
    live = lk < nb
    out = np.full(nb, -1, dtype=np.int64)
    out[lk[live][::-1]] = pp[live][::-1]
    return out


def _islands(nb, f_bus, t_bus, d_bus, slack_bus) -> tuple[np.ndarray, int]:
    labels = connected_islands(nb, f_bus, t_bus)
    first_units = pd.unique(np.concatenate([labels[d_bus], labels[slack_bus]]))
    remap = np.full(labels.max() + 1 if nb else 0, -1, dtype=np.int64)
    remap[first_units] = np.arange(len(first_units))
    bus_island = remap[labels]
    if (bus_island < 0).any():  # the conversion energises supplied islands only
        raise RuntimeError("internal error: energised island without droop unit or slack")
    return bus_island, len(first_units)


def _gens(ppci: dict, bus_island: np.ndarray, slack_bus: np.ndarray, base: float) -> dict:
    """The slack and PV fields of :class:`Topology` from pandapower's ppci."""
    bus, gen = ppci["bus"], ppci["gen"]
    nb = bus.shape[0]
    empty_i, empty_f = np.zeros(0, dtype=np.int64), np.zeros(0)
    if not len(gen) and not len(slack_bus):  # an islanded net: no ext_grid, no gen
        out = dict.fromkeys(("gen_on", "gen_bus", "slack_bus", "slack_island"), empty_i)
        out.update(pv_bus=empty_i, pv_island=empty_i, slack_vm=empty_f, slack_va=empty_f)
        out.update(dict.fromkeys(("pv_p", "pv_qmin", "pv_qmax", "pv_vm"), empty_f))
        return out
    on = np.flatnonzero(gen[:, GEN_STATUS] > 0) if len(gen) else np.zeros(0, np.int64)
    g_bus = gen[on, GEN_BUS].real.astype(np.int64)
    vset = bus[:, VM].real.copy()
    vset[g_bus] = gen[on, VG].real  # pandapower's start voltage rule
    pv = np.intersect1d(np.flatnonzero(bus[:, BUS_TYPE] == PV), g_bus)

    def per_bus(column):
        return np.bincount(g_bus, weights=gen[on, column].real, minlength=nb)[pv] / base

    return {
        "gen_on": on,
        "gen_bus": g_bus,
        "slack_bus": slack_bus,
        "slack_island": bus_island[slack_bus],
        "slack_vm": vset[slack_bus],
        "slack_va": np.deg2rad(bus[slack_bus, VA].real),
        "pv_bus": pv,
        "pv_island": bus_island[pv],
        "pv_p": per_bus(PG),
        "pv_qmin": per_bus(QMIN),
        "pv_qmax": per_bus(QMAX),
        "pv_vm": vset[pv],
    }


def build_topology(
    net: pandapowerNet, ppci: dict, f_bus: np.ndarray, t_bus: np.ndarray, d_bus: np.ndarray
) -> Topology:
    """The :class:`Topology` of a converted net; ``d_bus``: the droop units' ppci buses."""
    bus = ppci["bus"]
    nb = bus.shape[0]
    base = float(ppci["baseMVA"])
    lookup = np.array(net["_pd2ppc_lookups"]["bus"])
    slack_bus = np.flatnonzero(bus[:, BUS_TYPE] == REF)
    bus_island, ni = _islands(nb, f_bus, t_bus, d_bus, slack_bus)
    gens = _gens(ppci, bus_island, slack_bus, base)
    grid = np.zeros(ni, dtype=bool)
    grid[gens["slack_island"]] = True
    ref = np.full(ni, -1, dtype=np.int64)
    isl, first = np.unique(bus_island[d_bus], return_index=True)
    ref[isl] = d_bus[first]
    isl, first = np.unique(gens["slack_island"], return_index=True)
    ref[isl] = slack_bus[first]
    ref_va = np.zeros(ni)  # [rad]
    ref_va[isl] = gens["slack_va"][first]
    slack_extra = np.ones(len(slack_bus), dtype=bool)
    slack_extra[first] = False
    return Topology(
        n_bus=nb,
        n_island=ni,
        bus_lookup=lookup,
        pp_bus=_pp_bus_of(net, lookup, nb),
        bus_island=bus_island,
        branch_island=bus_island[f_bus],
        ref_bus=ref,
        ref_va=ref_va,
        grid=grid,
        slack_extra=slack_extra,
        **gens,
    )
