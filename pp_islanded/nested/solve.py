"""``solve_nested``: one or more runs of the loops and the final check against the model."""

from __future__ import annotations

import copy
import time

import numpy as np
import pandas as pd
from pandapower.auxiliary import pandapowerNet

from pp_islanded.model import IslandModel
from pp_islanded.nested.loops import run_loops, vfix_q, with_gens
from pp_islanded.nested.slack import pin_gens
from pp_islanded.nested.state import NestedRun, NestedSolution, NestedState, start
from pp_islanded.solution import history_frame

#: A bus without slack or droop unit may not show a larger model mismatch than this many
#: times ``tolerance_mva`` (pandapower's power flow and the island model must agree).
CONSISTENCY_FACTOR = 1e3


def solve_nested(net: pandapowerNet, model: IslandModel, options: dict) -> NestedSolution:
    """Solve the islanded power flow by the study's nested loops (:mod:`pp_islanded.nested`).

    With ``enforce_q_lims``, a gen that carried an island's temporary slack and ends
    beyond a Q limit (by more than ``tol_q_mvar``) is pinned at that limit (PQ, as
    pandapower's ``enforce_q_lims`` does, one way) on a private copy of the net and the
    loops run again, the slack at the next gen of the island or, if none, at the default
    bus with the bisection; the other gens are limited by the inner ``pandapower.runpp``.

    Args:
        net: the user's net (read only; all power flows run on a private deep copy).
        model: the island model of ``net`` (the same as the Newton solver's).
        options: the merged ``runpp_droop`` options; used here: ``k`` (damping >= 1 or ``"auto"``),
            ``slack_bus``, ``tol_p_mw`` [MW], ``tol_q_mvar`` [MVAr], ``tol_vm_pu`` [pu],
            ``vm_min_pu``/``vm_max_pu`` [pu] (V_sb search interval, None = default),
            ``max_iteration``, ``max_outer_iteration``, ``tolerance_mva``, ``init`` and the
            pandapower options (``trafo_model``, ...).

    Returns:
        A :class:`~pp_islanded.nested.state.NestedSolution`; ``iterations`` is the number of
        inner ``pandapower.runpp`` calls, ``history`` has one row per inner power flow.
    """
    pinned = np.zeros(len(model.topology.pv_bus), dtype=bool)
    work = net
    runs: list[NestedSolution] = []
    while True:
        sol = _solve_once(work, model, options, pinned)
        runs.append(sol)
        slack_pv = sol.pv_slack[sol.pv_slack >= 0]
        if not options.get("enforce_q_lims") or not sol.converged or not len(slack_pv):
            break
        hit, over = _beyond_q_limits(model, sol, slack_pv, float(options["tol_q_mvar"]))
        if not hit.any():
            break
        if work is net:
            work = copy.deepcopy(net)
        pin_gens(work, model, slack_pv[hit], over[hit])
        pinned[slack_pv[hit]] = True
    if len(runs) > 1:
        sol.iterations = sum(r.iterations for r in runs)
        sol.history = pd.concat([r.history for r in runs], ignore_index=True)
        sol.history.index.name = "iteration"
        sol.elapsed_s = sum(r.elapsed_s for r in runs)
    return sol


def _beyond_q_limits(
    model: IslandModel, sol: NestedSolution, slack_pv: np.ndarray, tol_q_mvar: float
) -> tuple[np.ndarray, np.ndarray]:
    """(hit, over) per slack-carrying PV gen: beyond a Q limit, and beyond the upper one."""
    V, f = sol.V, sol.f_island
    p_d, q_d = model.droop_injection(np.abs(V), f, sol.p_state, sol.q_state, sol.p_fix, sol.q_fix)[
        :2
    ]
    q_b = model.bus_residual(V, f, p_d, q_d).imag[model.topology.pv_bus[slack_pv]]
    tol = tol_q_mvar / model.base_mva
    over = q_b > model.topology.pv_qmax[slack_pv] + tol
    under = q_b < model.topology.pv_qmin[slack_pv] - tol
    return over | under, over


def _solve_once(
    net: pandapowerNet, model: IslandModel, options: dict, pinned: np.ndarray
) -> NestedSolution:
    """One run of the nested loops, with the gens at the PV buses ``pinned`` (at a Q
    limit) not eligible for an island's temporary slack."""
    t0 = time.perf_counter()
    model.check_lossless_balance("nested")
    run, st = start(net, model, options, pinned)
    run_loops(run, st)
    return _finish(run, st, float(options["tolerance_mva"]), t0)


def _disagreement(run: NestedRun, st: NestedState, F: np.ndarray, limit: float) -> str:
    """A message where a bus without slack or droop unit does not balance in the model
    (pandapower's power flow and the model disagree), else ""."""
    model = st.model
    absF = np.maximum(np.abs(F.real), np.abs(F.imag))
    plain = np.ones(model.n_bus, dtype=bool)
    plain[run.wn.slack_ppci] = False
    plain[model.units.bus] = False
    check_p = absF.copy()
    check_p[~plain] = np.abs(F.real[~plain])
    check_p[run.wn.slack_ppci] = 0.0
    if np.all(np.isfinite(absF)) and not np.any(check_p > limit):
        return ""
    bad = int(np.argmax(check_p))
    pp_bad = int(model.ppci_to_pp_bus()[bad])
    where = f"bus {pp_bad}" if pp_bad >= 0 else f"an auxiliary bus (ppci {bad})"
    return (
        f"pandapower's power flow on the frequency-scaled copy and the island "
        f"model disagree at {where} ({check_p[bad] * model.base_mva:.3g} MVA): the net "
        f"holds an element the two do not model alike (e.g. an xward, whose "
        f"internal voltage source pandapower treats as a PV bus)"
    )


def _failure_note(run: NestedRun, st: NestedState) -> str:
    """What the search reached and tried, and a hint that fits what was observed."""
    fmt = ", ".join
    note = (
        f"; after {st.outer} outer pass(es) and {run.wn.n_pf} inner power flows: V_sb = "
        f"[{fmt(f'{v:.6g}' for v in st.vsb)}] pu, slack-voltage bracket "
        f"[{fmt(f'({a:.6g}, {b:.6g})' for a, b in zip(st.lo, st.hi, strict=True))}] pu "
        f"(nan: end not reached), Q_slack = [{fmt(f'{q:.3g}' for q in st.q_sb)}] MVAr"
    )
    if st.tried:
        note += "; tried: " + "; ".join(st.tried[-4:])
    a_lo, a_hi = st.a_seen
    if np.isfinite(a_hi) and not run.k_auto and run.k < 0.5 * a_hi:
        note += (
            f"; the Q loop oscillates with a mode that needs k > {0.5 * a_hi:.3g} "
            f"(damping k={run.k:g}): use k='auto', which has no such limit"
        )
    if not run.k_auto:
        note += (
            "; k='auto' (the default) puts the Q-V laws into every inner flow instead of "
            "iterating on them"
        )
    return note + "; algorithm='newton' solves the same model"


def _finish(run: NestedRun, st: NestedState, tolerance_mva: float, t0: float) -> NestedSolution:
    """The solution at the last power flow's state, checked against the model."""
    model = st.model
    base = model.base_mva
    V, f = st.V, st.f_pf  # the last power flow's state
    q_fix = vfix_q(run, model, st.q_d, st.q_sb)
    F = with_gens(model, model.mismatch(V, f, p_fix=st.p_fix, q_fix=q_fix)[0])
    absF = np.maximum(np.abs(F.real), np.abs(F.imag))
    worst = int(np.argmax(np.where(np.isfinite(absF), absF, np.inf))) if model.n_bus else 0
    mis = float(absF[worst]) * base if model.n_bus else 0.0
    final = model.limit_droop(*model.droop_pq(np.abs(V), f, st.p_fix, q_fix))
    converged, message = st.converged, st.message
    if converged:
        message = _disagreement(run, st, F, CONSISTENCY_FACTOR * tolerance_mva / base)
        converged = not message
    if not converged:
        message += model.q_saturation_note(final.q_state, final.q) + _failure_note(run, st)
    return NestedSolution(
        V=V,
        f_island=np.asarray(f, dtype=float),
        converged=converged,
        iterations=run.wn.n_pf,
        max_mismatch_mva=mis,
        worst_bus=worst,
        history=history_frame(st.history),
        elapsed_s=time.perf_counter() - t0,
        algorithm="nested",
        message=message,
        p_state=final.p_state,
        q_state=final.q_state,
        p_fix=st.p_fix,
        q_fix=np.where(model.units.vfix, final.q, np.nan),
        outer_iterations=st.outer,
        slack_bus=run.slack_pp,
        vm_slack_pu=st.vsb,
        search_interval_pu=(st.lo, st.hi),
        p_slack_mw=st.p_sb,
        q_slack_mvar=st.q_sb,
        k=run.k if not run.k_auto else float("nan"),
        secondary_signal=st.s_sec.copy(),
        pv_slack=run.pv_first,
        accepted=st.accepted.copy(),
        retreats=st.retreats,
        tried=list(st.tried),
        k_final=st.k,
    )
