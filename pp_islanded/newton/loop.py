"""The Newton loop of one active set: iterate until the largest bus mismatch is below the
tolerance, the iteration limit is reached or the step fails (a dense LU up to
:data:`DENSE_MAX` unknowns, where SuperLU's set-up costs more than the factorisation; sparse
LU, ``spsolve``, above)."""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.sparse.linalg import MatrixRankWarning, spsolve

from pp_islanded.newton.unknowns import NewtonState, Unknowns

#: Jacobians up to this many rows are solved dense (LAPACK): on case33bw's 66 unknowns
#: 25 us against 125 us for ``spsolve``.
DENSE_MAX = 200


@dataclass
class Progress:
    """What the passes of one solve have done so far (iterations over all passes)."""

    it: int = 0
    passes: int = 0
    history: list = field(default_factory=list)
    mis: float = 0.0
    worst: int = 0
    p_d: np.ndarray | None = None
    q_d: np.ndarray | None = None
    ybus: object = None  # Y_bus at the last converged iterate's frequencies


def _record(st: NewtonState, pr: Progress, F: np.ndarray, inj, it_pass: int) -> None:
    """The largest mismatch [MVA], its bus and the history record of the iterate
    (:func:`~pp_islanded.solution.numeric_history_frame`)."""
    model = st.model
    base = model.base_mva
    absF = np.maximum(np.abs(F.real), np.abs(F.imag))
    nb = model.n_bus
    pr.worst = int(np.argmax(absF)) if nb else 0
    pr.mis = float(absF[pr.worst]) * base if nb else 0.0
    pq = np.column_stack([inj[0], inj[1]]).ravel() * base  # p, q of each unit in turn
    row = np.concatenate([[pr.it], st.f, pq, [pr.mis, pr.passes]])
    if it_pass == 0 and pr.passes > 1:
        pr.history[-1] = row  # the same iterate, now with the new active set
    else:
        pr.history.append(row)


def _step(J, F: np.ndarray) -> tuple[np.ndarray | None, str]:
    """The Newton step (``J`` dense or sparse), or None and why it failed."""
    rhs = -np.concatenate([F.real, F.imag])
    if isinstance(J, np.ndarray):
        try:
            dx = np.linalg.solve(J, rhs)
        except np.linalg.LinAlgError as err:
            return None, f"singular Jacobian ({err})"
    else:
        with warnings.catch_warnings():
            warnings.simplefilter("error", MatrixRankWarning)
            try:
                dx = spsolve(J, rhs)
            except (MatrixRankWarning, RuntimeError) as err:
                return None, f"singular Jacobian ({err})"
    if not np.all(np.isfinite(dx)):
        return None, "singular Jacobian (non-finite Newton step)"
    return dx, ""


def newton_pass(
    st: NewtonState,
    slots: Unknowns,
    pr: Progress,
    *,
    tolerance_mva: float,
    max_iteration: int,
    dsbus_dv: Callable,
) -> tuple[bool, str]:
    """Newton iterations for the current active set; returns (converged, message)."""
    pr.passes += 1
    it_pass = 0
    while True:
        model = st.model
        V = st.voltage
        Ybus, dY = model.ybus_and_derivative(st.f)
        inj = model.droop_injection(st.vm, st.f, st.p_state, st.q_state, st.p_fix, st.q_fix)
        pr.p_d, pr.q_d = inj[0], inj[1]
        F = model.bus_residual(V, st.f, inj[0], inj[1], Ybus, slots.s_gen(st))
        _record(st, pr, F, inj, it_pass)
        if not np.isfinite(pr.mis):
            return False, "the iteration diverged (non-finite mismatch)"
        if pr.mis < tolerance_mva:
            pr.ybus = Ybus
            return True, ""
        if it_pass >= max_iteration:
            return False, f"no convergence after {max_iteration} iterations"
        dense = 2 * model.n_bus <= DENSE_MAX
        dx, message = _step(slots.jacobian(st, V, Ybus, dY, inj, dsbus_dv, dense=dense), F)
        if dx is None:
            return False, message
        slots.apply(st, dx)
        pr.it += 1
        it_pass += 1
        if np.any(st.f <= 0) or np.any(st.vm <= 0):
            return False, "the iteration diverged (non-positive frequency or voltage)"
