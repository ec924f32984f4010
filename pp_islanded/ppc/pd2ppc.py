"""pandapower net -> ppc / ppci for islanded operation.

This mirrors :func:`pandapower.pd2ppc._pd2ppc` stage by stage, calling pandapower's own
builders, with two differences that islanded operation needs:

* no reference bus is required (pandapower refuses a net without ext_grid or slack gen);
* connectivity: a bus is energised when its island (connected through in-service branches)
  holds at least one in-service droop unit or a slack (an in-service ext_grid or a gen with
  ``slack=True``: a grid-connected island). Buses of islands without either are treated
  like pandapower's unsupplied buses: set out of service in the ppc (NaN results).

Droop units with a virtual impedance get an internal bus and a series branch appended to the
ppc before pandapower's ppc -> ppci step (:mod:`pp_islanded.virtual_impedance`); the
lookups of the net's own buses and branches are unchanged, so pandapower's result
extraction never sees them.

Transformers are always converted with ``trafo_model="pi"`` here, so that the ppc branch
holds the raw T-circuit data (total series r + jx, total magnetising g + jb); the
frequency-aware model (:mod:`pp_islanded.model`) applies the T-to-pi conversion itself at each
frequency when the user asks for ``trafo_model="t"`` (pandapower's default).
"""

from __future__ import annotations

import numpy as np
from pandapower.auxiliary import (
    _replace_nans_with_default_limits,
    _select_is_elements_numba,
    pandapowerNet,
)
from pandapower.build_branch import (
    _branches_with_oos_buses,
    _build_branch_dc_ppc,
    _build_branch_ppc,
    _build_tcsc_ppc,
    _switch_branches,
)
from pandapower.build_bus import (
    _build_bus_dc_ppc,
    _build_bus_ppc,
    _build_ssc_ppc,
    _build_svc_ppc,
    _build_vsc_ppc,
    _calc_pq_elements_and_add_on_ppc,
    _calc_shunts_and_add_on_ppc,
)
from pandapower.build_gen import (
    _build_gen_ppc,
    _check_voltage_angles_at_same_bus,
    _check_voltage_setpoints_at_same_bus,
)
from pandapower.pd2ppc import _init_ppc, _ppc2ppci
from pandapower.pypower.idx_brch import BR_STATUS, F_BUS, T_BUS
from pandapower.pypower.idx_bus import BUS_TYPE, NONE, REF
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from pp_islanded.exceptions import input_error
from pp_islanded.virtual_impedance import (
    VirtualImpedances,
    append_internal_buses,
    locate_in_ppci,
)


def connected_islands(n_bus: int, f_bus: np.ndarray, t_bus: np.ndarray) -> np.ndarray:
    """Label of the connected component of each bus (0..n-1 buses, branches f->t)."""
    graph = coo_matrix((np.ones(len(f_bus)), (f_bus, t_bus)), shape=(n_bus, n_bus))
    return connected_components(graph, directed=False)[1]


def pd2ppc_islanded(
    net: pandapowerNet, droop_buses_pp: np.ndarray, virtual: VirtualImpedances | None = None
) -> tuple[dict, dict, np.ndarray]:
    """Convert ``net`` to ppc and ppci, energising the islands that hold a droop unit.

    Args:
        net: pandapower net whose ``_options`` were initialised (``_init_runpp_options``).
        droop_buses_pp: pandapower bus indices of the in-service droop units.
        virtual: the droop units' virtual impedances: their internal buses and series
            branches are appended to the ppc (:mod:`pp_islanded.virtual_impedance`) and
            located in the ppci (``virtual.bus``, ``virtual.branch``).

    Returns:
        ``(ppc, ppci, dead_buses_pp)`` where ``dead_buses_pp`` lists the in-service
        pandapower buses left unsupplied because their island has no droop unit.
    """
    net["_is_elements"] = _select_is_elements_numba(net)
    mode = net["_options"]["mode"]
    ppc = _init_ppc(net, mode=mode)
    _build_bus_ppc(net, ppc)
    _build_bus_dc_ppc(net, ppc)
    _build_branch_ppc(net, ppc, None)
    _build_branch_dc_ppc(net, ppc)
    _build_tcsc_ppc(net, ppc, mode)
    _build_svc_ppc(net, ppc, mode)
    _build_ssc_ppc(net, ppc, mode)
    _build_vsc_ppc(net, ppc, mode)
    _calc_pq_elements_and_add_on_ppc(net, ppc)
    _calc_shunts_and_add_on_ppc(net, ppc)
    _switch_branches(net, ppc)
    _branches_with_oos_buses(net, ppc)
    _branches_with_oos_buses(net, ppc, True)

    # islands: components over in-service branches between active buses
    bus = ppc["bus"]
    branch = ppc["branch"]
    active = bus[:, BUS_TYPE] != NONE
    fb = branch[:, F_BUS].real.astype(np.int64)
    tb = branch[:, T_BUS].real.astype(np.int64)
    br_on = (branch[:, BR_STATUS].real == 1) & active[fb] & active[tb]
    labels = connected_islands(len(bus), fb[br_on], tb[br_on])
    lookup = net["_pd2ppc_lookups"]["bus"]
    # supplied: islands with a droop unit or a slack (in-service ext_grid / slack gen: REF)
    slack = np.flatnonzero(active & (bus[:, BUS_TYPE] == REF))
    supplied_labels = np.unique(
        np.concatenate([labels[lookup[np.asarray(droop_buses_pp, dtype=np.int64)]], labels[slack]])
    )
    isolated = np.flatnonzero(active & ~np.isin(labels, supplied_labels))
    bus[isolated, BUS_TYPE] = NONE
    net["_isolated_buses"] = isolated
    net["_isolated_buses_dc"] = np.array([], dtype=np.int64)
    net["_is_elements_final"] = _select_is_elements_numba(
        net, isolated, net["_isolated_buses_dc"], None
    )
    net["_is_elements"] = net["_is_elements_final"]

    in_service_pp = net.bus.index.values[net.bus.in_service.values]
    dead = in_service_pp[np.isin(lookup[in_service_pp], isolated)]

    _build_gen_ppc(net, ppc)
    _replace_nans_with_default_limits(net, ppc)
    if virtual is not None:
        append_internal_buses(net, ppc, virtual)
    ppci = _ppc2ppci(ppc, net)  # reorders buses and updates the lookups to ppci indices
    if virtual is not None:
        locate_in_ppci(ppci, virtual)
    if len(ppc["gen"]):
        _check_controllers(net, ppc, ppci)
    return ppc, ppci, dead


def _check_controllers(net, ppc: dict, ppci: dict) -> None:
    """pandapower's own checks of voltage controllers sharing a bus, as DroopInputError."""
    try:
        _check_voltage_setpoints_at_same_bus(ppc)
    except UserWarning as err:
        raise input_error(
            "gen",
            None,
            "vm_pu",
            f"{err} (gen / ext_grid vm_pu at one bus, or at buses joined by closed switches)",
        ) from None
    try:
        _check_voltage_angles_at_same_bus(net, ppci)
    except UserWarning as err:
        raise input_error("ext_grid", None, "va_degree", str(err)) from None
