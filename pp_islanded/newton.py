"""Coupled Newton-Raphson solver with the island frequencies in the unknowns.

Buses include the internal buses of droop units with a virtual impedance, which are ordinary
buses of the model (:mod:`pp_islanded.virtual_impedance`): no special case here.

Unknowns: the voltage angle of every bus except one reference bus per island (the bus of the
island's first in-service droop unit in ``net.droop`` order, angle 0), the voltage magnitude
of every bus, and one frequency f_k per island.

Equations, per bus i (complex, split into P and Q), all in pu:

    F_i = V_i conj(sum_j Y_ij(f) V_j) - S_load,i(|V_i|) - sum_{d at i} (P_d + j Q_d) = 0
    P_d = p_ref_d + (f_ref_d - f_k) / mp_d,     Q_d = q_ref_d + (vm_ref_d - |V_i|) / nq_d

Jacobian: the usual dS/dVa, dS/dVm (``dSbus_dV``), minus the load and droop derivatives on
the diagonal (d S_load/d|V| = s_i + 2 s_z |V|, dQ_d/d|V| = -1/nq_d), and one column per
island: dF/df_k = diag(V) conj(dY/df V) on island k's rows, plus 1/mp_d on the P rows of its
units. Solved with sparse LU (``scipy.sparse.linalg.spsolve``).

Isochronous units (``mp_hz_per_mw = 0``, at most one per island) and voltage-holding units
(``nq_pu_per_mvar = 0``, at most one per bus): while an isochronous unit is off its P limits
its island's f_k is fixed at its f_ref and its P (pu) takes f_k's place in the unknowns (the
column dF_P/dP_iso = -1 at its bus, -j dQ/dP on the Q row where its Q sits on its rating's
circle; no dY/df term, f being fixed); while a voltage-holding unit is off its Q limits its
bus |V| is fixed at vm_ref and its Q takes |V|'s place (dF_Q/dQ = -1 at its bus). At a limit
the unit injects the limit and f_k (|V|) is an unknown again; the active set below decides,
with the rule of :meth:`~pp_islanded.model.IslandModel.limit_droop`.

Secondary frequency control (``secondary="frequency"``, :meth:`IslandModel.configure_secondary`):
in an island k with a target f_t,k the units follow P_d = p_ref_d + alpha_d s_k +
(f_ref_d - f_k)/mp_d; while at least one participating unit (alpha_d > 0) is on its P law
f_k is fixed at f_t,k and the island's signal s_k [pu] takes f_k's place in the unknowns
(the pattern of the isochronous unit): column dF_P/ds_k = -alpha_d at the participants'
buses (-j alpha_d dQ/dP on the Q row where a Q sits on its rating's circle), no dY/df term.
A participant at a P limit drops out of that column. When every participant sits at a P
limit the island cannot be restored: s_k stays where it was (the participants keep their
limits), f_k is an unknown again and the others' primary droop sets it. The start takes
s_k from the lossless balance (:meth:`IslandModel.secondary_balance`).

Droop limits (``p_min_mw``, ``p_max_mw``, ``q_min_mvar``, ``q_max_mvar``, ``sn_mva``): an
active-set loop around the Newton solve, like pandapower's ``enforce_q_lims`` but in both
directions. The active set (:class:`pp_islanded.model.DroopState`) starts from the limit rule
(:meth:`~pp_islanded.model.IslandModel.limit_droop`) at the initial state (an island left
without a unit on its P law starts with all its units on their laws); a unit at a P
limit injects the limit (its 1/mp leaves the frequency column), a unit at a Q limit injects
the limit (its 1/nq leaves the diagonal; a Q held at the rating's circle
sqrt(sn^2 - P^2) gets dQ/dP * dP/df in the frequency column). After each converged solve
the rule is applied to the law values with hysteresis ``tolerance_mva``; when it changes the
set, the next solve starts from the last state. If a set repeats, only the unit farthest
from its rule changes per pass (no chattering). Ends when the set is its own fixed point:
every unit on its law within its limits, or at a limit with its law asking beyond it.
Before iterating, and whenever every unit of an island would sit at a P limit, an
infeasible island raises :class:`~pp_islanded.exceptions.IslandInfeasible`.

Grid-connected islands (an in-service ext_grid or slack gen; ``model.grid``): f_k = net.f_hz
is fixed and the P of the island's reference slack bus takes f_k's place (column
dF_P/dP_s = -1 at that bus); every slack bus has |V| = vm_pu and angle va_degree fixed, its
Q takes |V|'s place (dF_Q/dQ_s = -1), and a further slack bus of the same island has its P
take its angle's place (dF_P/dP_s = -1 in its angle column). A PV gen bus holding its
voltage: |V| = vm_pu fixed, the gens' Q takes its place (dF_Q/dQ_b = -1); the gens' fixed P
enters the specified injection. With ``enforce_q_lims`` the PV buses join the active set
(:func:`_pv_states`). P_s, Q_s, Q_b start at the bus residuals of the initial state.
"""

from __future__ import annotations

import time
import warnings

import numpy as np
from pandapower.pypower.idx_brch import BR_X
from pandapower.pypower.makeBdc import makeBdc
from scipy.sparse import bmat, csr_matrix
from scipy.sparse.linalg import MatrixRankWarning, spsolve

from pp_islanded.model import IslandModel
from pp_islanded.solution import Solution, history_frame, history_row

#: Reactance [pu] the DC start gives branches without one (makeBdc divides by x).
_DC_ZERO_X_PU = 1e-6


def _dsbus_dv(use_numba: bool):
    if use_numba:
        try:
            from pandapower.pf.dSbus_dV_numba import dSbus_dV

            return dSbus_dV
        except ImportError:  # pragma: no cover - numba missing
            pass
    from pandapower.pypower.dSbus_dV import dSbus_dV

    return dSbus_dV


def mismatch(
    model: IslandModel,
    V: np.ndarray,
    f_island: np.ndarray,
    Ybus=None,
    p_state=None,
    q_state=None,
    p_fix=None,
    q_fix=None,
    s_gen=None,
):
    """Complex bus mismatch F [pu] and the droop units' (P, Q) [pu] at (V, f).

    The units inject per the active set ``p_state``, ``q_state``; None: the limit rule at
    (V, f) (:meth:`~pp_islanded.model.IslandModel.limit_droop`). ``p_fix``, ``q_fix`` [pu]:
    the P of isochronous and the Q of voltage-holding units (NaN where not holding).
    ``s_gen`` [pu, per bus]: the injection of ext_grids and gens (None: none).
    """
    p_d, q_d = model.droop_injection(np.abs(V), f_island, p_state, q_state, p_fix, q_fix)[:2]
    return model.bus_residual(V, f_island, p_d, q_d, Ybus, s_gen), p_d, q_d


def initial_state(model: IslandModel, init: str, start: dict | None = None):
    """(vm, va [rad], f_island [Hz], p_fix [pu]) to start from.

    ``p_fix``: the isochronous units' P of the lossless balance
    (:meth:`IslandModel.balance_frequency`; NaN for the other units).

    ``"flat"``: 1 pu, f = net.f_hz, angles 0 but for the transformers' phase shifts (a DC
    power flow without load). ``"auto"``: 1 pu, angles of a DC power flow, f from the
    lossless power balance of the droop laws (:meth:`IslandModel.balance_frequency`).
    ``"results"``: ``start`` (the previous solution) where available, else ``"auto"``.
    """
    nb = model.n_bus
    vm = np.ones(nb)
    f_lossless, _, p_fix = model.balance_frequency(model.lossless_demand(), return_p_fix=True)
    if init == "flat":
        f = np.full(model.n_island, model.f_nom)
        va = dc_angles(model, f, with_load=False)
    else:
        f = f_lossless
        va = dc_angles(model, f, p_fix=p_fix)
    if init == "results" and start is not None:
        ok = np.isfinite(start["vm"]) & np.isfinite(start["va"])
        vm[ok] = start["vm"][ok]
        va[ok] = start["va"][ok]
        # buses without a previous result (e.g. pandapower's auxiliary buses at open line
        # switches) start from a neighbour's voltage
        fb, tb = model.branches.f_bus, model.branches.t_bus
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
    model: IslandModel, f_island: np.ndarray, with_load: bool = True, p_fix=None
) -> np.ndarray:
    """Voltage angles [rad] of a DC power flow at the droop units' lossless dispatch.

    B theta = P - P_shift (pandapower's ``makeBdc``), theta = 0 at each island's reference.
    With ``with_load=False`` P = 0: the angles carry only the transformer phase shifts.
    """
    nb = model.n_bus
    ones = np.ones(nb)
    p = np.zeros(nb)
    if with_load:
        p = model.load_injection(ones).real - model.gs
        p = p + model.C_droop @ model.limit_droop(*model.droop_pq(ones, f_island, p_fix)).p
        p[model.pv_bus] += model.pv_p
    branch = model.ppci["branch"]
    zero_x = branch[:, BR_X].real == 0  # e.g. a purely resistive virtual impedance
    if zero_x.any():  # no angle drop across it in the DC approximation
        branch = branch.copy()
        branch[zero_x, BR_X] = _DC_ZERO_X_PU
    Bbus, _, Pbusinj, _, _ = makeBdc(model.ppci["bus"], branch)
    pvpq = np.setdiff1d(np.arange(nb), model.ref_bus)
    va = np.zeros(nb)
    if len(pvpq):
        with warnings.catch_warnings():
            warnings.simplefilter("error", MatrixRankWarning)
            try:
                va[pvpq] = spsolve(Bbus[pvpq][:, pvpq].tocsc(), (p - Pbusinj)[pvpq])
            except (MatrixRankWarning, RuntimeError, FloatingPointError):
                return np.zeros(nb)
    return va if np.all(np.isfinite(va)) else np.zeros(nb)


def solve_newton(
    model: IslandModel,
    *,
    tolerance_mva: float = 1e-8,
    max_iteration: int = 30,
    init: str = "auto",
    start: dict | None = None,
    numba: bool = True,
    enforce_q_lims: bool = False,
) -> Solution:
    """Solve the islanded power flow by the coupled Newton method (see module docstring).

    ``max_iteration`` bounds each Newton solve of the active-set loop; ``iterations`` of the
    result counts the Newton steps of all passes, ``extra["limit_passes"]`` the passes. The
    history has one row per iterate (``iterations + 1``), its column ``limit_pass`` the
    pass (1, 2, ...) whose active set the row's injections follow; where a pass changes the
    set, the row of that iterate shows the new set.

    ``enforce_q_lims``: keep the PV gens' Q within their limits (an active set like the
    droop limits': a gen at a limit injects it and its bus voltage goes free; it returns to
    holding its voltage when the voltage passes the set-point).

    Raises:
        IslandInfeasible: an island cannot be balanced within its units' P limits.
    """
    t0 = time.perf_counter()
    model.check_lossless_balance("newton")
    dSbus_dV = _dsbus_dv(numba)
    nb, ni = model.n_bus, model.n_island
    base = model.base_mva
    sec = model.secondary_any
    if sec:  # secondary control: the island signals s_k of the lossless balance at f_t
        model.set_secondary(model.secondary_balance(model.lossless_demand())[0])
    vm, va, f, p_fix = initial_state(model, init, start)
    ref = np.zeros(nb, dtype=bool)
    ref[model.ref_bus] = True
    va -= va[model.ref_bus][model.bus_island]  # reference angle 0 in every island
    va += model.ref_va[model.bus_island]  # ... or the slack's va_degree
    pvpq = np.flatnonzero(~ref)
    npvpq = len(pvpq)
    # -- ext_grids / slack gens and PV gens (per bus). A slack bus has |V| and angle fixed:
    # its Q replaces |V| in the unknowns (column dF_Q/dQ = -1), its P replaces the island's
    # f (reference slack; the island's f is net.f_hz) or its angle (further slacks of the
    # island; column dF_P/dP = -1). A PV bus holding its voltage: its gens' Q replaces |V|.
    sl_bus = model.slack_bus
    sl_extra = model.slack_extra
    sl_ref = ~sl_extra
    vm[sl_bus] = model.slack_vm
    va[sl_bus] = model.slack_va
    extra_bus = sl_bus[sl_extra]
    extra_col = np.searchsorted(pvpq, extra_bus)  # their angle columns among pvpq
    free_va = np.ones(npvpq, dtype=bool)
    free_va[extra_col] = False
    if len(extra_bus):
        keep_va = csr_matrix(
            (free_va.astype(float), (np.arange(npvpq), np.arange(npvpq))), shape=(npvpq, npvpq)
        )
        col_p_extra = csr_matrix(
            (-np.ones(len(extra_bus)), (extra_bus, extra_col)), shape=(nb, npvpq)
        )
    has_gens = bool(len(sl_bus) or len(model.pv_bus))
    grid_isl = np.flatnonzero(model.grid)
    pv_bus = model.pv_bus
    pv_state = np.zeros(len(pv_bus), dtype=np.int8)  # 0 holds |V|, +1 / -1 at QMAX / QMIN
    gen_lims = bool(enforce_q_lims) and len(pv_bus) > 0
    vm[pv_bus] = model.pv_vm
    gen_bus_held = np.zeros(nb, dtype=bool)
    p_slack = np.zeros(len(sl_bus))  # [pu], set to the bus residual at the start
    q_gen = np.zeros(nb)  # Q [pu] of the slack / PV gens at their buses

    def s_gen_of():
        """Injection of the ext_grids and gens per bus [pu] (None without any)."""
        if not has_gens:
            return None
        out = np.zeros(nb, dtype=complex)
        q_pv = np.where(
            pv_state > 0, model.pv_qmax, np.where(pv_state < 0, model.pv_qmin, q_gen[pv_bus])
        )
        out[pv_bus] = model.pv_p + 1j * q_pv
        out[sl_bus] += p_slack + 1j * q_gen[sl_bus]
        return out

    rows_f = np.arange(nb)
    tol_state = tolerance_mva / base
    # isochronous units (mp = 0) holding f: their P replaces f_k in the unknowns; units
    # with nq = 0 holding |V|: their Q replaces |V| of their bus (validate.py: at most one
    # per bus). p_fix / q_fix hold those unknowns (NaN for units not holding).
    iso_u = np.flatnonzero(model.iso)
    vfix_u = np.flatnonzero(model.vfix)
    q_fix = np.where(model.vfix, model.q_ref, np.nan)
    state = model.limit_droop(*model.droop_pq(vm, f, p_fix, q_fix), tol=tol_state)
    p_state, q_state = state.p_state, state.q_state
    # an island without a unit on its P law has no frequency equation: start its units on
    # their laws (e.g. init="flat", f = net.f_hz, below every unit's p_min)
    free = np.bincount(model.d_island, weights=(p_state == 0), minlength=ni)
    # (a grid-connected island's slack balances it: its units keep the rule's state)
    p_state = np.where(
        (free[model.d_island] == 0) & ~model.grid[model.d_island], 0, p_state
    ).astype(np.int8)
    hold_isl = np.zeros(ni, dtype=bool)
    hold_bus = np.zeros(nb, dtype=bool)
    sec_hold = np.zeros(ni, dtype=bool)  # secondary islands with f held at the target

    def hold(p_now, q_now):
        """Fix f / |V| where an isochronous / voltage-holding unit is off its limits;
        its P / Q (from ``p_now`` / ``q_now`` where not yet known) becomes the unknown.
        Likewise at slack buses (always) and PV buses holding their voltage."""
        nonlocal p_fix, q_fix
        on_p = model.iso & (p_state == 0)
        on_q = model.vfix & (q_state == 0)
        p_fix = np.where(on_p, np.where(np.isfinite(p_fix), p_fix, p_now), np.nan)
        q_fix = np.where(on_q, np.where(np.isfinite(q_fix), q_fix, q_now), np.nan)
        hold_isl[:] = False
        hold_isl[model.d_island[on_p]] = True
        f[model.d_island[on_p]] = model.f_ref[on_p]
        hold_bus[:] = False
        hold_bus[model.d_bus[on_q]] = True
        vm[model.d_bus[on_q]] = model.vm_ref[on_q]
        if sec:  # f_k = f_t while a participant is on its law; s_k replaces f_k
            sec_hold[:] = model.secondary_holding(p_state)
            hold_isl[sec_hold] = True
            f[sec_hold] = model.f_target[sec_hold]
        hold_isl[grid_isl] = True
        f[grid_isl] = model.f_nom
        gen_bus_held[:] = False
        gen_bus_held[sl_bus] = True
        gen_bus_held[pv_bus[pv_state == 0]] = True
        hold_bus[gen_bus_held] = True
        vm[pv_bus[pv_state == 0]] = model.pv_vm[pv_state == 0]

    hold(model.p_ref, model.q_ref)
    if has_gens:  # slack P, Q and PV Q: the residual at their buses
        V = vm * np.exp(1j * va)
        F0, _, _ = mismatch(model, V, f, p_state=p_state, q_state=q_state, p_fix=p_fix, q_fix=q_fix)
        p_slack = F0.real[sl_bus]
        q_gen[gen_bus_held] = F0.imag[gen_bus_held]
    max_passes = 2 * len(model.d_bus) + 10
    seen: set[bytes] = set()
    one_at_a_time = False
    history = []
    converged = False
    message = ""
    it = 0
    passes = 0
    while True:  # active-set loop over Newton solves
        passes += 1
        it_pass = 0
        converged = False
        while True:
            V = vm * np.exp(1j * va)
            Ybus, dY = model.ybus_and_derivative(f)
            p_d, q_d, dp_df, dq_dvm, dq_df, dq_dp = model.droop_injection(
                vm, f, p_state, q_state, p_fix, q_fix
            )
            F = model.bus_residual(V, f, p_d, q_d, Ybus, s_gen_of())
            absF = np.maximum(np.abs(F.real), np.abs(F.imag))
            worst = int(np.argmax(absF)) if nb else 0
            mis = float(absF[worst]) * base if nb else 0.0
            row = history_row(
                it, f, p_d * base, q_d * base, model.droop_index, mis, limit_pass=passes
            )
            if it_pass == 0 and passes > 1:
                history[-1] = row  # the same iterate, now with the new active set
            else:
                history.append(row)
            if not np.isfinite(mis):
                message = "the iteration diverged (non-finite mismatch)"
                break
            if mis < tolerance_mva:
                converged = True
                break
            if it_pass >= max_iteration:
                message = f"no convergence after {max_iteration} iterations"
                break
            dS_dVm, dS_dVa = dSbus_dV(Ybus, V)
            # dependent loads (net.load_dependency): dS/d|V| on the diagonal, dS/df in the
            # island's frequency column
            _, dep_dvm, dep_df = model.dependent_injection(vm, f)
            diag_vm = model.s_i + 2.0 * model.s_z * vm + dep_dvm + 1j * (model.C_droop @ dq_dvm)
            dF_dVm = dS_dVm - csr_matrix((diag_vm, (rows_f, rows_f)), shape=(nb, nb))
            if hold_bus.any():  # |V_b| fixed: the column of Q_b, dF_Q/dQ_b = -1
                keep = csr_matrix(((~hold_bus).astype(float), (rows_f, rows_f)), shape=(nb, nb))
                dF_dVm = dF_dVm @ keep - csr_matrix(
                    (1j * hold_bus, (rows_f, rows_f)), shape=(nb, nb)
                )
            dF_dVa = dS_dVa.tocsc()[:, pvpq]
            if len(extra_bus):  # further slacks: their P replaces their angle
                dF_dVa = dF_dVa @ keep_va + col_p_extra
            col_f = V * np.conj(dY @ V) - model.C_droop @ (dp_df + 1j * dq_df) - dep_df
            col_f = np.where(hold_isl[model.bus_island], 0.0, col_f)  # f_k fixed there
            on_p = iso_u[p_state[iso_u] == 0]  # dF/dP_iso = -(1 + j dQ/dP) at its bus
            if sec:  # and dF/ds_k = -alpha_d (1 + j dQ/dP) at the participants' buses
                sp = np.flatnonzero((model.alpha > 0) & (p_state == 0) & sec_hold[model.d_island])
                on_p = np.concatenate([on_p, sp])
                w_p = np.concatenate([np.ones(len(on_p) - len(sp)), model.alpha[sp]])
            else:
                w_p = 1.0
            # grid-connected island: dF/dP_slack = -1 at its reference slack bus
            dF_df = csr_matrix(
                (
                    np.concatenate(
                        [col_f, -w_p * (1.0 + 1j * dq_dp[on_p]), -np.ones(len(grid_isl))]
                    ),
                    (
                        np.concatenate([rows_f, model.d_bus[on_p], model.ref_bus[grid_isl]]),
                        np.concatenate([model.bus_island, model.d_island[on_p], grid_isl]),
                    ),
                ),
                shape=(nb, ni),
            )
            J = bmat(
                [[dF_dVa.real, dF_dVm.real, dF_df.real], [dF_dVa.imag, dF_dVm.imag, dF_df.imag]],
                format="csc",
            )
            with warnings.catch_warnings():
                warnings.simplefilter("error", MatrixRankWarning)
                try:
                    dx = spsolve(J, -np.concatenate([F.real, F.imag]))
                except (MatrixRankWarning, RuntimeError) as err:
                    message = f"singular Jacobian ({err})"
                    break
            if not np.all(np.isfinite(dx)):
                message = "singular Jacobian (non-finite Newton step)"
                break
            d_va = dx[:npvpq]
            va[pvpq] += np.where(free_va, d_va, 0.0) if len(extra_bus) else d_va
            d_vm = dx[npvpq : npvpq + nb]
            d_f = dx[npvpq + nb :]
            vm += np.where(hold_bus, 0.0, d_vm)
            f = f + np.where(hold_isl, 0.0, d_f)
            p_fix[iso_u] += d_f[model.d_island[iso_u]]  # NaN stays NaN (not holding)
            if sec and sec_hold.any():
                model.set_secondary(model.secondary_signal + np.where(sec_hold, d_f, 0.0))
            q_fix[vfix_u] += d_vm[model.d_bus[vfix_u]]
            if has_gens:
                q_gen[gen_bus_held] += d_vm[gen_bus_held]
                p_slack[sl_ref] += d_f[model.slack_island[sl_ref]]
                p_slack[sl_extra] += d_va[extra_col]
            it += 1
            it_pass += 1
            if np.any(f <= 0) or np.any(vm <= 0):
                message = "the iteration diverged (non-positive frequency or voltage)"
                break
        if not converged or not (model.limits.any or gen_lims):
            break
        # -- active set: the limit rule at the solved state (hysteresis tolerance_mva)
        new = model.limit_droop(
            *model.droop_pq(vm, f, p_fix, q_fix), p_state, q_state, tol=tol_state
        )
        changed = (new.p_state != p_state) | (new.q_state != q_state)
        new_pv, gap_pv = _pv_states(model, pv_state, q_gen[pv_bus], vm[pv_bus], tol_state, gen_lims)
        changed_pv = new_pv != pv_state
        if not changed.any() and not changed_pv.any():
            break
        model.check_saturation(new.p_state, p_d, algorithm="newton", iterations=it, f_hz=f)
        seen.add(p_state.tobytes() + q_state.tobytes() + pv_state.tobytes())
        if (
            one_at_a_time
            or (new.p_state.tobytes() + new.q_state.tobytes() + new_pv.tobytes()) in seen
        ):
            # a set repeats: change only the unit (droop first, else gen) farthest off its rule
            one_at_a_time = True
            if changed.any():
                gap = np.where(changed, np.abs(new.p - p_d) + np.abs(new.q - q_d), -1.0)
                pick = np.zeros(len(changed), dtype=bool)
                pick[int(np.argmax(gap))] = True
                new.p_state = np.where(pick, new.p_state, p_state).astype(np.int8)
                new.q_state = np.where(pick, new.q_state, q_state).astype(np.int8)
                new_pv = pv_state.copy()
            else:
                pick = int(np.argmax(np.where(changed_pv, gap_pv, -1.0)))
                new_pv = np.where(np.arange(len(pv_state)) == pick, new_pv, pv_state)
            new_pv = new_pv.astype(np.int8)
        if passes >= max_passes:
            converged = False
            message = (
                f"the droop units' active set (limits) still changes after {passes} Newton solves"
            )
            break
        p_state, q_state = new.p_state, new.q_state
        back = (pv_state != 0) & (new_pv == 0)  # a gen back to holding |V|: from its limit
        q_gen[pv_bus[back]] = np.where(pv_state[back] > 0, model.pv_qmax[back], model.pv_qmin[back])
        pv_state = new_pv
        hold(p_d, q_d)
    if not converged:
        message += model.q_saturation_note(q_state, q_d)
    return Solution(
        V=vm * np.exp(1j * va),
        f_island=f,
        converged=converged,
        iterations=it,
        max_mismatch_mva=mis,
        worst_bus=worst,
        history=history_frame(history),
        elapsed_s=time.perf_counter() - t0,
        algorithm="newton",
        message=message,
        p_state=p_state,
        q_state=q_state,
        extra={
            "limit_passes": passes,
            "p_fix": p_fix,
            "q_fix": q_fix,
            "secondary_signal": model.secondary_signal.copy(),
            "pv_state": pv_state,
            "p_slack": p_slack,
        },
    )


def _pv_states(
    model: IslandModel,
    state: np.ndarray,
    q_held: np.ndarray,
    vm: np.ndarray,
    tol: float,
    enforce: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """The PV gens' next Q-limit state (per PV bus) and how far each is off its rule.

    A bus holding its voltage (state 0) whose gens' Q [pu] exceeds QMAX (falls below QMIN)
    by more than ``tol`` goes to that limit (+1 / -1: PQ at the limit, |V| free); a bus at
    QMAX returns to holding its voltage when |V| rises above the set-point by more than
    ``tol`` (at QMIN: falls below), i.e. when its gens would give less (more) Q than the
    limit. Without ``enforce`` every bus holds its voltage.
    """
    if not enforce:
        return state.copy(), np.zeros(len(state))
    out = state.copy()
    holding = state == 0
    over = holding & (q_held > model.pv_qmax + tol)
    under = holding & (q_held < model.pv_qmin - tol)
    out[over] = 1
    out[under] = -1
    up = (state > 0) & (vm > model.pv_vm + tol)
    down = (state < 0) & (vm < model.pv_vm - tol)
    out[up | down] = 0
    gap = np.where(over, q_held - model.pv_qmax, 0.0) + np.where(under, model.pv_qmin - q_held, 0.0)
    gap += np.where(up | down, np.abs(vm - model.pv_vm), 0.0)
    return out.astype(np.int8), gap
