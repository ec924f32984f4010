"""``solve_newton``: the start, then Newton passes inside the active-set loop."""

from __future__ import annotations

import time

import numpy as np
import pandas as pd

from pp_islanded.model import IslandModel
from pp_islanded.newton.active_set import ActiveSetLoop, next_active_set
from pp_islanded.newton.loop import Progress, newton_pass
from pp_islanded.newton.start import initial_state
from pp_islanded.newton.unknowns import NewtonState, Unknowns
from pp_islanded.solution import Solution, numeric_history_frame


def dsbus_dv_of(use_numba: bool):
    if use_numba:
        try:
            from pandapower.pf.dSbus_dV_numba import dSbus_dV

            return dSbus_dV
        except ImportError:  # pragma: no cover - numba missing
            pass
    from pandapower.pypower.dSbus_dV import dSbus_dV

    return dSbus_dV


def start_state(
    base: IslandModel,
    slots: Unknowns,
    init: str,
    start: dict | None,
    tol: float,
    lossless: tuple | None = None,
) -> NewtonState:
    """The first iterate and active set: the secondary signals of the lossless balance, the
    initial voltages and frequencies, the limit rule there (an island left without a unit
    on its P law starts with all its units on their laws) and the gens' P, Q residuals.
    ``lossless``: the base model's lossless balance (f, shortfall, p_fix) where known."""
    ni, nb = base.n_island, base.n_bus
    model, sig = base, np.zeros(ni)
    if base.secondary.any:  # the island signals s_k of the lossless balance at f_t
        sig = base.secondary.signal(base.secondary_balance(base.lossless_demand())[0])
        model = base.with_secondary_signal(sig)
        lossless = None  # the shifted set-points' balance differs
    top, units = model.topology, model.units
    vm, va, f, p_fix = initial_state(model, init, start, lossless)
    va -= va[top.ref_bus][top.bus_island]  # reference angle 0 in every island
    va += top.ref_va[top.bus_island]  # ... or the slack's va_degree
    vm[top.slack_bus] = top.slack_vm
    va[top.slack_bus] = top.slack_va
    vm[top.pv_bus] = top.pv_vm
    q_fix = np.where(units.vfix, units.q_ref, np.nan)
    state = model.limit_droop(*model.droop_pq(vm, f, p_fix, q_fix), tol=tol)
    free = np.bincount(units.island, weights=(state.p_state == 0), minlength=ni)
    # (a grid-connected island's slack balances it: its units keep the rule's state)
    p_state = np.where((free[units.island] == 0) & ~top.grid[units.island], 0, state.p_state)
    st = NewtonState(
        model=model,
        vm=vm,
        va=va,
        f=f,
        p_fix=p_fix,
        q_fix=q_fix,
        p_state=p_state.astype(np.int8),
        q_state=state.q_state,
        pv_state=np.zeros(len(top.pv_bus), dtype=np.int8),  # 0 holds |V|, +-1 at QMAX/QMIN
        q_gen=np.zeros(nb),  # Q [pu] of the slack / PV gens at their buses
        p_slack=np.zeros(len(top.slack_bus)),  # [pu]
        sig=sig,
        hold_isl=np.zeros(ni, dtype=bool),
        hold_bus=np.zeros(nb, dtype=bool),
        sec_hold=np.zeros(ni, dtype=bool),
        gen_bus_held=np.zeros(nb, dtype=bool),
    )
    slots.hold(st, units.p_ref, units.q_ref)
    if slots.has_gens:  # slack P, Q and PV Q: the residual at their buses
        F0, _, _ = model.mismatch(
            st.voltage,
            st.f,
            p_state=st.p_state,
            q_state=st.q_state,
            p_fix=st.p_fix,
            q_fix=st.q_fix,
        )
        st.p_slack = F0.real[top.slack_bus]
        st.q_gen[st.gen_bus_held] = F0.imag[st.gen_bus_held]
    return st


def _lossless_balance(model: IslandModel) -> tuple:
    """The lossless balance (f, shortfall, p_fix) of the start, after the feasibility check
    of :meth:`IslandModel.check_lossless_balance` (which raises where it fails)."""
    demand, f, shortfall, p_fix = model.lossless_balance
    if model.units.limits.any and np.any(
        np.abs(shortfall) > 1e-12 * np.maximum(np.abs(demand), 1.0)
    ):
        model.check_lossless_balance("newton")
    return f.copy(), shortfall.copy(), p_fix.copy()  # the start's arrays change in a solve


def solve_newton(
    model: IslandModel,
    *,
    tolerance_mva: float = 1e-8,
    max_iteration: int = 30,
    init: str = "auto",
    start: dict | None = None,
    numba: bool = True,
    enforce_q_lims: bool = False,
    history: bool = True,
) -> Solution:
    """Solve the islanded power flow by the coupled Newton method (f in the unknowns).

    ``max_iteration`` bounds each Newton solve of the active-set loop; ``iterations`` of the
    result counts the Newton steps of all passes, ``extra["limit_passes"]`` the passes. The
    history has one row per iterate (``iterations + 1``), its column ``limit_pass`` the
    pass (1, 2, ...) whose active set the row's injections follow; where a pass changes the
    set, the row of that iterate shows the new set. The model is not changed: two solves of
    one model give identical results.

    Args:
        model: the island model (:func:`pp_islanded.build_model`).
        tolerance_mva: largest bus P or Q mismatch [MVA] accepted.
        max_iteration: Newton iterations per active-set pass.
        init: "auto", "flat" or "results" (``start``: the previous solution's vm, va [rad],
            f_island [Hz] in ppci order).
        start: see ``init``.
        numba: use pandapower's numba derivatives where available.
        enforce_q_lims: keep the PV gens' Q within their limits (an active set like the
            droop limits').
        history: build the iteration history DataFrame (False: an empty one, e.g. for
            the batch fast path, which does not log it).

    Returns:
        The :class:`~pp_islanded.solution.Solution`.

    Raises:
        IslandInfeasible: an island cannot be balanced within its units' P limits.
    """
    t0 = time.perf_counter()
    lossless = _lossless_balance(model)
    tol = tolerance_mva / model.base_mva
    slots = Unknowns(model)
    st = start_state(model, slots, init, start, tol, lossless)
    gen_lims = bool(enforce_q_lims) and len(model.topology.pv_bus) > 0
    loop = ActiveSetLoop(max_passes=2 * len(model.units.bus) + 10, tol=tol, gen_lims=gen_lims)
    pr = Progress()
    dsbus_dv = dsbus_dv_of(numba)
    while True:  # active-set loop over Newton solves
        converged, message = newton_pass(
            st,
            slots,
            pr,
            tolerance_mva=tolerance_mva,
            max_iteration=max_iteration,
            dsbus_dv=dsbus_dv,
        )
        if not converged or not (model.units.limits.any or gen_lims):
            break
        failed = next_active_set(st, slots, pr, loop)
        if failed is None:
            break
        if failed:
            converged, message = False, failed
            break
    if not converged:
        message += st.model.q_saturation_note(st.q_state, pr.q_d)
    return Solution(
        V=st.voltage,
        f_island=st.f,
        converged=converged,
        iterations=pr.it,
        max_mismatch_mva=pr.mis,
        worst_bus=pr.worst,
        history=(
            numeric_history_frame(pr.history, model.n_island, model.units.index)
            if history
            else pd.DataFrame()
        ),
        elapsed_s=time.perf_counter() - t0,
        algorithm="newton",
        message=message,
        p_state=st.p_state,
        q_state=st.q_state,
        p_fix=st.p_fix,
        q_fix=st.q_fix,
        secondary_signal=st.sig.copy(),
        extra={
            "limit_passes": pr.passes,
            "pv_state": st.pv_state,
            "p_slack": st.p_slack,
            "ybus": pr.ybus if converged else None,  # Y_bus(f) of the solution
        },
    )
