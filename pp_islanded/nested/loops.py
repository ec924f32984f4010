"""The nested method's loops over an explicit state: P loop, Q loop, slack-voltage bisection.

Each function reads :class:`~pp_islanded.nested.state.NestedRun` (fixed) and moves
:class:`~pp_islanded.nested.state.NestedState`; a loop that stops returns False and leaves
its reason in ``state.message``.
"""

from __future__ import annotations

import numpy as np
from pandapower.auxiliary import LoadflowNotConverged

from pp_islanded.exceptions import IslandInfeasible, island_infeasible
from pp_islanded.model import IslandModel
from pp_islanded.nested._compat import shifted_model
from pp_islanded.nested.state import NestedRun, NestedState
from pp_islanded.newton import mismatch
from pp_islanded.solution import history_row


def island_max(values: np.ndarray, island: np.ndarray, n: int) -> np.ndarray:
    """Largest of ``values`` per island (0 where an island has none)."""
    out = np.zeros(n)
    np.maximum.at(out, island, values)
    return out


def with_gens(model: IslandModel, F: np.ndarray) -> np.ndarray:
    """The model mismatch ``F`` [pu] with the ext_grids' and gens' injection: a slack bus of
    a grid-connected island balances (its P and Q are free), a PV bus keeps its P equation
    less its gens' fixed P (its Q is free: pandapower holds its voltage)."""
    if not len(model.slack_bus) and not len(model.pv_bus):
        return F
    F = F.copy()
    F[model.slack_bus] = 0.0
    F[model.pv_bus] = F[model.pv_bus].real - model.pv_p
    return F


def vfix_q(run: NestedRun, model: IslandModel, q_now: np.ndarray, q_sb: np.ndarray) -> np.ndarray:
    """Q [pu] of the nq = 0 units: their injection plus their island slack's Q (the slack
    sits at their bus; in a grid-connected island: plus their gen's Q; NaN for the other
    units)."""
    out = np.where(model.vfix, q_now + q_sb[model.d_island] / model.base_mva, np.nan)
    out[run.gvfix_u] = q_now[run.gvfix_u] + run.wn.q_gvfix
    return out


def power_flow(run: NestedRun, st: NestedState, loop: str) -> None:
    """One inner power flow at the state's f, P, Q and V_sb; records it in the history and
    as the state's last flow (``V``, ``f_pf``, ``p_sb``, ``q_sb``)."""
    model = st.model
    base, ni = model.base_mva, model.n_island
    V, p_sb, q_sb = run.wn.run(st.f, st.p_d, st.q_d, st.vsb)
    q_fix = vfix_q(run, model, st.q_d, q_sb)
    F = with_gens(model, mismatch(model, V, st.f, p_fix=st.p_fix, q_fix=q_fix)[0])
    mis = float(np.max(np.maximum(np.abs(F.real), np.abs(F.imag)))) * base
    extra = {
        "loop": loop,
        "vm_slack_pu": float(st.vsb[0]),
        "p_slack_mw": float(p_sb[0]),
        "q_slack_mvar": float(q_sb[0]),
    }
    if ni > 1:
        for i in range(ni):
            extra[f"vm_slack_pu_{i}"] = float(st.vsb[i])
            extra[f"p_slack_mw_{i}"] = float(p_sb[i])
            extra[f"q_slack_mvar_{i}"] = float(q_sb[i])
    st.history.append(
        history_row(
            run.wn.n_pf - 1, st.f, st.p_d * base, st.q_d * base, model.droop_index, mis, **extra
        )
    )
    st.V, st.f_pf, st.p_sb, st.q_sb = V, st.f.copy(), p_sb, q_sb


def _share_p(run: NestedRun, st: NestedState, open_p: np.ndarray) -> None:
    """Share the slack's P among the units of the ``open_p`` islands: new f (or secondary
    signal), the isochronous units' P, the units' P at the new f."""
    model = st.model
    demand = (
        np.bincount(model.d_island, weights=st.p_d, minlength=model.n_island)
        + st.p_sb / model.base_mva
    )
    if run.sec:  # share P_sb among the participants by alpha at f = f_t
        s_k, st.restorable = model.secondary_balance(demand)
        st.s_sec = np.where(open_p, s_k, st.s_sec)
        model = st.model = shifted_model(model, st.s_sec)
    f_new, shortfall, p_fix_new = model.balance_frequency(demand, return_p_fix=True)
    f_new = np.where(st.restorable, model.f_target, f_new)
    st.f = np.where(open_p, f_new, st.f)
    st.p_fix = np.where(open_p[model.d_island], p_fix_new, st.p_fix)
    st.saturated |= open_p & (shortfall != 0)
    st.p_d = model.limit_droop(*model.droop_pq(np.abs(st.V), st.f, st.p_fix)).p


def p_loop(run: NestedRun, st: NestedState) -> bool:
    """Power flows until every open island's |P_sb| < tol_p (False: the limit was hit)."""
    grid = st.model.grid
    st.saturated = np.zeros(st.model.n_island, dtype=bool)  # units at P limits, P_sb left
    for n_p in range(run.max_it + 1):
        power_flow(run, st, "p")
        open_p = (np.abs(st.p_sb) >= run.tol_p) & ~st.saturated & ~grid
        if not open_p.any():
            return True
        if n_p == run.max_it:
            st.message = f"P loop: |P_slack| >= tol_p_mw after {run.max_it} power flows"
            return False
        _share_p(run, st, open_p)
    return True  # pragma: no cover (the loop returns)


def _droop_q(run: NestedRun, st: NestedState, vm: np.ndarray) -> np.ndarray:
    """The units' Q-V laws (limited) at |V| = ``vm`` [pu]."""
    model = st.model
    q_fix = vfix_q(run, model, st.q_d, st.q_sb)  # the slack's Q to the nq = 0 unit
    return model.limit_droop(*model.droop_pq(vm, st.f, st.p_fix, q_fix)).q


def q_loop(run: NestedRun, st: NestedState) -> bool:
    """Damped Q-V updates until the voltages settle (False: the limit was hit)."""
    model = st.model
    ni = model.n_island
    vm_prev = np.abs(st.V)
    q_dg = _droop_q(run, st, vm_prev)
    for _ in range(run.max_q_it):
        st.q_d = st.q_d + (q_dg - st.q_d) / run.k
        power_flow(run, st, "q")
        vm = np.abs(st.V)
        q_dg = _droop_q(run, st, vm)
        dv = island_max(np.abs(vm - vm_prev), model.bus_island, ni)
        law = island_max(np.abs(q_dg - st.q_d) * model.nq, model.d_island, ni)
        vm_prev = vm
        q_open = run.has_vfix & (np.abs(st.q_sb) >= 0.1 * run.tol_q)
        gv = run.gvfix_u[np.abs(run.wn.q_gvfix) * model.base_mva >= 0.1 * run.tol_q]
        q_open[model.d_island[gv]] = True
        if np.all(np.maximum(dv, law) < run.tol_v) and not q_open.any():
            return True
    st.message = (
        f"Q loop: bus voltages still change by >= tol_vm_pu after "
        f"{run.max_q_it} power flows (damping k={run.k:g})"
    )
    return False


def _infeasible(run: NestedRun, st: NestedState, open_q: np.ndarray) -> None:
    """Raise IslandInfeasible where every unit sits at a P limit and P_sb remains."""
    model = st.model
    short = st.saturated & ~open_q & (np.abs(st.p_sb) >= run.tol_p) & ~model.grid
    if short.any():
        i = int(np.flatnonzero(short)[0])
        p_units = float(st.p_d[model.d_island == i].sum()) * model.base_mva
        raise island_infeasible(
            i,
            p_units + float(st.p_sb[i]),
            p_units,
            lossless=False,
            algorithm="nested",
            iterations=run.wn.n_pf,
            f_hz=st.f,
        )


def bisection_step(run: NestedRun, st: NestedState) -> str:
    """The outer check and one bisection step of V_sb.

    Returns:
        ``"converged"``, ``"continue"`` (another pass) or ``"stop"`` (message set).
    """
    grid = st.model.grid
    open_q = (np.abs(st.q_sb) >= run.tol_q) & ~grid & ~run.has_pv  # a gen takes Q_sb there
    if not open_q.any() and np.all(np.abs(st.p_sb[~grid]) < run.tol_p):
        return "converged"
    _infeasible(run, st, open_q)
    open_q &= ~run.has_vfix  # V_sb = vm_ref of the nq = 0 unit: no bisection there
    if not open_q.any():
        return "continue"  # only the P loop or an nq = 0 island's Q loop is still open
    q_sb, vsb = st.q_sb, st.vsb
    stuck = open_q & (q_sb < 0) & (vsb >= run.hi_start)
    if stuck.any():
        st.message = (
            f"Q_slack < 0 at the top of the slack-voltage search interval "
            f"({run.hi_start[stuck][0]:.4g} pu) in island "
            f"{int(np.flatnonzero(stuck)[0])}: raise vm_max_pu"
        )
        return "stop"
    st.hi = np.where(open_q & (q_sb > 0), vsb, st.hi)
    st.lo = np.where(open_q & (q_sb < 0), vsb, st.lo)
    collapsed = open_q & (st.hi - st.lo <= 1e-13 * np.maximum(st.hi, 1.0))
    if collapsed.any():
        st.message = (
            f"the slack-voltage bisection interval collapsed at "
            f"{vsb[collapsed][0]:.6g} pu with Q_slack = "
            f"{q_sb[collapsed][0]:.3g} MVAr: the solution lies outside "
            f"[vm_min_pu, vm_max_pu] or tol_q_mvar is below the inner power "
            f"flows' accuracy"
        )
        return "stop"
    st.vsb = np.where(open_q, 0.5 * (st.lo + st.hi), vsb)
    return "continue"


def run_loops(run: NestedRun, st: NestedState) -> None:
    """Outer passes (P loop, Q loop, bisection) until converged or stopped."""
    while st.outer < run.max_outer:
        st.outer += 1
        try:
            if not p_loop(run, st) or not q_loop(run, st):
                return
        except IslandInfeasible:
            raise
        except LoadflowNotConverged as err:
            st.message = f"an inner pandapower power flow did not converge ({err})"
            return
        status = bisection_step(run, st)
        if status != "continue":
            st.converged = status == "converged"
            return
    st.message = (
        f"no convergence after {run.max_outer} outer iterations "
        f"(max_outer_iteration; bisection of the slack voltage)"
    )
