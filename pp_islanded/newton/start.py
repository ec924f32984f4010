"""The Newton solver's start: the initial state and the DC angles."""

from __future__ import annotations

import warnings

import numpy as np
from pandapower.pypower.idx_brch import BR_X
from pandapower.pypower.makeBdc import makeBdc
from scipy.sparse.linalg import MatrixRankWarning, spsolve

from pp_islanded.model import IslandModel

#: Reactance [pu] the DC start gives branches without one (makeBdc divides by x).
_DC_ZERO_X_PU = 1e-6


def initial_state(
    model: IslandModel, init: str, start: dict | None = None, lossless: tuple | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(vm, va [rad], f_island [Hz], p_fix [pu]) to start from.

    ``p_fix``: the isochronous units' P of the lossless balance
    (:meth:`IslandModel.balance_frequency`; NaN for the other units).

    ``"flat"``: 1 pu, f = net.f_hz, angles 0 but for the transformers' phase shifts (a DC
    power flow without load). ``"auto"``: 1 pu, angles of a DC power flow, f from the
    lossless power balance of the droop laws (:meth:`IslandModel.balance_frequency`).
    ``"results"``: ``start`` (the previous solution) where available, else ``"auto"``.
    ``lossless``: ``model.balance_frequency(model.lossless_demand(), return_p_fix=True)``
    where already known.
    """
    nb = model.n_bus
    vm = np.ones(nb)
    if lossless is None:
        lossless = model.balance_frequency(model.lossless_demand(), return_p_fix=True)
    f_lossless, _, p_fix = lossless
    full = (
        init == "results"
        and start is not None
        and bool(np.all(np.isfinite(start["vm"]) & np.isfinite(start["va"])))
    )
    if init == "flat":
        f = np.full(model.n_island, model.f_nom)
        va = dc_angles(model, f, with_load=False)
    else:
        f = f_lossless
        # a complete previous state replaces every angle: no DC power flow
        va = np.zeros(nb) if full else dc_angles(model, f, p_fix=p_fix)
    if init == "results" and start is not None:
        ok = np.isfinite(start["vm"]) & np.isfinite(start["va"])
        vm[ok] = start["vm"][ok]
        va[ok] = start["va"][ok]
        # buses without a previous result (e.g. pandapower's auxiliary buses at open line
        # switches) start from a neighbour's voltage
        fb, tb = model.network.branches.f_bus, model.network.branches.t_bus
        for _ in range(nb):
            fill_t = ok[fb] & ~ok[tb]
            fill_f = ok[tb] & ~ok[fb]
            if not (fill_t.any() or fill_f.any()):
                break
            for src, dst, sel in ((fb, tb, fill_t), (tb, fb, fill_f)):
                vm[dst[sel]] = vm[src[sel]]
                va[dst[sel]] = va[src[sel]]
                ok[dst[sel]] = True
        f_prev = start["f_island"]
        f = np.where(np.isfinite(f_prev), f_prev, f)
    return vm, va, f, p_fix


def dc_angles(
    model: IslandModel,
    f_island: np.ndarray,
    with_load: bool = True,
    p_fix: np.ndarray | None = None,
) -> np.ndarray:
    """Voltage angles [rad] of a DC power flow at the droop units' lossless dispatch.

    B theta = P - P_shift (pandapower's ``makeBdc``), theta = 0 at each island's reference.
    With ``with_load=False`` P = 0: the angles carry only the transformer phase shifts.
    """
    nb = model.n_bus
    ones = np.ones(nb)
    p = np.zeros(nb)
    if with_load:
        p = model.load_injection(ones).real - model.network.gs
        p = p + model.units.C @ model.limit_droop(*model.droop_pq(ones, f_island, p_fix)).p
        p[model.topology.pv_bus] += model.topology.pv_p
    branch = model.ppci["branch"]
    zero_x = branch[:, BR_X].real == 0  # e.g. a purely resistive virtual impedance
    if zero_x.any():  # no angle drop across it in the DC approximation
        branch = branch.copy()
        branch[zero_x, BR_X] = _DC_ZERO_X_PU
    Bbus, _, Pbusinj, _, _ = makeBdc(model.ppci["bus"], branch)
    pvpq = np.setdiff1d(np.arange(nb), model.topology.ref_bus)
    va = np.zeros(nb)
    if len(pvpq):
        with warnings.catch_warnings():
            warnings.simplefilter("error", MatrixRankWarning)
            try:
                va[pvpq] = spsolve(Bbus[pvpq][:, pvpq].tocsc(), (p - Pbusinj)[pvpq])
            except (MatrixRankWarning, RuntimeError, FloatingPointError):
                return np.zeros(nb)
    return va if np.all(np.isfinite(va)) else np.zeros(nb)
