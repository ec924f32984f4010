"""The active-set loop around the Newton solves: droop limits and the PV gens' Q limits.

After each converged solve the limit rule (:meth:`IslandModel.limit_droop`, hysteresis
``tolerance_mva``) and, with ``enforce_q_lims``, the PV gens' rule (:func:`pv_states`) are
applied at the solved state; when they change the set, the next solve starts from the last
state. If a set repeats, only the unit farthest from its rule changes per pass (no
chattering). It ends when the set is its own fixed point; an island left with every unit at
a P limit raises :class:`~pp_islanded.exceptions.IslandInfeasible`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pp_islanded.model import DroopState, IslandModel
from pp_islanded.newton.loop import Progress
from pp_islanded.newton.unknowns import NewtonState, Unknowns


@dataclass
class ActiveSetLoop:
    """Memory of the active-set loop: the sets seen and whether it changes one unit a pass."""

    max_passes: int
    tol: float
    gen_lims: bool
    seen: set = field(default_factory=set)
    one_at_a_time: bool = False


def _one_at_a_time(
    st: NewtonState, pr: Progress, new: DroopState, changed, new_pv, changed_pv, gap_pv
):
    """Change only the unit (droop first, else gen) farthest off its rule."""
    if changed.any():
        gap = np.where(changed, np.abs(new.p - pr.p_d) + np.abs(new.q - pr.q_d), -1.0)
        pick = np.zeros(len(changed), dtype=bool)
        pick[int(np.argmax(gap))] = True
        new.p_state = np.where(pick, new.p_state, st.p_state).astype(np.int8)
        new.q_state = np.where(pick, new.q_state, st.q_state).astype(np.int8)
        new_pv = st.pv_state.copy()
    else:
        pick = int(np.argmax(np.where(changed_pv, gap_pv, -1.0)))
        new_pv = np.where(np.arange(len(st.pv_state)) == pick, new_pv, st.pv_state)
    return new_pv.astype(np.int8)


def next_active_set(
    st: NewtonState, slots: Unknowns, pr: Progress, loop: ActiveSetLoop
) -> str | None:
    """Apply the limit rules at the converged state ``st``.

    Returns:
        None when the set is its own fixed point (done), "" when the set changed (``st``
        holds it; solve again), else the failure message (the pass limit).

    Raises:
        IslandInfeasible: every unit of an island would sit at a P limit.
    """
    model = st.model
    top = model.topology
    new = model.limit_droop(
        *model.droop_pq(st.vm, st.f, st.p_fix, st.q_fix), st.p_state, st.q_state, tol=loop.tol
    )
    changed = (new.p_state != st.p_state) | (new.q_state != st.q_state)
    new_pv, gap_pv = pv_states(
        model, st.pv_state, st.q_gen[top.pv_bus], st.vm[top.pv_bus], loop.tol, loop.gen_lims
    )
    changed_pv = new_pv != st.pv_state
    if not changed.any() and not changed_pv.any():
        return None
    model.check_saturation(new.p_state, pr.p_d, algorithm="newton", iterations=pr.it, f_hz=st.f)
    loop.seen.add(st.p_state.tobytes() + st.q_state.tobytes() + st.pv_state.tobytes())
    key = new.p_state.tobytes() + new.q_state.tobytes() + new_pv.tobytes()
    if loop.one_at_a_time or key in loop.seen:
        loop.one_at_a_time = True
        new_pv = _one_at_a_time(st, pr, new, changed, new_pv, changed_pv, gap_pv)
    if pr.passes >= loop.max_passes:
        return f"the droop units' active set (limits) still changes after {pr.passes} Newton solves"
    st.p_state, st.q_state = new.p_state, new.q_state
    back = (st.pv_state != 0) & (new_pv == 0)  # a gen back to holding |V|: from its limit
    st.q_gen[top.pv_bus[back]] = np.where(
        st.pv_state[back] > 0, top.pv_qmax[back], top.pv_qmin[back]
    )
    st.pv_state = new_pv
    slots.hold(st, pr.p_d, pr.q_d)
    return ""


def pv_states(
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
    over = holding & (q_held > model.topology.pv_qmax + tol)
    under = holding & (q_held < model.topology.pv_qmin - tol)
    out[over] = 1
    out[under] = -1
    up = (state > 0) & (vm > model.topology.pv_vm + tol)
    down = (state < 0) & (vm < model.topology.pv_vm - tol)
    out[up | down] = 0
    gap = np.where(over, q_held - model.topology.pv_qmax, 0.0) + np.where(
        under, model.topology.pv_qmin - q_held, 0.0
    )
    gap += np.where(up | down, np.abs(vm - model.topology.pv_vm), 0.0)
    return out.astype(np.int8), gap
