"""Virtual impedance of droop units (``net.droop`` columns ``r_virtual_ohm``, ``x_virtual_ohm``).

A unit with a virtual impedance is a voltage source E (its *internal* voltage) behind
Z_v(f) = r_v + j x_v f/f_nom [ohm at its bus's vn_kv; pu on ``net.sn_mva``]. Its droop laws
and limits act on the power leaving E (P_int + j Q_int = E conj((E - V_t)/z_v), |E| in
place of |V|); it injects S_t = S_int - |I|^2 z_v at its terminal bus t (``res_droop``).

Model: each such unit gets an internal bus (its terminal's base voltage, no load) and a
series branch internal -> terminal (r_v, x_v [pu]) appended to pandapower's ppc
(:func:`append_internal_buses`); the branch is an ordinary branch of the model, so its
reactance follows f in Y_bus(f) and dY/df and the Newton solver needs no special case.
pandapower's result extraction never sees the internal buses. The nested method gives its
working copy the same bus and a pandapower ``impedance`` (:func:`add_to_working_net`).
``nq_pu_per_mvar = 0`` units hold |E| = vm_ref; zero or NaN r and x: no virtual impedance;
the island's angle reference stays at the terminal bus of its first unit.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd
from pandapower.pypower.idx_brch import (
    ANGMAX,
    ANGMIN,
    BR_R,
    BR_STATUS,
    BR_X,
    F_BUS,
    T_BUS,
    TAP,
)
from pandapower.pypower.idx_bus import BASE_KV, BUS_I, BUS_TYPE, NONE, PQ, VA, VM

from pp_islanded.schema import VIRTUAL_IMPEDANCE_COLUMNS

if TYPE_CHECKING:
    from pandapower.auxiliary import pandapowerNet

    from pp_islanded.model import IslandModel


@dataclass
class VirtualImpedances:
    """The in-service droop units with a virtual impedance (arrays over those units).

    Attributes:
        unit: position of each unit among the in-service droop rows (model order).
        terminal_pp: pandapower index of its (terminal) bus.
        r_pu, x_pu: virtual resistance and reactance at f_nom [pu on net.sn_mva].
        ppc_bus, ppc_branch: rows appended to the ppc (set by :func:`append_internal_buses`).
        bus, branch: the internal buses and series branches in the ppci (model) indexing.
    """

    unit: np.ndarray
    terminal_pp: np.ndarray
    r_pu: np.ndarray
    x_pu: np.ndarray
    ppc_bus: np.ndarray | None = None
    ppc_branch: np.ndarray | None = None
    bus: np.ndarray | None = None
    branch: np.ndarray | None = None
    n_active: int = 0  # in-service ppc buses before the appended ones

    def __len__(self) -> int:
        return len(self.unit)


def virtual_impedances(net: pandapowerNet, droop: pd.DataFrame) -> VirtualImpedances | None:
    """The virtual impedances of the validated in-service droop rows ``droop``, or None.

    z [pu] = Z [ohm] * net.sn_mva / vn_kv^2 with vn_kv that of the unit's bus.
    """
    if not any(c in droop.columns for c in VIRTUAL_IMPEDANCE_COLUMNS):
        return None
    n = len(droop)

    def values(column: str) -> np.ndarray:
        if column not in droop.columns:
            return np.zeros(n)
        return np.nan_to_num(droop[column].values.astype(float), nan=0.0)

    r, x = values("r_virtual_ohm"), values("x_virtual_ohm")
    unit = np.flatnonzero((r != 0) | (x != 0))
    if not len(unit):
        return None
    bus = droop.bus.values.astype(np.int64)[unit]
    z_base = net.bus.vn_kv.loc[bus].values.astype(float) ** 2 / float(net.sn_mva)
    return VirtualImpedances(
        unit=unit, terminal_pp=bus, r_pu=r[unit] / z_base, x_pu=x[unit] / z_base
    )


def append_internal_buses(net: pandapowerNet, ppc: dict, vi: VirtualImpedances) -> None:
    """Append one internal bus and one series branch (internal -> terminal) per unit of
    ``vi`` to ``ppc`` (before pandapower's ``_ppc2ppci``; sets ``vi.ppc_bus``,
    ``vi.ppc_branch``). The bus copies its terminal's base voltage, limits and start
    voltage and has no load or shunt; the branch has r, x and no shunt, tap 1."""
    bus, branch = ppc["bus"], ppc["branch"]
    nb, nbr, n = bus.shape[0], branch.shape[0], len(vi)
    term = net["_pd2ppc_lookups"]["bus"][vi.terminal_pp]
    new_bus = np.zeros((n, bus.shape[1]), dtype=bus.dtype)
    keep = [BASE_KV, VM, VA, *range(BASE_KV + 1, BASE_KV + 4)]  # ZONE, VMAX, VMIN
    new_bus[:, keep] = bus[term][:, keep]
    new_bus[:, BUS_I] = nb + np.arange(n)
    new_bus[:, BUS_TYPE] = PQ
    new_branch = np.zeros((n, branch.shape[1]), dtype=branch.dtype)
    new_branch[:, F_BUS] = nb + np.arange(n)
    new_branch[:, T_BUS] = term
    new_branch[:, BR_R] = vi.r_pu
    new_branch[:, BR_X] = vi.x_pu
    new_branch[:, TAP] = 1.0
    new_branch[:, BR_STATUS] = 1.0
    new_branch[:, ANGMIN] = -360.0
    new_branch[:, ANGMAX] = 360.0
    vi.ppc_bus = nb + np.arange(n)
    vi.ppc_branch = nbr + np.arange(n)
    vi.n_active = int(np.count_nonzero(bus[:, BUS_TYPE] != NONE))
    ppc["bus"] = np.vstack([bus, new_bus])
    ppc["branch"] = np.vstack([branch, new_branch])


def locate_in_ppci(ppci: dict, vi: VirtualImpedances) -> None:
    """Set ``vi.bus`` and ``vi.branch``, the ppci indices of the appended rows.

    pandapower's ``_ppc2ppci`` keeps the in-service buses first in their ppc order and the
    in-service branches in theirs; the appended (always in-service) rows are the last ones.
    """
    n = len(vi)
    vi.bus = vi.n_active + np.arange(n)
    vi.branch = ppci["branch"].shape[0] - n + np.arange(n)
    br = ppci["branch"]
    if not (
        np.array_equal(br[vi.branch, F_BUS].real.astype(np.int64), vi.bus)
        and np.all(br[vi.branch, BR_X].real == vi.x_pu)
    ):
        raise RuntimeError("internal error: virtual impedance branches not found in ppci")


def terminal_power(
    model: IslandModel,
    V: np.ndarray,
    f_island: np.ndarray,
    p: np.ndarray,
    q: np.ndarray,
    s_to: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Injection (P, Q) [pu] of every droop unit at its terminal bus.

    ``p``, ``q`` are the units' internal powers (the droop laws'); for a unit with a
    virtual impedance S_t = -S_to of its series branch, i.e. V_t conj((E - V_t)/z_v(f)).
    ``s_to``: the power entering each branch at its to end where known (branches x S with
    ``p``, ``q`` units x S for S steps at once; None: from ``V`` and ``f_island``).
    """
    vi = model.units.virtual
    if vi is None:
        return p, q
    if s_to is None:
        _, s_to = model.branch_flows(V, f_island)
    p, q = p.copy(), q.copy()
    p[vi.unit] = -s_to[vi.branch].real
    q[vi.unit] = -s_to[vi.branch].imag
    return p, q


def internal_bus_start(net: pandapowerNet) -> int:
    """Index of the first internal bus in the nested method's working copy of ``net``
    (the internal buses follow the net's largest bus index, in unit order)."""
    return int(net.bus.index.max()) + 1


def working_buses(net: pandapowerNet, model: IslandModel) -> np.ndarray:
    """pandapower bus index in the working copy of every model ppci bus (the net's own
    buses: the first pandapower bus of the ppci bus; internal buses: theirs)."""
    out = model.ppci_to_pp_bus()
    if model.units.virtual is not None:
        out[model.units.virtual.bus] = internal_bus_start(net) + np.arange(len(model.units.virtual))
    return out


def working_bus_to_ppci(net: pandapowerNet, model: IslandModel, buses: np.ndarray) -> np.ndarray:
    """Model ppci bus of each working-copy bus index in ``buses``."""
    buses = np.asarray(buses, dtype=np.int64)
    start = internal_bus_start(net)
    internal = buses >= start
    out = np.empty(len(buses), dtype=np.int64)
    out[~internal] = model.topology.bus_lookup[buses[~internal]]
    if internal.any():
        out[internal] = model.units.virtual.bus[buses[internal] - start]
    return out


def add_to_working_net(work: pandapowerNet, model: IslandModel, sn_mva: float) -> np.ndarray:
    """Give the nested method's working copy the internal buses and impedances.

    Per unit with a virtual impedance: a pandapower bus (vn_kv of the terminal, index after
    the net's largest) and a pandapower ``impedance`` terminal -> internal bus with
    rft = rtf = r_v, xft = xtf = x_v [pu on ``sn_mva`` = net.sn_mva] (no shunt). Call it
    before the frequency scaler captures the nominal values; it rescales ``xft_pu``,
    ``xtf_pu`` with f like the model's branch.

    Returns:
        The pandapower bus index in ``work`` of every model ppci bus (-1 where none): the
        net's own buses and the new internal buses.
    """
    import pandapower as pp

    out = working_buses(work, model)
    vi = model.units.virtual
    if vi is None:
        return out
    index = out[vi.bus]
    vn = work.bus.vn_kv.loc[vi.terminal_pp].values.astype(float)
    pp.create_buses(
        work,
        len(vi),
        vn,
        index=index,
        name=[f"droop {d} internal" for d in model.units.index[vi.unit]],
    )
    for j in range(len(vi)):
        pp.create_impedance(
            work,
            int(vi.terminal_pp[j]),
            int(index[j]),
            rft_pu=float(vi.r_pu[j]),
            xft_pu=float(vi.x_pu[j]),
            sn_mva=sn_mva,
            rtf_pu=float(vi.r_pu[j]),
            xtf_pu=float(vi.x_pu[j]),
            name=f"droop {model.units.index[vi.unit[j]]} virtual impedance",
        )
    return out
