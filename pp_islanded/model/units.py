"""Units: the droop units' parameters, their P-f and Q-V laws and the one limit rule.

Droop unit d at bus b_d in island k_d (pu of ``net.sn_mva``):
P_d = p_ref_d + (f_ref_d - f_k) / mp_d, Q_d = q_ref_d + (vm_ref_d - |V_b|) / nq_d, within
its limits (:meth:`Units.limit_droop`, the one place both algorithms take the rule from).
mp_d = 0 (isochronous): the unit holds f_k = f_ref_d and its P balances the island; nq_d =
0: it holds |V_b| = vm_ref_d and its Q balances the bus (``inv_mp``, ``inv_nq`` hold 1/mp,
1/nq with 0 for those units). In a grid-connected island an mp = 0 unit runs on base load
(P = p_ref). Behind a virtual impedance b_d is the unit's internal bus (``term_bus`` its
own bus), so |V_b| is the internal |E| (:mod:`pp_islanded.virtual_impedance`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import pandas as pd
from scipy.sparse import csr_matrix

from pp_islanded.model.frozen import Part
from pp_islanded.model.topology import Topology
from pp_islanded.schema import LIMIT_COLUMNS
from pp_islanded.validate.islands import check_isochronous_units, check_voltage_holding
from pp_islanded.virtual_impedance import VirtualImpedances


def per_step(values: np.ndarray, like: np.ndarray) -> np.ndarray:
    """``values`` (one per unit, bus or island) broadcastable against ``like``: a trailing
    step axis added where ``like`` has one (S steps: ``like`` is rows x S) and ``values``
    not; unchanged otherwise (one step: the same array, so S = 1 stays bit-identical)."""
    extra = np.ndim(like) - np.ndim(values)
    return values if extra <= 0 else np.reshape(values, np.shape(values) + (1,) * extra)


@dataclass(frozen=True, eq=False)
class DroopLimits(Part):
    """Limits of the droop units [pu of ``net.sn_mva``]; no limit is -inf / +inf.

    ``p_lo``, ``p_hi`` are the active power bounds including the apparent power rating:
    with q0 = max(q_min, -q_max, 0) the smallest |Q| the Q limits allow,
    p_hi = min(p_max, sqrt(sn^2 - q0^2)), p_lo = max(p_min, -sqrt(sn^2 - q0^2)) (so that
    every P in [p_lo, p_hi] leaves room for a Q within [q_min, q_max]).
    """

    p_lo: np.ndarray
    p_hi: np.ndarray
    q_min: np.ndarray
    q_max: np.ndarray
    sn: np.ndarray
    any: bool

    @classmethod
    def from_table(cls, droop: pd.DataFrame, base_mva: float) -> DroopLimits:
        n = len(droop)
        raw = {
            c: (droop[c].values.astype(float) if c in droop.columns else np.full(n, np.nan))
            / base_mva
            for c in LIMIT_COLUMNS
        }
        given = any(np.isfinite(v).any() for v in raw.values())

        def bound(v, default):
            return np.where(np.isfinite(v), v, default)

        q_min = bound(raw["q_min_mvar"], -np.inf)
        q_max = bound(raw["q_max_mvar"], np.inf)
        sn = bound(raw["sn_mva"], np.inf)
        q0 = np.maximum(np.maximum(q_min, -q_max), 0.0)
        p_cap = np.sqrt(np.maximum(sn * sn - q0 * q0, 0.0))
        p_hi = np.minimum(bound(raw["p_max_mw"], np.inf), p_cap)
        p_lo = np.maximum(bound(raw["p_min_mw"], -np.inf), -p_cap)
        return cls(p_lo=p_lo, p_hi=p_hi, q_min=q_min, q_max=q_max, sn=sn, any=given)


@dataclass
class DroopState:
    """Droop units' injections [pu] and active set: state -1 at the lower limit, 0 on the
    droop law, +1 at the upper limit (``p_state`` for P, ``q_state`` for Q)."""

    p: np.ndarray
    q: np.ndarray
    p_state: np.ndarray
    q_state: np.ndarray


def _next_state(
    law: np.ndarray, lo: np.ndarray, hi: np.ndarray, state: np.ndarray, tol: float
) -> np.ndarray:
    """Active set for one quantity: a unit at a limit stays there while its law asks for at
    least the limit (within ``tol``), and returns to its law otherwise, even where its law
    is past the other limit; a unit on its law goes to the limit its law exceeds by more
    than ``tol``."""
    lo, hi = per_step(lo, law), per_step(hi, law)
    out = np.where(law > hi + tol, 1, np.where(law < lo - tol, -1, 0)).astype(np.int8)
    keep_hi = (state == 1) & (law >= hi - tol)
    keep_lo = (state == -1) & (law <= lo + tol)
    out = np.where(keep_hi, 1, np.where(keep_lo, -1, out))
    # one step at a time (a limit to the law, the law to a limit): where a unit's own
    # output moves its law by more than its range (a unit behind a virtual impedance at a
    # weak bus), a jump from limit to limit repeats forever; an isochronous /
    # voltage-holding unit (law +-inf, see droop_pq) so returns to holding f / |V|
    cross = ((state == 1) & (law < lo - tol)) | ((state == -1) & (law > hi + tol))
    return np.where(cross, 0, out).astype(np.int8)


@dataclass(frozen=True, eq=False)
class Units(Part):
    """The in-service droop units (arrays over the units, ``net.droop`` order).

    Attributes:
        index: ``net.droop`` row of each unit; bus_pp: its pandapower bus.
        bus: ppci bus its laws act on (the internal bus behind a virtual impedance);
            term_bus: its own (terminal) ppci bus; island: its island.
        mp [Hz/pu], nq [pu/pu], inv_mp, inv_nq: gains and their inverses (0 for mp = 0 /
            nq = 0); iso, vfix, base_load: isochronous, voltage-holding, base-load units.
        p_ref, q_ref [pu], f_ref [Hz], vm_ref [pu]: set-points (p_ref shifted by secondary
            control in a model of :meth:`IslandModel.with_secondary_signal`).
        limits: :class:`DroopLimits`; island_iso: per island its isochronous unit, or -1.
        C: ppci bus x unit incidence (sparse); virtual: the virtual impedances or None.
    """

    index: np.ndarray
    bus_pp: np.ndarray
    bus: np.ndarray
    term_bus: np.ndarray
    island: np.ndarray
    mp: np.ndarray
    nq: np.ndarray
    inv_mp: np.ndarray
    inv_nq: np.ndarray
    iso: np.ndarray
    vfix: np.ndarray
    base_load: np.ndarray
    p_ref: np.ndarray
    q_ref: np.ndarray
    f_ref: np.ndarray
    vm_ref: np.ndarray
    limits: DroopLimits
    island_iso: np.ndarray
    C: csr_matrix
    virtual: VirtualImpedances | None = None

    @cached_property
    def rated(self) -> bool:
        """Whether any unit has an apparent power rating (sn_mva)."""
        return bool(np.isfinite(self.limits.sn).any())

    @cached_property
    def has_iso(self) -> bool:
        """Whether any unit is isochronous (mp = 0)."""
        return bool(self.iso.any())

    @cached_property
    def has_vfix(self) -> bool:
        """Whether any unit holds its voltage (nq = 0)."""
        return bool(self.vfix.any())

    def droop_pq(
        self,
        vm: np.ndarray,
        f_island: np.ndarray,
        p_fix: np.ndarray | None = None,
        q_fix: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """P and Q [pu] of each droop unit from its droop laws.

            P_d = p_ref_d + (f_ref_d - f_k) / mp_d,   Q_d = q_ref_d + (vm_ref_d - |V_b|) / nq_d

        An isochronous unit (mp = 0) holding its island's f at f_ref has no P law: its P is
        whatever balances the island, ``p_fix`` [pu] (per unit, NaN where not given). Without
        it (the unit at a P limit, f free) its law is the limit of mp -> 0: +inf where
        f < f_ref (it asks for more), -inf where f > f_ref, p_ref at f = f_ref. Likewise a
        voltage-holding unit (nq = 0): Q = ``q_fix`` while it holds |V| = vm_ref, else +inf
        where |V| < vm_ref, -inf where |V| > vm_ref.
        """
        f_d = np.asarray(f_island, dtype=float)[self.island]
        v_d = vm[self.bus]
        p_ref, f_ref = per_step(self.p_ref, f_d), per_step(self.f_ref, f_d)
        q_ref, vm_ref = per_step(self.q_ref, v_d), per_step(self.vm_ref, v_d)
        p = p_ref + (f_ref - f_d) * per_step(self.inv_mp, f_d)
        q = q_ref + (vm_ref - v_d) * per_step(self.inv_nq, v_d)
        if self.has_iso:
            edge = np.where(f_d < f_ref, np.inf, np.where(f_d > f_ref, -np.inf, p_ref))
            fix = np.full(p.shape, np.nan) if p_fix is None else np.asarray(p_fix, float)
            p = np.where(per_step(self.iso, p), np.where(np.isfinite(fix), fix, edge), p)
        if self.has_vfix:
            edge = np.where(v_d < vm_ref, np.inf, np.where(v_d > vm_ref, -np.inf, q_ref))
            fix = np.full(q.shape, np.nan) if q_fix is None else np.asarray(q_fix, float)
            q = np.where(per_step(self.vfix, q), np.where(np.isfinite(fix), fix, edge), q)
        return p, q

    # ------------------------------------------------------------------ limits
    def q_bounds(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Reactive power bounds [pu] of each unit at active power ``p`` [pu] (P priority).

            q_hi = min(q_max, sqrt(sn^2 - P^2)),   q_lo = max(q_min, -sqrt(sn^2 - P^2))

        Returns (q_lo, q_hi, d q_lo/dP, d q_hi/dP); the derivatives are nonzero where the
        rating's circle is the binding bound.
        """
        lim = self.limits
        if not self.rated:  # no rating: the Q limits (what follows gives)
            shape = np.shape(p)
            lo = np.broadcast_to(per_step(lim.q_min, p), shape).copy()
            hi = np.broadcast_to(per_step(lim.q_max, p), shape).copy()
            return lo, hi, np.zeros(shape), np.zeros(shape)
        sn, q_min, q_max = (per_step(a, p) for a in (lim.sn, lim.q_min, lim.q_max))
        cap = np.sqrt(np.maximum(sn * sn - p * p, 0.0))
        on_hi = cap < q_max
        on_lo = -cap > q_min
        with np.errstate(divide="ignore", invalid="ignore"):
            dcap = np.where(np.isfinite(cap) & (cap > 0), -p / cap, 0.0)
        return (
            np.where(on_lo, -cap, q_min),
            np.where(on_hi, cap, q_max),
            np.where(on_lo, -dcap, 0.0),
            np.where(on_hi, dcap, 0.0),
        )

    def apply_states(
        self, p_law: np.ndarray, q_law: np.ndarray, p_state: np.ndarray, q_state: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Injections for a given active set: P, Q at the limit the state names, else on
        the law; also d Q/d P of the units whose Q is held at the rating's circle."""
        lim = self.limits
        p_lo, p_hi = per_step(lim.p_lo, p_law), per_step(lim.p_hi, p_law)
        p = np.where(p_state > 0, p_hi, np.where(p_state < 0, p_lo, p_law))
        # an isochronous / voltage-holding unit without its unknown P / Q has an infinite
        # law (droop_pq): inject p_ref / q_ref rather than an infinite power
        if self.has_iso:
            p = np.where(np.isfinite(p), p, per_step(self.p_ref, p))
        q_lo, q_hi, dlo, dhi = self.q_bounds(p)
        q = np.where(q_state > 0, q_hi, np.where(q_state < 0, q_lo, q_law))
        if self.has_vfix:
            q = np.where(np.isfinite(q), q, per_step(self.q_ref, q))
        dq_dp = np.where(q_state > 0, dhi, np.where(q_state < 0, dlo, 0.0))
        return p, q, dq_dp

    def limit_droop(
        self,
        p_law: np.ndarray,
        q_law: np.ndarray,
        p_state: np.ndarray | None = None,
        q_state: np.ndarray | None = None,
        tol: float = 0.0,
        keep: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> DroopState:
        """The limit rule of the droop units, given their law values ``p_law``, ``q_law``
        [pu] (:meth:`droop_pq`); the one place both algorithms take it from.

        P first: a unit whose law asks for more than p_hi (less than p_lo) holds that limit,
        else it follows its law. Then Q within the bounds at that P (:meth:`q_bounds`, the
        apparent power rating with P priority), likewise. With ``tol = 0`` and no states
        this is P = clip(P_law, p_lo, p_hi), Q = clip(Q_law, q_lo(P), q_hi(P)).

        ``p_state``, ``q_state`` (the current active set, see :class:`DroopState`) add
        hysteresis: a unit at a limit stays there while its law asks for at least the limit
        minus ``tol`` [pu], else it returns to its law (never straight to the other limit);
        a unit on its law moves to a limit only when its law exceeds it by more than
        ``tol``. An active-set iteration ends when this stops changing the state; every
        unit then follows the rule without states, within ``tol``.

        ``keep`` (P, Q masks per unit): units that stay in the given state (the held slots
        of a Newton iterate, :mod:`pp_islanded.newton.unknowns`: an isochronous unit in
        state 0 injects its unknown P, unclipped). Laws and states may carry a trailing
        step axis (units x S; masks and limits per unit).
        """
        zero = np.zeros(np.shape(p_law), dtype=np.int8)
        lim = self.limits
        old_p = zero if p_state is None else p_state
        old_q = zero if q_state is None else q_state
        ps = _next_state(p_law, lim.p_lo, lim.p_hi, old_p, tol)
        if keep is not None:
            ps = np.where(per_step(keep[0], ps), old_p, ps).astype(np.int8)
        p_lo, p_hi = per_step(lim.p_lo, p_law), per_step(lim.p_hi, p_law)
        # an isochronous / voltage-holding unit back from a limit (infinite law, see
        # droop_pq) keeps that limit's value until its P / Q becomes the unknown again
        p_law = np.where(
            np.isinf(p_law) & (ps == 0),
            np.where(old_p > 0, p_hi, np.where(old_p < 0, p_lo, p_law)),
            p_law,
        )
        p = np.where(ps > 0, p_hi, np.where(ps < 0, p_lo, p_law))
        q_lo, q_hi, _, _ = self.q_bounds(np.where(np.isfinite(p), p, per_step(self.p_ref, p)))
        qs = _next_state(q_law, q_lo, q_hi, old_q, tol)
        if keep is not None:
            qs = np.where(per_step(keep[1], qs), old_q, qs).astype(np.int8)
        q_law = np.where(
            np.isinf(q_law) & (qs == 0),
            np.where(old_q > 0, q_hi, np.where(old_q < 0, q_lo, q_law)),
            q_law,
        )
        p, q, _ = self.apply_states(p_law, q_law, ps, qs)
        return DroopState(p=p, q=q, p_state=ps, q_state=qs)

    def droop_injection(
        self,
        vm: np.ndarray,
        f_island: np.ndarray,
        p_state: np.ndarray | None = None,
        q_state: np.ndarray | None = None,
        p_fix: np.ndarray | None = None,
        q_fix: np.ndarray | None = None,
    ) -> tuple[np.ndarray, ...]:
        """P, Q [pu] of each unit for a fixed active set and their derivatives.

        ``p_state``/``q_state`` None: the active set of :meth:`limit_droop` at (vm, f).

        ``p_fix``, ``q_fix``: the P of isochronous and the Q of voltage-holding units
        (:meth:`droop_pq`).

        Returns (p, q, dP/df [pu/Hz], dQ/d|V| [pu/pu], dQ/df [pu/Hz], dQ/dP): on the laws
        dP/df = -1/mp and dQ/d|V| = -1/nq (0 for mp = 0 / nq = 0); at a limit 0, except
        that a Q held at the rating's circle moves with a P on its law: dQ/df = dQ/dP *
        dP/df.
        """
        p_law, q_law = self.droop_pq(vm, f_island, p_fix, q_fix)
        if p_state is None or q_state is None:
            st = self.limit_droop(p_law, q_law)
            p_state, q_state = st.p_state, st.q_state
        p, q, dq_dp = self.apply_states(p_law, q_law, p_state, q_state)
        dp_df = np.where(p_state == 0, -per_step(self.inv_mp, p_state), 0.0)
        dq_dvm = np.where(q_state == 0, -per_step(self.inv_nq, q_state), 0.0)
        return p, q, dp_df, dq_dvm, dq_dp * dp_df, dq_dp


def build_units(
    droop: pd.DataFrame,
    bus_lookup: np.ndarray,
    topology: Topology,
    base_mva: float,
    virtual: VirtualImpedances | None,
) -> Units:
    """The :class:`Units` of the validated in-service ``droop`` rows; checks the rules that
    need the islands (:mod:`pp_islanded.validate.islands`)."""
    nb, ni = topology.n_bus, topology.n_island
    term_bus = bus_lookup[droop.bus.values.astype(np.int64)]
    d_bus = term_bus.copy()
    if virtual is not None:  # the unit injects at its internal bus, |V| there is its |E|
        d_bus[virtual.unit] = virtual.bus
    index = np.array(droop.index.values)
    island = topology.bus_island[d_bus]
    mp = droop.mp_hz_per_mw.values * base_mva  # Hz per pu
    nq = droop.nq_pu_per_mvar.values * base_mva  # pu V per pu Q
    # an mp = 0 unit in a grid-connected island cannot hold f (the grid does): it runs on
    # base load, P = p_ref (within its limits), like a governor in base-load control
    base_load = (mp == 0) & topology.grid[island]
    iso = (mp == 0) & ~base_load
    vfix = nq == 0
    with np.errstate(divide="ignore"):
        zero = mp == 0  # isochronous or base-load
        inv_mp = np.where(zero, 0.0, 1.0 / np.where(zero, 1.0, mp))
        inv_nq = np.where(vfix, 0.0, 1.0 / np.where(vfix, 1.0, nq))
    check_isochronous_units(index, iso, island)
    held = np.zeros(nb, dtype=bool)  # buses whose |V| an ext_grid or gen holds
    held[topology.slack_bus] = True
    held[topology.pv_bus] = True
    check_voltage_holding(index, vfix, d_bus, held)
    iso_pos = np.flatnonzero(iso)
    island_iso = np.full(ni, -1, dtype=np.int64)
    island_iso[island[iso_pos]] = iso_pos
    nd = len(d_bus)
    return Units(
        index=index,
        bus_pp=droop.bus.values.astype(np.int64),
        bus=d_bus,
        term_bus=term_bus,
        island=island,
        mp=mp,
        nq=nq,
        inv_mp=inv_mp,
        inv_nq=inv_nq,
        iso=iso,
        vfix=vfix,
        base_load=base_load,
        p_ref=droop.p_ref_mw.values / base_mva,
        q_ref=droop.q_ref_mvar.values / base_mva,
        f_ref=droop.f_ref_hz.values.astype(float),
        vm_ref=droop.vm_ref_pu.values.astype(float),
        limits=DroopLimits.from_table(droop, base_mva),
        island_iso=island_iso,
        C=csr_matrix((np.ones(nd), (d_bus, np.arange(nd))), shape=(nb, nd)),
        virtual=virtual,
    )
