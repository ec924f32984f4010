"""The iterate of the block path: the Newton slot map's unknowns with a trailing step axis.

A block iterate is a :class:`~pp_islanded.newton.unknowns.NewtonState` whose arrays carry a
step axis (|V|, angle, the gens' Q: buses x S; f and the secondary signals: islands x S;
the held P and Q of isochronous and voltage-holding units: units x S; the slacks' P:
slacks x S) and whose active set and hold masks are one :class:`Pattern` for all its
steps, the one of the Jacobian J0 that steps it
(:meth:`~pp_islanded.newton.unknowns.Unknowns.hold` sets the masks,
:meth:`~pp_islanded.newton.unknowns.Unknowns.apply` takes the chord step).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from pp_islanded.batch.block_model import Chunk
from pp_islanded.newton.unknowns import NewtonState

#: The step-axis arrays of an iterate.
STEP_FIELDS = ("vm", "va", "f", "p_fix", "q_fix", "sig", "q_gen", "p_slack")


@dataclass(frozen=True)
class Pattern:
    """The active set of one Jacobian (per unit, int8): what its held slots hold.

    ``p_state``, ``q_state``: the units' states (:class:`~pp_islanded.model.DroopState`);
    the isochronous and voltage-holding units keep theirs in every step stepped with it
    (state 0: f / |V| held, P / Q the slot's unknown), the drooping units follow the limit
    rule per step. ``sec_hold``: the islands whose f secondary control holds.
    """

    p_state: np.ndarray
    q_state: np.ndarray
    sec_hold: np.ndarray
    key: bytes

    @classmethod
    def of(cls, p_state, q_state, sec_hold, iso, vfix) -> Pattern:
        """The pattern of these states; its key names the held slots only."""
        p = np.asarray(p_state, dtype=np.int8).copy()
        q = np.asarray(q_state, dtype=np.int8).copy()
        sec = np.asarray(sec_hold, dtype=bool).copy()
        key = p[iso].tobytes() + b"|" + q[vfix].tobytes() + b"|" + sec.tobytes()
        return cls(p, q, sec, key)

    def kept(self, iso: np.ndarray, vfix: np.ndarray, steps: int) -> tuple:
        """The states the isochronous / voltage-holding units keep (0 for the others),
        units x ``steps`` (read-only views)."""
        p = np.where(iso, self.p_state, 0).astype(np.int8)[:, None]
        q = np.where(vfix, self.q_state, 0).astype(np.int8)[:, None]
        shape = (len(p), steps)
        return np.broadcast_to(p, shape), np.broadcast_to(q, shape)


def take(st: NewtonState, cols) -> NewtonState:
    """The steps ``cols`` (positions or a mask) of the iterate ``st`` (copies)."""
    return replace(st, **{k: getattr(st, k)[:, cols] for k in STEP_FIELDS})


def store(into: NewtonState, cols: np.ndarray, st: NewtonState, which=slice(None)) -> None:
    """Write the steps ``which`` of ``st`` into the steps ``cols`` of ``into``."""
    for k in STEP_FIELDS:
        getattr(into, k)[:, cols] = getattr(st, k)[:, which]


def held(ch: Chunk, st: NewtonState, pat: Pattern, iso, vfix) -> Chunk:
    """The chunk ``ch`` with the held unknowns of the iterate ``st`` and the states its
    isochronous / voltage-holding units keep (``pat``)."""
    p_state, q_state = pat.kept(iso, vfix, st.vm.shape[1])
    return replace(ch, p_fix=st.p_fix, q_fix=st.q_fix, sig=st.sig, p_state=p_state, q_state=q_state)


def iterate_of(model, x0: NewtonState, pat: Pattern, steps: int) -> NewtonState:
    """The iterate of ``steps`` steps starting from the one-step state ``x0`` (copies) in
    the active set ``pat``; ``model``: the model the hold masks are taken on."""
    arrays = {k: np.repeat(getattr(x0, k), steps, axis=1) for k in STEP_FIELDS}
    nb, ni = model.n_bus, model.n_island
    return NewtonState(
        model=model,
        p_state=pat.p_state.copy(),
        q_state=pat.q_state.copy(),
        pv_state=np.zeros(len(model.topology.pv_bus), dtype=np.int8),  # PV buses hold |V|
        hold_isl=np.zeros(ni, dtype=bool),
        hold_bus=np.zeros(nb, dtype=bool),
        sec_hold=np.zeros(ni, dtype=bool),
        gen_bus_held=np.zeros(nb, dtype=bool),
        **arrays,
    )
