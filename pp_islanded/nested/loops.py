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
from pp_islanded.nested.bracket import retreat, voltage_step
from pp_islanded.nested.state import NestedRun, NestedState
from pp_islanded.solution import history_row

#: The Q loop accepts a stall (STALL_FLOWS flows without a new best) within STALL_FACTOR
#: times its tolerance: the inner flows' own accuracy then limits what it can reach.
STALL_FLOWS = 6
STALL_FACTOR = 100.0

#: A Q-loop step whose inner power flow fails is halved at most this many times.
STEP_HALVINGS = 6


def island_max(values: np.ndarray, island: np.ndarray, n: int) -> np.ndarray:
    """Largest of ``values`` per island (0 where an island has none)."""
    out = np.zeros(n)
    np.maximum.at(out, island, values)
    return out


def with_gens(model: IslandModel, F: np.ndarray) -> np.ndarray:
    """The model mismatch ``F`` [pu] with the ext_grids' and gens' injection: a slack bus of
    a grid-connected island balances (its P and Q are free), a PV bus keeps its P equation
    less its gens' fixed P (its Q is free: pandapower holds its voltage)."""
    if not len(model.topology.slack_bus) and not len(model.topology.pv_bus):
        return F
    F = F.copy()
    F[model.topology.slack_bus] = 0.0
    F[model.topology.pv_bus] = F[model.topology.pv_bus].real - model.topology.pv_p
    return F


def vfix_q(run: NestedRun, model: IslandModel, q_now: np.ndarray, q_sb: np.ndarray) -> np.ndarray:
    """Q [pu] of the nq = 0 units: their injection plus their island slack's Q (the slack
    sits at their bus; in a grid-connected island: plus their gen's Q; NaN for the other
    units)."""
    out = np.where(model.units.vfix, q_now + q_sb[model.units.island] / model.base_mva, np.nan)
    out[run.gvfix_u] = q_now[run.gvfix_u] + run.wn.q_gvfix
    return out


def _implicit_law(run: NestedRun, st: NestedState) -> tuple[np.ndarray, np.ndarray]:
    """The units' (limited) Q-V laws at the last flow's |V| and their slopes -dQ/d|V| [pu]
    (1/nq on the law, 0 at a Q limit and for nq = 0 units)."""
    model = st.model
    q_fix = vfix_q(run, model, st.q_d, st.q_sb)
    lim = model.limit_droop(*model.droop_pq(np.abs(st.V), st.f, st.p_fix, q_fix))
    slope = np.where(lim.q_state == 0, model.units.inv_nq, 0.0)
    return lim.q, slope


def power_flow(run: NestedRun, st: NestedState, loop: str, blend: float = 1.0) -> None:
    """One inner power flow at the state's f, P, Q and V_sb; records it in the history and
    as the state's last flow (``V``, ``f_pf``, ``p_sb``, ``q_sb``). With ``run.implicit``
    (``k="auto"``) the units' Q-V laws enter the flow linearised at the last |V| (a move
    ``blend`` of the way from the present Q), and ``q_d`` becomes the Q they inject."""
    model = st.model
    base, ni = model.base_mva, model.n_island
    if run.implicit:  # the Q-V laws linearised inside the flow (WorkingNet.run)
        q_law, slope = _implicit_law(run, st)
        q_old = st.q_d
        q_try = q_old + blend * (q_law - q_old)
        V, p_sb, q_sb = run.wn.run(
            st.f,
            st.p_d,
            q_try,
            st.vsb,
            settle=False,  # the dependent loads settle with the loops (the laws are inside)
            slope=blend * slope,
            vm0=np.abs(st.V)[model.units.bus],
        )
        st.q_d = run.wn.q_eff.copy()
    else:
        V, p_sb, q_sb = run.wn.run(st.f, st.p_d, st.q_d, st.vsb)
    q_fix = vfix_q(run, model, st.q_d, q_sb)
    F = with_gens(model, model.mismatch(V, st.f, p_fix=st.p_fix, q_fix=q_fix)[0])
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
            run.wn.n_pf - 1, st.f, st.p_d * base, st.q_d * base, model.units.index, mis, **extra
        )
    )
    st.V, st.f_pf, st.p_sb, st.q_sb = V, st.f.copy(), p_sb, q_sb


def _share_p(run: NestedRun, st: NestedState, open_p: np.ndarray) -> None:
    """Share the slack's P among the units of the ``open_p`` islands: new f (or secondary
    signal), the isochronous units' P, the units' P at the new f."""
    model = st.model
    demand = (
        np.bincount(model.units.island, weights=st.p_d, minlength=model.n_island)
        + st.p_sb / model.base_mva
    )
    if run.sec:  # share P_sb among the participants by alpha at f = f_t
        s_k, st.restorable = model.secondary_balance(demand)
        st.s_sec = np.where(open_p, s_k, st.s_sec)
        model = st.model = model.with_secondary_signal(st.s_sec)
    f_new, shortfall, p_fix_new = model.balance_frequency(demand, return_p_fix=True)
    f_new = np.where(st.restorable, model.secondary.f_target, f_new)
    if run.implicit and not run.sec:
        f_new = _secant_frequency(st, f_new, open_p & (model.units.island_iso < 0))
        hold = open_p & (model.units.island_iso >= 0) & (f_new == st.f)
        iso = model.units.island_iso[hold]  # isochronous units holding f: secant on their P
        if len(iso):
            x, g_prev = st.p_iso_prev
            g = np.zeros(model.n_island)
            g[hold] = p_fix_new[iso] - st.p_fix[iso]
            p_new = _secant(np.where(hold, 0.0, np.nan), st.p_fix, iso, hold, g, x, g_prev)
            st.p_iso_prev = (np.where(hold, _at(st.p_fix, iso, hold), np.nan), g)
            p_fix_new = p_fix_new.copy()
            p_fix_new[iso] = np.where(np.isfinite(p_new[hold]), p_new[hold], p_fix_new[iso])
    st.f = np.where(open_p, f_new, st.f)
    st.p_fix = np.where(open_p[model.units.island], p_fix_new, st.p_fix)
    st.saturated |= open_p & (shortfall != 0)
    st.p_d = model.limit_droop(*model.droop_pq(np.abs(st.V), st.f, st.p_fix)).p


def _secant_frequency(st: NestedState, f_new: np.ndarray, use: np.ndarray) -> np.ndarray:
    """The P loop's update f <- f_new (the study's sharing) as a fixed point g(f) = f_new - f
    = 0, solved by secant steps where two passes show a slope g' in [-20, -0.05] (the
    study's step oscillates for g' < -1 and crawls for g' near 0); else f_new."""
    g = f_new - st.f
    f_prev, g_prev = st.p_prev
    with np.errstate(divide="ignore", invalid="ignore"):
        slope = (g - g_prev) / (st.f - f_prev)
        f_sec = st.f - g / slope
    ok = use & np.isfinite(f_sec) & (slope <= -0.05) & (slope >= -20.0)
    st.p_prev = (st.f.copy(), g)
    return np.where(ok, f_sec, f_new)


def _at(values: np.ndarray, units: np.ndarray, islands: np.ndarray) -> np.ndarray:
    """Per island: ``values`` of the given ``units`` at the ``islands`` mask, NaN elsewhere."""
    out = np.full(len(islands), np.nan)
    out[islands] = values[units]
    return out


def _secant(
    out: np.ndarray,
    p_fix: np.ndarray,
    iso: np.ndarray,
    hold: np.ndarray,
    g: np.ndarray,
    x_prev: np.ndarray | None,
    g_prev: np.ndarray | None,
) -> np.ndarray:
    """Secant step on the isochronous units' P fixed point (as :func:`_secant_frequency`):
    per island the new P, NaN where the step is not taken."""
    x = _at(p_fix, iso, hold)
    if x_prev is None:
        return out * np.nan
    with np.errstate(divide="ignore", invalid="ignore"):
        slope = (g - g_prev) / (x - x_prev)
        p_sec = x - g / slope
    ok = hold & np.isfinite(p_sec) & (slope <= -0.05) & (slope >= -20.0)
    return np.where(ok, p_sec, np.nan)


def p_loop(run: NestedRun, st: NestedState) -> bool:
    """Power flows until every open island's |P_sb| < tol_p (False: the limit was hit)."""
    grid = st.model.topology.grid
    st.saturated = np.zeros(st.model.n_island, dtype=bool)  # units at P limits, P_sb left
    st.p_prev = (np.full(st.model.n_island, np.nan), np.full(st.model.n_island, np.nan))
    st.p_iso_prev = (None, None)
    for n_p in range(run.max_it + 1):
        if run.implicit:
            implicit_flow(run, st, "p")
        else:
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


def _observe_modes(st: NestedState, r: np.ndarray, r_old: np.ndarray) -> float | None:
    """Learn the Q loop's modes from one damped step (for the failure hint); the damping
    they call for.

    With r, r' the Q-V law residuals [pu V] before and after a damped step, a linear loop
    contracts each mode by 1 - a / k, and rho = <r', r> / <r, r> gives a = k (1 - rho) of
    the dominant one: rho < 0 (oscillation) shows a mode with a > k, 0 < rho < 1 one with
    a < k (kept in ``st.a_seen`` for the whole solve). The damping that contracts all modes
    between the smallest and largest a seen fastest is k = (a_min + a_max) / 2; with one
    side seen only, k = that a; nothing learnt without contraction (rho >= 1). Clipped to
    [1, 1000].
    Returns None where the step tells nothing (zero residual).
    """
    rr = float(r_old @ r_old)
    if rr <= 0:
        return None
    rho = float(r @ r_old) / rr
    a = st.k * (1.0 - rho)
    if not np.isfinite(a) or rho >= 1.0:
        return None  # no contraction at all: more damping would not help (the retry does)
    lo, hi = st.a_seen
    if rho < 0:
        hi = a if not np.isfinite(hi) else max(hi, a)
    else:
        lo = a if not np.isfinite(lo) else min(lo, a)
    st.a_seen = (lo, hi)
    k = 0.5 * (lo + hi) if np.isfinite(lo) and np.isfinite(hi) else (hi if np.isfinite(hi) else lo)
    return float(min(max(k, 1.0), 1000.0))


def _damped_step(run: NestedRun, st: NestedState, step: np.ndarray) -> bool:
    """Q <- Q + ``step`` and a power flow; where that flow fails, the step is halved back
    toward the last converged Q (at most STEP_HALVINGS times; then the flow's error is
    raised). Returns whether the full step was taken."""
    q_old = st.q_d.copy()
    for n in range(STEP_HALVINGS + 1):
        st.q_d = q_old + step
        try:
            power_flow(run, st, "q")
            return n == 0
        except LoadflowNotConverged:
            st.q_d = q_old
            if n == STEP_HALVINGS:
                raise
        step = 0.5 * step
        st.halvings += 1


def implicit_flow(run: NestedRun, st: NestedState, loop: str) -> None:
    """A power flow with the Q-V laws inside (``run.implicit``); where it fails, the move
    toward the laws is halved (at most STEP_HALVINGS times; then the error is raised)."""
    for n in range(STEP_HALVINGS + 1):
        try:
            power_flow(run, st, loop, blend=0.5**n)
            return
        except LoadflowNotConverged:
            if n == STEP_HALVINGS:
                raise
            st.halvings += 1


def q_loop(run: NestedRun, st: NestedState) -> bool:
    """Damped Q-V updates until the voltages settle (False: the limit was hit)."""
    model = st.model
    ni = model.n_island
    vm_prev = np.abs(st.V)
    q_dg = _droop_q(run, st, vm_prev)
    r_old = None
    best, stalled = np.inf, 0
    for _ in range(run.max_q_it):
        r = (q_dg - st.q_d) * model.units.nq
        if (
            not run.implicit
            and r_old is not None
            and np.max(np.abs(r_old)) > 10.0 * np.min(run.tol_v)
        ):
            _observe_modes(st, r, r_old)  # (below: rounding noise, nothing to learn)
        if run.implicit:
            implicit_flow(run, st, "q")
        else:  # (a halved step tells nothing about the modes of the loop at k)
            r_old = r if _damped_step(run, st, (q_dg - st.q_d) / st.k) else None
        vm = np.abs(st.V)
        q_dg = _droop_q(run, st, vm)
        dv = island_max(np.abs(vm - vm_prev), model.topology.bus_island, ni)
        law = island_max(np.abs(q_dg - st.q_d) * model.units.nq, model.units.island, ni)
        vm_prev = vm
        q_open = run.has_vfix & (np.abs(st.q_sb) >= 0.1 * run.tol_q)
        gv = run.gvfix_u[np.abs(run.wn.q_gvfix) * model.base_mva >= 0.1 * run.tol_q]
        q_open[model.units.island[gv]] = True
        if np.all(np.maximum(dv, law) < run.tol_v) and not q_open.any():
            return True
        # stalled at what the inner flows resolve: no progress for STALL_FLOWS flows while
        # within STALL_FACTOR of the tolerance (accepted; the outer tolerances still apply)
        err = float(np.max(np.maximum(dv, law) / run.tol_v))
        best, stalled = (err, 0) if err < best else (best, stalled + 1)
        if stalled >= STALL_FLOWS and best < STALL_FACTOR and not q_open.any():
            return True
    st.message = (
        f"Q loop: bus voltages still change by >= tol_vm_pu after "
        f"{run.max_q_it} power flows (damping k={st.k:g}{', adapted' if run.k_auto else ''})"
    )
    return False


def _infeasible(run: NestedRun, st: NestedState, open_q: np.ndarray) -> None:
    """Raise IslandInfeasible where every unit sits at a P limit and P_sb remains."""
    model = st.model
    short = st.saturated & ~open_q & (np.abs(st.p_sb) >= run.tol_p) & ~model.topology.grid
    if short.any():
        i = int(np.flatnonzero(short)[0])
        p_units = float(st.p_d[model.units.island == i].sum()) * model.base_mva
        raise island_infeasible(
            i,
            p_units + float(st.p_sb[i]),
            p_units,
            lossless=False,
            algorithm="nested",
            iterations=run.wn.n_pf,
            f_hz=st.f,
        )


def outer_check(run: NestedRun, st: NestedState) -> str:
    """After a pass: converged, or the slack-voltage search's next step.

    Returns:
        ``"converged"``, ``"continue"`` (another pass) or ``"stop"`` (message set).
    """
    grid = st.model.topology.grid
    open_q = (np.abs(st.q_sb) >= run.tol_q) & ~grid & ~run.has_pv  # a gen takes Q_sb there
    p_done = np.all(np.abs(st.p_sb[~grid]) < run.tol_p)
    if not (open_q & ~st.accepted).any() and p_done:
        return "converged"
    _infeasible(run, st, open_q)
    open_q &= ~run.has_vfix & ~st.accepted  # V_sb = vm_ref of an nq = 0 unit: no search
    if not open_q.any():
        return "continue"  # only the P loop or an nq = 0 island's Q loop is still open
    status = voltage_step(run, st, open_q)
    if status == "continue" and not (open_q & ~st.accepted).any() and p_done:
        return "converged"  # every searched island accepted its bracket
    return status


def _q_loop_once(run: NestedRun, st: NestedState) -> str:
    """The Q loop: ``"ok"`` or the reason it failed."""
    try:
        if q_loop(run, st):
            return "ok"
        return st.message
    except LoadflowNotConverged as err:
        return f"an inner pandapower power flow did not converge in the Q loop ({err})"


def _one_pass(run: NestedRun, st: NestedState) -> str:
    """P loop and Q loop: ``"ok"``, or the reason they failed."""
    try:
        if not p_loop(run, st):
            return st.message
    except IslandInfeasible:
        raise
    except LoadflowNotConverged as err:
        return f"an inner pandapower power flow did not converge in the P loop ({err})"
    return _q_loop_once(run, st)


def run_loops(run: NestedRun, st: NestedState) -> None:
    """Outer passes (P loop, Q loop, slack-voltage search) until converged or stopped; a
    failed pass is undone and retried with half the slack-voltage step."""
    while st.outer < run.max_outer:
        st.outer += 1
        reason = _one_pass(run, st)
        if reason != "ok":
            st.message = ""
            if not retreat(run, st, reason):
                return
            continue
        status = outer_check(run, st)
        if status != "continue":
            st.converged = status == "converged"
            return
    st.message = (
        f"no convergence after {run.max_outer} outer iterations "
        f"(max_outer_iteration; slack-voltage search)"
    )
