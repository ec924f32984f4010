"""The nested method's explicit state: what is fixed for one run, what the loops move, and
the typed result.

:class:`NestedRun` holds what one run of the loops does not change (the model's slack
placement, tolerances, iteration limits, the working copy), :class:`NestedState` everything
the P loop, the Q loop and the bisection move; :func:`start` builds both.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np
from pandapower.auxiliary import pandapowerNet

from pp_islanded.model import IslandModel
from pp_islanded.nested.slack import (
    FIRST_STEP_PU,
    pv_slack,
    search_interval,
    slack_buses,
    start_voltage,
    voltage_holding_units,
)
from pp_islanded.nested.working import WorkingNet, inner_tolerance
from pp_islanded.solution import Solution
from pp_islanded.virtual_impedance import working_buses


@dataclass
class NestedRun:
    """What one run of the nested loops keeps fixed.

    Attributes:
        wn: the working copy and its inner power flow.
        k: damping factor of the Q loop (>= 1).
        tol_p, tol_q: slack tolerances [MW], [MVAr] (``k="auto"``: tol_p a tenth of
            ``tol_p_mw``).
        tol_v: voltage tolerance of the Q loop per island [pu] (``tol_vm_pu``, tightened so
            that the loop's residual stays below tol_q / 10).
        max_it, max_q_it, max_outer: power flows per P loop, per Q loop; outer passes.
        vfix_u, has_vfix: nq = 0 units of islands without a grid; islands holding one.
        gvfix_u: nq = 0 units of grid-connected islands (a gen on the working copy).
        pv_first, has_pv: per island the PV gen at the temporary slack (-1: none).
        hi_start, lo_start: each island's slack-voltage search interval [pu].
        tol_vm: ``tol_vm_pu`` [pu] (an accepted bracket is narrower).
        slope0: first estimate of dQ_sb/dV_sb per island [MVAr/pu], sum_d 1/nq_d.
        k_auto: whether the damping adapts (``k="auto"``).
        implicit: the units' Q-V laws enter every inner flow linearised (``k="auto"``).
        widen_lo, widen_hi: per island, whether that end of the search interval is the
            default one (it may be widened where the search runs into it).
        q_accept: |Q_sb| [MVAr] accepted with a bracket narrower than tol_vm: tol_q plus
            what the inner flows' tolerance leaves on the slack (10 n_bus tolerance).
        slack_pp: the pandapower bus of each island's slack.
        sec: whether any island runs secondary frequency control.
    """

    wn: WorkingNet
    k: float
    tol_p: float
    tol_q: float
    tol_v: np.ndarray
    max_it: int
    max_q_it: int
    max_outer: int
    vfix_u: np.ndarray
    has_vfix: np.ndarray
    gvfix_u: np.ndarray
    pv_first: np.ndarray
    has_pv: np.ndarray
    hi_start: np.ndarray
    slack_pp: np.ndarray
    sec: bool
    lo_start: np.ndarray
    tol_vm: float
    slope0: np.ndarray
    k_auto: bool
    q_accept: float
    implicit: bool = False
    widen_lo: np.ndarray | None = None
    widen_hi: np.ndarray | None = None


@dataclass
class NestedState:
    """What the loops move (per island arrays unless noted; powers in pu of the model).

    ``V``, ``f_pf``, ``p_sb``, ``q_sb`` are those of the last inner power flow; ``f`` is the
    current frequency (after the P loop's update), ``p_d``, ``q_d`` the units' injections
    of the next flow. The slack-voltage search: ``lo``/``hi`` the bracket ends evaluated so
    far (NaN: none yet) with their Q_sb ``q_lo``/``q_hi`` [MVAr], ``side`` the end replaced
    last, ``v_prev``/``q_prev`` the previous pass, ``max_step`` the step cap [pu],
    ``accepted`` the islands closed by a bracket narrower than tol_vm_pu, ``saved`` the last
    converged pass, ``tried`` what the search did on failures, ``k`` the damping now,
    ``a_seen`` the smallest and largest Q-loop mode seen (``k="auto"``).
    """

    model: IslandModel
    f: np.ndarray
    p_fix: np.ndarray
    p_d: np.ndarray
    q_d: np.ndarray
    vsb: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    s_sec: np.ndarray
    restorable: np.ndarray
    V: np.ndarray
    f_pf: np.ndarray
    p_sb: np.ndarray
    q_sb: np.ndarray
    saturated: np.ndarray
    q_lo: np.ndarray
    q_hi: np.ndarray
    side: np.ndarray
    v_prev: np.ndarray
    q_prev: np.ndarray
    max_step: np.ndarray
    accepted: np.ndarray
    k: float
    a_seen: tuple = (float("nan"), float("nan"))
    p_prev: tuple = (None, None)
    p_iso_prev: tuple = (None, None)
    halvings: int = 0
    saved: dict | None = None
    retreats: int = 0
    tried: list = field(default_factory=list)
    history: list = field(default_factory=list)
    outer: int = 0
    converged: bool = False
    message: str = ""


@dataclass
class NestedSolution(Solution):
    """The nested method's :class:`~pp_islanded.solution.Solution` with its typed details.

    Attributes:
        p_fix: P [pu] of the isochronous units holding f (NaN for the others).
        q_fix: Q [pu] of the voltage-holding units (NaN for the others).
        outer_iterations: passes through the P loop, Q loop and bisection.
        slack_bus: pandapower bus of each island's temporary slack.
        vm_slack_pu: each island's final slack voltage [pu].
        search_interval_pu: the final bracket (lower, upper) [pu] per island (NaN: that end
            was never evaluated, e.g. |Q_sb| < tol_q_mvar before a sign change).
        p_slack_mw, q_slack_mvar: the slack's injection in the last power flow per island.
        k: the damping factor used.
        secondary_signal: each island's secondary signal s_k [pu].
        pv_slack: per island the PV gen at the slack (position in ``model.topology.pv_bus``;
            -1: none).
        accepted: per island, closed by a bracket narrower than tol_vm_pu while |Q_sb| was
            still >= tol_q_mvar (what the inner tolerance delivers; ``q_slack_mvar`` says how
            much), not by |Q_sb| < tol_q_mvar.
        retreats: failed passes undone by halving the slack-voltage step.
        tried: one line per such retreat.
        k_final: the damping factor at the end (``k="auto"``: 1, the laws sit inside the
            inner flows).
    """

    outer_iterations: int = 0
    slack_bus: np.ndarray | None = None
    vm_slack_pu: np.ndarray | None = None
    search_interval_pu: tuple[np.ndarray, np.ndarray] | None = None
    p_slack_mw: np.ndarray | None = None
    q_slack_mvar: np.ndarray | None = None
    k: float = 1.0
    pv_slack: np.ndarray | None = None
    accepted: np.ndarray | None = None
    retreats: int = 0
    tried: list = field(default_factory=list)
    k_final: float = 1.0


def _warn_moved(option_given: bool, isl: np.ndarray, moved: np.ndarray, where: str, bus) -> None:
    if option_given and moved.any():
        warnings.warn(
            f"option 'slack_bus' ignored in island(s) {isl[moved].tolist()}: "
            f"the temporary slack sits at {where} {bus[moved].tolist()}",
            UserWarning,
            stacklevel=6,
        )


def _place_slacks(net: pandapowerNet, model: IslandModel, options: dict, pinned: np.ndarray):
    """(slack_pp, vfix_u, vfix_isl, has_vfix, pv_first, pv_isl, has_pv) of each island."""
    ni = model.n_island
    given = options.get("slack_bus") is not None
    vfix_u, vfix_isl = voltage_holding_units(model)
    slack_pp = slack_buses(net, model, options.get("slack_bus"))
    # an island with a voltage-holding unit (nq = 0): the slack sits at its bus at vm_ref
    vfix_bus = working_buses(net, model)[model.units.bus[vfix_u]]  # internal bus with a Z_v
    moved = slack_pp[vfix_isl] != vfix_bus
    _warn_moved(given, vfix_isl, moved, "the voltage-holding (nq = 0) unit's bus", vfix_bus)
    slack_pp[vfix_isl] = vfix_bus
    has_vfix = np.zeros(ni, dtype=bool)
    has_vfix[vfix_isl] = True
    # an island (not grid-connected, no nq = 0 unit) with PV gens: the slack sits at its
    # first PV gen's bus at that gen's vm_pu (no bisection), the gens' fixed P is taken out
    # of the slack's P and their Q is free (the gen holds the voltage there)
    pv_first = pv_slack(model, ~model.topology.grid & ~has_vfix, pinned)
    pv_isl = np.flatnonzero(pv_first >= 0)
    pv_bus_pp = model.ppci_to_pp_bus()[model.topology.pv_bus[pv_first[pv_isl]]]
    moved = slack_pp[pv_isl] != pv_bus_pp
    _warn_moved(given, pv_isl, moved, "the gen bus", pv_bus_pp)
    slack_pp[pv_isl] = pv_bus_pp
    has_pv = np.zeros(ni, dtype=bool)
    has_pv[pv_isl] = True
    return slack_pp, vfix_u, vfix_isl, has_vfix, pv_first, pv_isl, has_pv


def start(
    net: pandapowerNet, model: IslandModel, options: dict, pinned: np.ndarray
) -> tuple[NestedRun, NestedState]:
    """The fixed part and the initial state of one run of the loops (module docstring of
    :mod:`pp_islanded.nested`: f from the lossless balance, V_sb at the top of the search
    interval, the units on their laws at |V| = V_sb)."""
    ni, base = model.n_island, model.base_mva
    k_auto = options["k"] == "auto"
    k = 1.0 if k_auto else float(options["k"])
    tol_q = float(options["tol_q_mvar"])
    max_it = int(options["max_iteration"])
    slack_pp, vfix_u, vfix_isl, has_vfix, pv_first, pv_isl, has_pv = _place_slacks(
        net, model, options, pinned
    )
    lo, hi = search_interval(model, options)
    # Q loop tolerance: the loop's residual must not flip the sign of Q_sb the bisection
    # reads: sum_d |Q_dg - Q_d| <= tol_v * sum_d 1/nq_d  <=  tol_q / 10
    s_mvar_per_pu = np.bincount(model.units.island, weights=base * model.units.inv_nq, minlength=ni)
    with np.errstate(divide="ignore"):
        tol_v_eff = np.minimum(float(options["tol_vm_pu"]), 0.1 * tol_q / s_mvar_per_pu)
    gvfix_u = np.flatnonzero(model.units.vfix & model.topology.grid[model.units.island])
    wn = WorkingNet(net, model, options, slack_pp, gvfix_u)
    wn.p_gen_slack[pv_isl] = model.topology.pv_p[pv_first[pv_isl]] * base
    run = NestedRun(
        wn=wn,
        k=k,
        # k="auto" closes P_sb to a tenth of tol_p_mw (its secant P loop makes that cheap):
        # a unit whose Q sits on its rating's circle carries dQ/dP (~ -P/Q, often 10-20)
        # times the P error into its Q
        tol_p=float(options["tol_p_mw"]) * (0.1 if k_auto else 1.0),
        tol_q=tol_q,
        tol_v=tol_v_eff,
        max_it=max_it,
        max_q_it=10 * max_it * (10 if k_auto else math.ceil(k)),
        max_outer=int(options.get("max_outer_iteration", 200)),
        vfix_u=vfix_u,
        has_vfix=has_vfix,
        gvfix_u=gvfix_u,
        pv_first=pv_first,
        has_pv=has_pv,
        hi_start=hi.copy(),
        slack_pp=slack_pp,
        sec=model.secondary.any,
        lo_start=lo.copy(),
        tol_vm=float(options["tol_vm_pu"]),
        slope0=s_mvar_per_pu,
        k_auto=k_auto,
        q_accept=tol_q + 10.0 * model.n_bus * inner_tolerance(options, model.n_bus),
        implicit=k_auto,
        widen_lo=np.full(ni, options.get("vm_min_pu") is None),
        widen_hi=np.full(ni, options.get("vm_max_pu") is None),
    )
    return run, _initial_state(model, options, run, lo, hi)


def _initial_state(
    model: IslandModel, options: dict, run: NestedRun, lo: np.ndarray, hi: np.ndarray
) -> NestedState:
    ni = model.n_island
    restorable = np.zeros(ni, dtype=bool)
    s_sec = np.zeros(ni)
    if run.sec:  # secondary control: s_k of the lossless balance at the target f_t
        s_sec, restorable = model.secondary_balance(model.lossless_demand())
        model = model.with_secondary_signal(s_sec)
    f, _, p_fix = model.balance_frequency(model.lossless_demand(), return_p_fix=True)
    if options.get("init") == "flat":
        f = np.where(model.units.island_iso >= 0, f, model.f_nom)
    f = np.where(restorable, model.secondary.f_target, f)
    # grid-connected islands: f = net.f_hz, their ext_grid is the slack (no P loop sharing,
    # no bisection); only the Q loop runs there (the units' Q-V laws, a fixed point on |V|)
    vsb = start_voltage(model, lo, hi)
    vsb[model.units.island[run.vfix_u]] = model.units.vm_ref[run.vfix_u]
    sl_ref = ~model.topology.slack_extra
    vsb[model.topology.slack_island[sl_ref]] = model.topology.slack_vm[sl_ref]
    pv_isl = np.flatnonzero(run.pv_first >= 0)
    vsb[pv_isl] = model.topology.pv_vm[run.pv_first[pv_isl]]
    q_fix = np.where(model.units.vfix, model.units.q_ref, np.nan)
    begin = model.limit_droop(*model.droop_pq(vsb[model.topology.bus_island], f, p_fix, q_fix))
    return NestedState(
        model=model,
        f=f,
        p_fix=p_fix,
        p_d=begin.p,
        q_d=begin.q,
        vsb=vsb,
        lo=np.full(ni, np.nan),
        hi=np.full(ni, np.nan),
        q_lo=np.full(ni, np.nan),
        q_hi=np.full(ni, np.nan),
        side=np.zeros(ni, dtype=np.int8),
        v_prev=np.full(ni, np.nan),
        q_prev=np.full(ni, np.nan),
        max_step=np.full(ni, FIRST_STEP_PU),
        accepted=np.zeros(ni, dtype=bool),
        k=run.k,
        s_sec=s_sec,
        restorable=restorable,
        V=vsb[model.topology.bus_island].astype(complex),
        f_pf=f.copy(),
        p_sb=np.full(ni, np.inf),
        q_sb=np.full(ni, np.inf),
        saturated=np.zeros(ni, dtype=bool),
    )
