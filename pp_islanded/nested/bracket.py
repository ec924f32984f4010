"""The search for each island's slack voltage V_sb: start, bracket, retreat.

The search starts where the inner flows converge (V_sb from the lossless reactive balance of
the units' Q-V laws), steps by secant (slope estimate sum 1/nq at first) until Q_sb changes
sign, then narrows the bracket by false position (Illinois) until |Q_sb| < tol_q_mvar or the
bracket is narrower than tol_vm_pu (accepted, reported). A pass whose inner flows fail is
undone: the state returns to the last converged pass and the step is halved toward it.
"""

from __future__ import annotations

import numpy as np

from pp_islanded.nested.slack import VM_SEARCH_MARGIN_PU
from pp_islanded.nested.state import NestedRun, NestedState

#: How far [pu] a default search interval may be widened (:func:`_widen`).
VM_SEARCH_FLOOR_PU = 0.4
VM_SEARCH_CEIL_PU = 1.6

#: The state fields a retreat restores (the last converged pass).
_SAVED = ("f", "p_fix", "p_d", "q_d", "V", "f_pf", "p_sb", "q_sb", "s_sec", "restorable")


def save(st: NestedState) -> None:
    """Remember the state of a converged pass (the point a retreat returns to)."""
    st.saved = {name: np.copy(getattr(st, name)) for name in _SAVED}
    st.saved["vsb"] = st.vsb.copy()


def retreat(run: NestedRun, st: NestedState, reason: str) -> bool:
    """Undo a failed pass: back to the last converged pass, half the step toward it.

    Returns False (and sets the message) where there is nothing to retreat to.
    """
    failed = st.vsb.copy()
    if st.saved is None:
        st.message = f"{reason} at the start (V_sb = {_fmt(failed)} pu)"
        return False
    base = st.saved["vsb"]
    step = failed - base
    moved = np.abs(step) > 0.5 * run.tol_vm
    if not moved.any():
        st.message = (
            f"{reason}; the slack-voltage step was already halved down to tol_vm_pu "
            f"toward the last converged V_sb = {_fmt(base)} pu"
        )
        return False
    for name in _SAVED:
        setattr(st, name, np.copy(st.saved[name]))
    if run.sec:
        st.model = st.model.with_secondary_signal(st.s_sec)
    st.vsb = np.where(moved, base + 0.5 * step, base)
    st.max_step = np.where(moved, 0.5 * np.abs(step), st.max_step)
    st.retreats += 1
    st.tried.append(f"V_sb {_fmt(failed)} pu: {reason}; retreat to {_fmt(st.vsb)} pu")
    return True


def _fmt(v: np.ndarray) -> str:
    return ", ".join(f"{x:.6g}" for x in np.atleast_1d(v))


def _record(st: NestedState, search: np.ndarray) -> None:
    """Enter the pass's (V_sb, Q_sb) as a bracket end (Illinois: halve the kept end's Q
    when the same end is replaced twice in a row)."""
    v, q = st.vsb, st.q_sb
    pos = search & (q > 0)  # V_sb too high: an upper end
    neg = search & (q < 0)
    side = np.where(pos, 1, np.where(neg, -1, 0))
    both = np.isfinite(st.lo) & np.isfinite(st.hi)
    again = both & (side != 0) & (side == st.side)
    st.q_lo = np.where(again & pos, 0.5 * st.q_lo, st.q_lo)
    st.q_hi = np.where(again & neg, 0.5 * st.q_hi, st.q_hi)
    st.hi = np.where(pos, v, st.hi)
    st.q_hi = np.where(pos, q, st.q_hi)
    st.lo = np.where(neg, v, st.lo)
    st.q_lo = np.where(neg, q, st.q_lo)
    st.side = np.where(search, side, st.side)


def _next_voltage(run: NestedRun, st: NestedState, search: np.ndarray) -> np.ndarray:
    """The next V_sb: false position inside a bracket, else a secant step (capped)."""
    v, q = st.vsb, st.q_sb
    both = np.isfinite(st.lo) & np.isfinite(st.hi)
    with np.errstate(divide="ignore", invalid="ignore"):
        fp = st.lo - st.q_lo * (st.hi - st.lo) / (st.q_hi - st.q_lo)
        inside = (fp > st.lo) & (fp < st.hi)
        fp = np.where(inside, fp, 0.5 * (st.lo + st.hi))
        slope = (q - st.q_prev) / (v - st.v_prev)
    slope = np.where(np.isfinite(slope) & (slope > 0), slope, run.slope0)
    with np.errstate(divide="ignore", invalid="ignore"):  # (islands not searched)
        dv = np.where(search, -q / slope, 0.0)
    cap = st.max_step
    dv = np.clip(dv, -cap, cap)
    st.max_step = np.where(search & ~both, np.maximum(2.0 * np.abs(dv), 1e-6), st.max_step)
    sec = np.clip(v + dv, run.lo_start, run.hi_start)
    return np.where(search, np.where(both, fp, sec), v)


def _widen(run: NestedRun, st: NestedState, top: np.ndarray, bottom: np.ndarray) -> None:
    """Move a default (not user-given) end of the search interval that the search ran into
    by another VM_SEARCH_MARGIN_PU, within [VM_SEARCH_FLOOR_PU, VM_SEARCH_CEIL_PU] (a
    capacitive island may settle above max(vm_ref) + 0.2 pu); the inner flows decide how
    far the search goes there (a failed flow retreats)."""
    up = top & run.widen_hi & (run.hi_start < VM_SEARCH_CEIL_PU)
    down = bottom & run.widen_lo & (run.lo_start > VM_SEARCH_FLOOR_PU)
    if not (up | down).any():
        return
    run.hi_start[up] = np.minimum(run.hi_start[up] + VM_SEARCH_MARGIN_PU, VM_SEARCH_CEIL_PU)
    run.lo_start[down] = np.maximum(run.lo_start[down] - VM_SEARCH_MARGIN_PU, VM_SEARCH_FLOOR_PU)
    st.tried.append(
        f"slack-voltage search interval of island(s) {np.flatnonzero(up | down).tolist()} "
        f"widened to [{_fmt(run.lo_start[up | down])}] - [{_fmt(run.hi_start[up | down])}] pu"
    )


def voltage_step(run: NestedRun, st: NestedState, open_q: np.ndarray) -> str:
    """After a converged pass: record Q_sb, accept narrow brackets, move V_sb.

    Args:
        run, st: the run and its state.
        open_q: islands whose |Q_sb| >= tol_q and whose V_sb is searched.

    Returns:
        ``"continue"`` (V_sb moved or only the P loop is open) or ``"stop"`` (message set).
    """
    _record(st, open_q)
    both = np.isfinite(st.lo) & np.isfinite(st.hi)
    narrow = open_q & both & (st.hi - st.lo < run.tol_vm)
    # a narrow bracket is accepted where |Q_sb| is within what the inner flows deliver;
    # else one of its ends was evaluated before the P and Q loops had settled (Q_sb is a
    # function of V_sb only at their fixed point): start a new bracket from this point
    ok = narrow & (np.abs(st.q_sb) <= run.q_accept)
    bad = narrow & ~ok
    if bad.any():
        st.tried.append(
            f"bracket of island(s) {np.flatnonzero(bad).tolist()} narrower than tol_vm_pu "
            f"with Q_slack = {_fmt(st.q_sb[bad])} MVAr: restarted from V_sb = "
            f"{_fmt(st.vsb[bad])} pu"
        )
        for name in ("lo", "hi", "q_lo", "q_hi", "v_prev", "q_prev"):
            setattr(st, name, np.where(bad, np.nan, getattr(st, name)))
        st.side = np.where(bad, 0, st.side)
        _record(st, bad)
    st.accepted |= ok
    search = open_q & ~ok
    v, q = st.vsb, st.q_sb
    stuck_hi = search & (q < 0) & (v >= run.hi_start)
    stuck_lo = search & (q > 0) & (v <= run.lo_start)
    _widen(run, st, stuck_hi, stuck_lo)
    stuck_hi &= v >= run.hi_start
    stuck_lo &= v <= run.lo_start
    if (stuck_hi | stuck_lo).any():
        i = int(np.flatnonzero(stuck_hi | stuck_lo)[0])
        top = bool(stuck_hi[i])
        edge = run.hi_start[i] if top else run.lo_start[i]
        st.message = (
            f"Q_slack = {q[i]:.3g} MVAr at the {'top' if top else 'bottom'} of the "
            f"slack-voltage search interval ({edge:.4g} pu) in island {i}: "
            f"{'raise vm_max_pu' if top else 'lower vm_min_pu'}"
        )
        return "stop"
    save(st)
    v_new = _next_voltage(run, st, search)
    st.v_prev = np.where(search & ~bad, v, st.v_prev)
    st.q_prev = np.where(search & ~bad, q, st.q_prev)
    st.vsb = v_new
    return "continue"
