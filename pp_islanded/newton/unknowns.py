"""The Newton solver's unknowns: what each slot of the step means, in one place.

Slots, in the order of the Jacobian's columns: one angle per bus but each island's
reference, one |V| per bus and one f_k per island. A slot whose quantity is held takes
another unknown instead (the pattern of pandapipes' named slots):

* angle of a further slack bus of an island -> that slack's P (dF_P/dP = -1);
* |V| of a voltage-holding unit's bus (nq = 0, off its Q limits) -> its Q, of a slack or a
  PV bus holding its voltage -> the gens' Q (dF_Q/dQ = -1);
* f_k held by an isochronous unit (off its P limits) -> its P (dF/dP = -(1 + j dQ/dP) at
  its bus), by secondary control -> the signal s_k (-alpha_d (1 + j dQ/dP) at the
  participants' buses), by the grid -> the reference slack's P (-1 at its bus).

:class:`Unknowns` builds the Jacobian's columns and applies the step from that one map;
:class:`NewtonState` holds everything a solve changes (the model is never written).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.sparse import csc_matrix, csr_matrix

from pp_islanded.model import IslandModel
from pp_islanded.model.units import per_step
from pp_islanded.sparse import matvec, with_data


@dataclass
class NewtonState:
    """Iterate and active set of one Newton solve (ppci order, pu; f [Hz]).

    ``model`` is the model at the current secondary signals ``sig`` (the base model when
    secondary control is off); the ``hold_*`` masks say which slots hold another unknown.
    """

    model: IslandModel
    vm: np.ndarray
    va: np.ndarray
    f: np.ndarray
    p_fix: np.ndarray
    q_fix: np.ndarray
    p_state: np.ndarray
    q_state: np.ndarray
    pv_state: np.ndarray
    q_gen: np.ndarray
    p_slack: np.ndarray
    sig: np.ndarray
    hold_isl: np.ndarray
    hold_bus: np.ndarray
    sec_hold: np.ndarray
    gen_bus_held: np.ndarray

    @property
    def voltage(self) -> np.ndarray:
        """Complex bus voltages [pu]."""
        return self.vm * np.exp(1j * self.va)


try:  # pandapower's numba kernel of dS/dV (the values of dS_dVm, dS_dVa in Y_bus's structure)
    from pandapower.pf.dSbus_dV_numba import dSbus_dV as _NUMBA_DSBUS
    from pandapower.pf.dSbus_dV_numba import dSbus_dV_numba_sparse as _NUMBA_KERNEL
except ImportError:  # pragma: no cover - numba missing
    _NUMBA_DSBUS = _NUMBA_KERNEL = None

#: Jacobian sparsity patterns kept between solves, keyed by the sizes and the (row, column)
#: of every entry (one per net and active set / held slots seen; cleared when full).
_MAX_PATTERNS = 64
_PATTERNS: dict = {}


class Unknowns:
    """The slot map of one solve of ``base`` (the model without secondary signals)."""

    def __init__(self, base: IslandModel):
        top, units = base.topology, base.units
        self.base = base
        self.nb, self.ni = base.n_bus, base.n_island
        ref = np.zeros(self.nb, dtype=bool)
        ref[top.ref_bus] = True
        self.pvpq = np.flatnonzero(~ref)  # angle slots
        self.npvpq = n = len(self.pvpq)
        self.extra_bus = top.slack_bus[top.slack_extra]
        self.extra_col = np.searchsorted(self.pvpq, self.extra_bus)  # their angle slots
        self.free_va = np.ones(n, dtype=bool)
        self.free_va[self.extra_col] = False
        # the angle slot of each bus' angle (-1: a reference's, or a further slack's whose
        # slot its P takes)
        self.va_col = np.full(self.nb, -1, dtype=np.int64)
        self.va_col[self.pvpq] = np.arange(n)
        self.va_col[self.extra_bus] = -1
        self.has_gens = bool(len(top.slack_bus) or len(top.pv_bus))
        self.grid_isl = np.flatnonzero(top.grid)
        self.iso_u = np.flatnonzero(units.iso)
        self.vfix_u = np.flatnonzero(units.vfix)
        self.sec = base.secondary.any
        self.rows = np.arange(self.nb)
        self._y_coords: tuple | None = None

    # ------------------------------------------------------------------ held quantities
    def hold(self, st: NewtonState, p_now: np.ndarray, q_now: np.ndarray) -> None:
        """Fix f / |V| where an isochronous / voltage-holding unit is off its limits; its P
        / Q (from ``p_now`` / ``q_now`` where not yet known) takes the slot. Likewise at
        slack buses (always), PV buses holding their voltage and secondary islands.

        The iterate may carry a trailing step axis (vm, va: buses x S, f, sig: islands x S,
        p_fix, q_fix, ``p_now``, ``q_now``: units x S; the model's set-points per unit or
        units x S): the active set and the hold masks stay one per call (all its steps)."""
        model = st.model
        units, top = model.units, model.topology
        on_p = units.iso & (st.p_state == 0)
        on_q = units.vfix & (st.q_state == 0)
        fix_p = np.where(np.isfinite(st.p_fix), st.p_fix, per_step(p_now, st.p_fix))
        fix_q = np.where(np.isfinite(st.q_fix), st.q_fix, per_step(q_now, st.q_fix))
        st.p_fix = np.where(per_step(on_p, fix_p), fix_p, np.nan)
        st.q_fix = np.where(per_step(on_q, fix_q), fix_q, np.nan)
        st.hold_isl[:] = False
        st.hold_isl[units.island[on_p]] = True
        st.f[units.island[on_p]] = per_step(units.f_ref, st.f)[on_p]
        st.hold_bus[:] = False
        st.hold_bus[units.bus[on_q]] = True
        st.vm[units.bus[on_q]] = per_step(units.vm_ref, st.vm)[on_q]
        if self.sec:  # f_k = f_t while a participant is on its law; s_k takes the slot
            st.sec_hold[:] = model.secondary_holding(st.p_state)
            st.hold_isl[st.sec_hold] = True
            st.f[st.sec_hold] = per_step(model.secondary.f_target, st.f)[st.sec_hold]
        st.hold_isl[self.grid_isl] = True
        st.f[self.grid_isl] = model.f_nom
        holding = top.pv_bus[st.pv_state == 0]
        st.gen_bus_held[:] = False
        st.gen_bus_held[top.slack_bus] = True
        st.gen_bus_held[holding] = True
        st.hold_bus[st.gen_bus_held] = True
        st.vm[holding] = per_step(top.pv_vm, st.vm)[st.pv_state == 0]

    def s_gen(self, st: NewtonState) -> np.ndarray | None:
        """Injection of the ext_grids and gens per bus [pu] (None without any; buses x S
        for an iterate with a step axis, see :meth:`hold`)."""
        if not self.has_gens:
            return None
        top = st.model.topology
        out = np.zeros(np.shape(st.q_gen), dtype=complex)  # buses (x S)
        q_held = st.q_gen[top.pv_bus]
        state = per_step(st.pv_state, q_held)
        q_pv = np.where(
            state > 0,
            per_step(top.pv_qmax, q_held),
            np.where(state < 0, per_step(top.pv_qmin, q_held), q_held),
        )
        out[top.pv_bus] = per_step(top.pv_p, q_pv) + 1j * q_pv
        out[top.slack_bus] += st.p_slack + 1j * st.q_gen[top.slack_bus]
        return out

    def names(self, st: NewtonState) -> list[str]:
        """What each slot of the step means at the state ``st`` (the Jacobian's column
        order): ``va[bus b]``, ``vm[bus b]``, ``f[k]`` or the unknown that took the slot,
        ``P_slack[bus b]``, ``Q_droop[row]``, ``Q_slack[bus b]``, ``Q_gen[bus b]``,
        ``P_droop[row]``, ``s[k]`` (buses in ppci order, rows of ``net.droop``)."""
        top, units = st.model.topology, st.model.units
        extra = set(self.extra_col.tolist())
        out = [
            f"P_slack[bus {b}]" if j in extra else f"va[bus {b}]" for j, b in enumerate(self.pvpq)
        ]
        vfix = {int(units.bus[u]): units.index[u] for u in self.vfix_u if st.q_state[u] == 0}
        slack = set(top.slack_bus.tolist())
        for b in range(self.nb):
            if not st.hold_bus[b]:
                out.append(f"vm[bus {b}]")
            elif b in vfix:
                out.append(f"Q_droop[{vfix[b]}]")
            else:
                out.append(f"Q_slack[bus {b}]" if b in slack else f"Q_gen[bus {b}]")
        for k in range(self.ni):
            if not st.hold_isl[k]:
                out.append(f"f[{k}]")
            elif top.grid[k]:
                out.append(f"P_slack[bus {top.ref_bus[k]}]")
            elif st.sec_hold[k]:
                out.append(f"s[{k}]")
            else:
                out.append(f"P_droop[{units.index[units.island_iso[k]]}]")
        return out

    # ------------------------------------------------------------------ the Jacobian
    def jacobian(
        self,
        st: NewtonState,
        V: np.ndarray,
        Ybus: csr_matrix,
        dY: csr_matrix,
        inj: tuple,
        dsbus_dv: Callable,
        dense: bool = False,
    ) -> csc_matrix | np.ndarray:
        """The Jacobian [d(P, Q) / d slots] at the state; ``inj``: the droop injection's
        (p, q, dP/df, dQ/d|V|, dQ/df, dQ/dP) (:meth:`IslandModel.droop_injection`).

        Assembled once from (row, column, value) triplets of its three column blocks (angle
        slots, |V| slots, f slots) and their real and imaginary parts: one sparse build
        (``dense=True``: the same values in a dense array, for a dense LU).
        """
        model = st.model
        nb, rows = self.nb, self.rows
        _, _, dp_df, dq_dvm, dq_df, dq_dp = inj
        (r_m, c_m, dm), (r_a, c_a, da) = self._ds_dv(Ybus, V, dsbus_dv)
        load_dvm, load_df = model.loads.derivatives(st.vm, st.f)
        diag_vm = load_dvm + 1j * matvec(model.units.C, dq_dvm)
        # |V| slots: dS/d|V| - the injections' diagonal; a held |V_b| gives its slot to
        # Q_b (dF_Q/dQ_b = -1): its column is -j on the diagonal
        keep = ~st.hold_bus[c_m]
        r_vm = np.concatenate([r_m[keep], rows])
        c_vm = np.concatenate([c_m[keep], rows]) + self.npvpq
        d_vm = np.concatenate([dm[keep], np.where(st.hold_bus, -1j, -diag_vm)])
        # angle slots (not the references'; a further slack's P takes its angle's slot)
        col = self.va_col[c_a]
        keep = col >= 0
        r_va = np.concatenate([r_a[keep], self.extra_bus])
        c_va = np.concatenate([col[keep], self.extra_col])
        d_va = np.concatenate([da[keep], -np.ones(len(self.extra_bus), dtype=complex)])
        r_f, c_f, d_f = self._frequency_columns(st, V, dY, dp_df, dq_df, dq_dp, load_df)
        r = np.concatenate([r_va, r_vm, r_f])
        c = np.concatenate([c_va, c_vm, c_f + self.npvpq + nb])
        d = np.concatenate([d_va, d_vm, d_f])
        inverse, template, flat = self._pattern(r, c)
        data = np.bincount(
            inverse, weights=np.concatenate([d.real, d.imag]), minlength=len(template.data)
        )
        if not dense:
            return with_data(template, data)
        out = np.zeros(template.shape[0] * template.shape[1])
        out[flat] = data
        return out.reshape(template.shape)

    def _ds_dv(self, Ybus: csr_matrix, V: np.ndarray, dsbus_dv: Callable) -> tuple:
        """(rows, columns, values) of dS/d|V| and dS/dVa. pandapower's numba kernel where
        ``dsbus_dv`` is its numba version (its values come in Y_bus's own structure, whose
        coordinates are kept while Y_bus keeps its index arrays), else ``dsbus_dv``."""
        if dsbus_dv is _NUMBA_DSBUS and _NUMBA_KERNEL is not None:
            if self._y_coords is None or self._y_coords[0] is not Ybus.indptr:
                rows, cols = _coordinates(Ybus)
                self._y_coords = (Ybus.indptr, rows, cols)
            _, rows, cols = self._y_coords
            dm, da = _NUMBA_KERNEL(
                Ybus.data, Ybus.indptr, Ybus.indices, V, V / np.abs(V), np.zeros(len(V), complex)
            )
            return (rows, cols, dm), (rows, cols, da)
        dS_dVm, dS_dVa = dsbus_dv(Ybus, V)
        return (*_coordinates(dS_dVm), dS_dVm.data), (*_coordinates(dS_dVa), dS_dVa.data)

    def _pattern(self, r: np.ndarray, c: np.ndarray) -> tuple:
        """The position of each real / imaginary part of the complex entries at (r, c) in
        the stacked Jacobian's csc data (duplicates summed), a csc template of that
        structure and each stored entry's position in the row-major dense matrix; built
        once per pattern (the active set and held slots decide it) and kept
        (:data:`_PATTERNS`)."""
        key = (self.nb, self.npvpq, self.ni, r.tobytes(), c.tobytes())
        found = _PATTERNS.get(key)
        if found is not None:
            return found
        n_rows = 2 * self.nb
        lin = np.tile(c, 2) * n_rows + np.concatenate([r, r + self.nb])
        keys, inverse = np.unique(lin, return_inverse=True)
        n_cols = self.npvpq + self.nb + self.ni
        indptr = np.searchsorted(keys // n_rows, np.arange(n_cols + 1)).astype(np.int32)
        indices = (keys % n_rows).astype(np.int32)
        template = csc_matrix((np.zeros(len(keys)), indices, indptr), shape=(n_rows, n_cols))
        found = (inverse, template, indices * n_cols + keys // n_rows)
        if len(_PATTERNS) >= _MAX_PATTERNS:
            _PATTERNS.clear()
        _PATTERNS[key] = found
        return found

    def _f_slot_units(self, st: NewtonState) -> tuple[np.ndarray, np.ndarray | float]:
        """Units whose P (isochronous) or shift (secondary participants) fills an f slot,
        and their weights (1, alpha_d)."""
        units = st.model.units
        on_p = self.iso_u[st.p_state[self.iso_u] == 0]
        if not self.sec:
            return on_p, 1.0
        alpha = st.model.secondary.alpha
        sp = np.flatnonzero((alpha > 0) & (st.p_state == 0) & st.sec_hold[units.island])
        w_p = np.concatenate([np.ones(len(on_p)), alpha[sp]])
        return np.concatenate([on_p, sp]), w_p

    def _frequency_columns(self, st, V, dY, dp_df, dq_df, dq_dp, load_df) -> tuple:
        """dF/df_k, or the column of the unknown that holds island k's f slot, as (rows,
        columns, values) triplets."""
        model = st.model
        units, top = model.units, model.topology
        col_f = V * np.conj(matvec(dY, V)) - matvec(units.C, dp_df + 1j * dq_df) - load_df
        col_f = np.where(st.hold_isl[top.bus_island], 0.0, col_f)  # f_k held there
        on_p, w_p = self._f_slot_units(st)
        grid = self.grid_isl
        values = np.concatenate([col_f, -w_p * (1.0 + 1j * dq_dp[on_p]), -np.ones(len(grid))])
        r = np.concatenate([self.rows, units.bus[on_p], top.ref_bus[grid]])
        c = np.concatenate([top.bus_island, units.island[on_p], grid])
        return r, c, values

    # ------------------------------------------------------------------ the step
    def apply(self, st: NewtonState, dx: np.ndarray) -> None:
        """Apply the Newton step ``dx`` to each slot's unknown (``dx``: slots, or slots x S
        for an iterate with a trailing step axis, see :meth:`hold`)."""
        n, nb = self.npvpq, self.nb
        units, top = self.base.units, self.base.topology
        d_va = dx[:n]
        if len(self.extra_bus):  # a further slack's angle slot holds its P
            st.va[self.pvpq] += np.where(per_step(self.free_va, d_va), d_va, 0.0)
        else:
            st.va[self.pvpq] += d_va
        d_vm = dx[n : n + nb]
        d_f = dx[n + nb :]
        st.vm += np.where(per_step(st.hold_bus, d_vm), 0.0, d_vm)
        st.f = st.f + np.where(per_step(st.hold_isl, d_f), 0.0, d_f)
        st.p_fix[self.iso_u] += d_f[units.island[self.iso_u]]  # NaN stays NaN (not held)
        if self.sec and st.sec_hold.any():
            d_s = np.where(per_step(st.sec_hold, d_f), d_f, 0.0)
            st.sig = self.base.secondary.signal(st.sig + d_s)
            st.model = self.base.with_secondary_signal(st.sig)
        st.q_fix[self.vfix_u] += d_vm[units.bus[self.vfix_u]]
        if self.has_gens:
            sl_ref = ~top.slack_extra
            st.q_gen[st.gen_bus_held] += d_vm[st.gen_bus_held]
            st.p_slack[sl_ref] += d_f[top.slack_island[sl_ref]]
            st.p_slack[top.slack_extra] += d_va[self.extra_col]


def _coordinates(m: csr_matrix) -> tuple[np.ndarray, np.ndarray]:
    """Row and column of each stored entry of a csr matrix (in ``m.data`` order)."""
    rows = np.repeat(np.arange(m.shape[0]), np.diff(m.indptr))
    return rows, m.indices
