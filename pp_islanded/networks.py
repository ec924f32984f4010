"""Reference networks."""

from __future__ import annotations

import copy
import functools
import json
from importlib.resources import files

import numpy as np
import pandapower as pp
import pandapower.networks as pn
import pandapower.toolbox as tb

from pp_islanded.create import create_droops

#: Bus names of the CIGRE European LV residential feeder kept in the island.
CIGRE_RESIDENTIAL_BUSES = [f"Bus R{i}" for i in range(1, 19)]


def cigre_lv_psim_reference() -> dict:
    """The published steady state of the 18-bus case (PSIM time-domain simulation).

    Source: the published study of power flow in islanded droop-controlled AC microgrids
    that validates its nested-loop method against PSIM time-domain simulations, on the
    residential feeder of the CIGRE European LV benchmark (CIGRE Task Force C6.04.02,
    "Benchmark Systems for Network Integration of Renewable and Distributed Energy
    Resources", 2014). The table is shipped in
    ``pp_islanded/data/cigre_lv_residential_psim.json`` (its ``source`` entry) and printed
    in the documentation's validation page.

    Returns:
        ``{"f_hz": float, "units": [{"dg": 1, "bus_name": "Bus R2", "p_kw": ..,
        "q_kvar": ..., "mp_hz_per_kw": ..., "nq_v_per_kvar": ...}, ...], ...}``
    """
    text = files("pp_islanded").joinpath("data/cigre_lv_residential_psim.json").read_text()
    return json.loads(text)


def cigre_lv_residential_island() -> pp.pandapowerNet:
    """The 18-bus islanded CIGRE LV residential feeder of the reference study.

    ``pandapower.networks.create_cigre_network_lv()`` reduced to the residential buses
    R1..R18 (no MV side, no transformers, no industrial and commercial feeders, no aggregate
    load at R1): 17 cable lines, 5 constant-power loads (193.8 kW, pf 0.95) and six droop
    units with f_ref = 51 Hz at P = 0 and vm_ref = 1.0 pu (400 V) at Q = 0.
    Gains: mp [Hz/kW] -> mp_hz_per_mw = 1000 mp; nq [V/kVAr] on a 400 V base ->
    nq_pu_per_mvar = nq * 1000 / 400.

    Returns:
        A new net (each call its own copy); ``net.droop`` holds DG1..DG6 in the study's
        order (index 0..5).
    """
    return copy.deepcopy(_cigre_lv_residential_island())


@functools.cache
def _cigre_lv_residential_island() -> pp.pandapowerNet:
    """The net of :func:`cigre_lv_residential_island`, built once per process (pandapower's
    CIGRE constructor takes about 0.5 s, a deep copy about 0.03 s); never handed out."""
    net = pn.create_cigre_network_lv()
    keep = net.bus.index[net.bus.name.isin(CIGRE_RESIDENTIAL_BUSES)]
    tb.drop_buses(net, net.bus.index.difference(keep))
    net.load = net.load.drop(net.load.index[net.load.name == "Load R1"])
    for table in ("res_bus", "res_line", "res_load", "res_trafo", "res_ext_grid", "res_switch"):
        if table in net:
            net[table] = net[table].iloc[0:0]
    ref = cigre_lv_psim_reference()
    by_name = dict(zip(net.bus.name, net.bus.index, strict=True))
    units = ref["units"]
    v_base = ref["v_base_v"]
    create_droops(
        net,
        [by_name[u["bus_name"]] for u in units],
        mp_hz_per_mw=[u["mp_hz_per_kw"] * 1e3 for u in units],
        nq_pu_per_mvar=[u["nq_v_per_kvar"] * 1e3 / v_base for u in units],
        f_ref_hz=ref["f_ref_hz"],
        vm_ref_pu=1.0,
        name=[f"DG{u['dg']}" for u in units],
    )
    return net


def cigre_lv_residential_grid_connected(pcc_closed: bool = True) -> pp.pandapowerNet:
    """The 18-bus CIGRE island of :func:`cigre_lv_residential_island` behind a point of
    common coupling (PCC): a bus "PCC" with an ext_grid (vm_pu = 1.0, the upstream grid at
    ``net.f_hz``) joined to "Bus R1" by a bus-bus switch named "PCC".

    Closed (``pcc_closed=True``), the feeder is grid-connected: f = net.f_hz, the ext_grid
    is its slack and the droop units inject what their laws give at that frequency and
    their voltages. Open, the feeder is the droop-controlled island of the study (and the
    PCC bus a grid-connected island of its own, without load).

    Returns:
        The net; ``net.switch`` row named "PCC" is the PCC breaker, ``net.droop`` holds
        DG1..DG6 as in :func:`cigre_lv_residential_island`.
    """
    net = cigre_lv_residential_island()
    r1 = int(net.bus.index[net.bus.name == "Bus R1"][0])
    pcc = pp.create_bus(net, vn_kv=float(net.bus.vn_kv.at[r1]), name="PCC")
    pp.create_ext_grid(net, pcc, vm_pu=1.0, va_degree=0.0, name="upstream grid")
    pp.create_switch(net, pcc, r1, et="b", closed=pcc_closed, name="PCC")
    return net


def radial_feeders(
    n_feeders: int = 100, n_nodes: int = 10, islanded: bool = True
) -> pp.pandapowerNet:
    """A 10 kV root bus feeding ``n_feeders`` radial feeders of ``n_nodes`` nodes each
    (power-grid-model's benchmark shape: 1,001 nodes by default).

    Each feeder node has a 20 kW / 5 kvar load behind a 0.2 km line (0.1 + j0.08 ohm/km,
    300 nF/km). The root meets many short lines: its |Y| is 1e4-1e5 times the flows
    through it (3e4 by default), the setting where the rounded phasors of a bus mismatch
    cancel.

    Args:
        n_feeders: feeders at the root (at least 5 when islanded).
        n_nodes: nodes per feeder.
        islanded: six droop units (15 MW at the root, 2 MW at the ends of every
            ``n_feeders // 5``-th feeder; mp = 0.5 Hz and nq = 0.05 pu at rating); else an
            ext_grid at the root.

    Returns:
        The net (bus 0 is the root).
    """
    net = pp.create_empty_network()
    root = pp.create_bus(net, 10.0)
    # feeder by feeder, node by node (one create_* call per table: 0.1 s against 8 s)
    nodes = np.asarray(pp.create_buses(net, n_feeders * n_nodes, 10.0)).reshape(n_feeders, -1)
    upstream = np.column_stack([np.full(n_feeders, root), nodes[:, :-1]])
    n = nodes.size
    pp.create_lines_from_parameters(
        net, upstream.ravel(), nodes.ravel(), length_km=np.full(n, 0.2), r_ohm_per_km=0.1,
        x_ohm_per_km=0.08, c_nf_per_km=300.0, max_i_ka=0.4,
    )  # fmt: skip
    pp.create_loads(net, nodes.ravel(), p_mw=0.02, q_mvar=0.005)
    ends = [int(b) for b in nodes[:, -1]]
    if not islanded:
        pp.create_ext_grid(net, root)
        return net
    buses = [root] + ends[:: max(n_feeders // 5, 1)][:5]
    rating = np.array([15.0] + [2.0] * (len(buses) - 1))
    create_droops(
        net, buses, mp_hz_per_mw=0.5 / rating, nq_pu_per_mvar=0.05 / rating, sn_mva=rating
    )
    return net
