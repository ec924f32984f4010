"""The frequency-aware island model, shared by every algorithm.

Built once per call from pandapower's own conversion (:mod:`pp_islanded.conversion`), it owns
everything that depends on the frequency f (f_nom = ``net.f_hz``, ratio k = f / f_nom):

* series reactance of lines, impedances, switches and xward branches: X(f) = X * k for
  X > 0 (inductive), X * (1/k) for X < 0 (a series capacitor);
* shunt susceptance of line charging, impedance shunts and ``net.shunt``: B(f) = B * k for
  B > 0 (capacitive), B * (1/k) for B < 0 (inductive, e.g. a reactor);
* transformers (2- and 3-winding): leakage reactance X(f) = X * k, magnetising susceptance
  B_m(f) = B_m / k; with ``trafo_model="t"`` the T circuit is scaled first and then reduced
  to its exact pi equivalent (the same reduction pandapower applies, now at frequency f);
* resistances, conductances, tap ratios and phase shifts do not depend on f; nor do the
  constant-impedance parts of wards and xwards (pz_mw, qz_mvar are given as powers at 1 pu).

It provides Y_bus(f), the analytic dY_bus/df, the branch admittances for results, the
voltage-dependent load model per bus (correct per load, see :class:`IslandModel`), the
droop units mapped to internal bus indices and the island partition, and the droop units'
limit rule (:meth:`IslandModel.limit_droop`, the one place both algorithms take it from).

The same scaling rule is exposed as :func:`frequency_factor` and used, element by element,
by :func:`scale_net_to_frequency` for the nested algorithm (which runs pandapower itself on a
frequency-scaled copy), so both algorithms see one model of the network.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from pandapower.pypower.idx_brch import (
    BR_B,
    BR_B_ASYM,
    BR_G,
    BR_G_ASYM,
    BR_R,
    BR_R_ASYM,
    BR_X,
    BR_X_ASYM,
    F_BUS,
    SHIFT,
    T_BUS,
    TAP,
)
from pandapower.pypower.idx_bus import BASE_KV, BS, BUS_TYPE, GS, PD, PV, QD, REF, VA, VM
from pandapower.pypower.idx_gen import GEN_BUS, GEN_STATUS, PG, QMAX, QMIN, VG
from scipy.sparse import csr_matrix

from pp_islanded.conversion import connected_islands
from pp_islanded.create import LIMIT_COLUMNS
from pp_islanded.exceptions import input_error, island_infeasible
from pp_islanded.virtual_impedance import VirtualImpedances


def frequency_factor(value, ratio):
    """Scaling factor of a reactance or susceptance with the frequency.

    ``value * frequency_factor(value, f/f_nom)`` is the value at f when ``value`` is given
    at f_nom: a positive reactance (inductor) or positive susceptance (capacitor) grows in
    proportion to f, a negative one (capacitor in series, inductor in shunt) in proportion to
    1/f.
    """
    return np.where(np.asarray(value) >= 0, ratio, 1.0 / ratio)


def frequency_factor_derivative(value, ratio, f_nom: float):
    """d frequency_factor / df  [1/Hz]."""
    return np.where(np.asarray(value) >= 0, 1.0 / f_nom, -1.0 / (ratio * ratio * f_nom))


def _pu_shunt_mvar(net, lookup: np.ndarray, base_kv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reactive power [MVAr at 1 pu] of each in-service ``net.shunt`` and its ppci bus.

    The same quantity pandapower adds to the bus (q_mvar * step * (vn_bus/vn_shunt)^2, or the
    step table's q_mvar), so the model can give each shunt its own frequency law.
    """
    s = net.shunt
    if len(s) == 0:
        return np.zeros(0), np.zeros(0, dtype=np.int64)
    active = net["_is_elements"]["shunt"].astype(bool)
    vn = s.vn_kv.values.astype(float)
    bus = lookup[s.bus.values.astype(np.int64)]
    q = s.q_mvar.values * s.step.values
    if "step_dependency_table" in s and s.step_dependency_table.fillna(False).astype(bool).any():
        table = net.shunt_characteristic_table.set_index(["id_characteristic", "step"])["q_mvar"]
        dep = s.step_dependency_table.fillna(False).astype(bool).values
        keys = list(zip(s.id_characteristic_table.values[dep], s.step.values[dep], strict=True))
        q = q.astype(float)
        q[dep] = table.reindex(keys).fillna(0.0).values
    active &= bus < len(base_kv)
    q = q[active] * (base_kv[bus[active]] / vn[active]) ** 2
    return q, bus[active]


@dataclass
class Branches:
    """In-service ppci branches split by their frequency law (arrays over ppci branches)."""

    f_bus: np.ndarray
    t_bus: np.ndarray
    tap: np.ndarray  # complex ratio * exp(j shift)
    r: np.ndarray
    x: np.ndarray
    r_t: np.ndarray  # to-side series (r + r_asym), pandapower's asymmetric impedance
    x_t: np.ndarray
    g_f: np.ndarray  # total shunt at the from side (makeYbus halves it)
    b_f: np.ndarray
    g_t: np.ndarray
    b_t: np.ndarray
    is_trafo: np.ndarray  # leakage X ~ f, magnetising B ~ 1/f
    t_model: np.ndarray  # trafo rows converted as T circuit (trafo_model="t", g or b != 0)
    r_ratio: np.ndarray
    x_ratio: np.ndarray


@dataclass
class DroopLimits:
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


def _solve_clipped_sum(
    a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray, target: float
) -> tuple[float, bool]:
    """x with g(x) = sum_i clip(a_i + b_i x, lo_i, hi_i) = target (b_i > 0), exactly.

    g is continuous, non-decreasing and piecewise linear with breakpoints where a term meets
    a bound. Returns (x, True), or, where the target lies beyond g's range, (the breakpoint
    at which the last term reaches that bound, False).
    """
    g_lo, g_hi = lo.sum(), hi.sum()
    with np.errstate(invalid="ignore"):
        x_lo, x_hi = (lo - a) / b, (hi - a) / b
    if target > g_hi:
        return float(np.max(x_hi)), False
    if target < g_lo:
        return float(np.min(x_lo)), False
    bp = np.concatenate([x_lo, x_hi])
    bp = np.unique(bp[np.isfinite(bp)])
    if not len(bp):
        return float((target - a.sum()) / b.sum()), True
    vals = np.clip(a + b * bp[:, None], lo, hi).sum(axis=1)
    i = int(np.searchsorted(vals, target))
    if i < len(bp) and vals[i] == target:
        return float(bp[i]), True
    if i == 0:  # left of every breakpoint: only terms without a lower bound move
        return float(bp[0] - (vals[0] - target) / b[np.isinf(lo)].sum()), True
    if i == len(bp):
        return float(bp[-1] + (target - vals[-1]) / b[np.isinf(hi)].sum()), True
    x0, x1, g0, g1 = bp[i - 1], bp[i], vals[i - 1], vals[i]
    return float(x0 + (target - g0) / (g1 - g0) * (x1 - x0)), True


def _next_state(
    law: np.ndarray, lo: np.ndarray, hi: np.ndarray, state: np.ndarray, tol: float
) -> np.ndarray:
    """Active set for one quantity: a unit at a limit stays there while its law asks for at
    least the limit (within ``tol``); otherwise it is at the limit its law exceeds by more
    than ``tol``, or on its law."""
    out = np.where(law > hi + tol, 1, np.where(law < lo - tol, -1, 0)).astype(np.int8)
    keep_hi = (state == 1) & (law >= hi - tol)
    keep_lo = (state == -1) & (law <= lo + tol)
    out = np.where(keep_hi, 1, np.where(keep_lo, -1, out))
    # an isochronous / voltage-holding unit at a limit (law +-inf, see droop_pq) whose law
    # turns away from that limit returns to holding f / |V|, not to the opposite limit
    back = np.isinf(law) & (state != 0) & (np.sign(law) != state)
    return np.where(back, 0, out).astype(np.int8)


class IslandModel:
    """Frequency-aware model of the energised islands of a net (ppci indexing, per unit).

    Loads: each bus carries its injection ``S_spec(V) = s_const + s_i*|V| + s_z*|V|^2``
    [pu, generator sign], summed over the loads *with their own* ZIP fractions (not
    pandapower's per-bus average of fractions, which is wrong when a bus mixes loads).
    Loads with a row in ``net.load_dependency`` (:func:`pp_islanded.create_load_dependencies`)
    instead draw, each on its own (arrays ``dep_*`` over those loads, not per bus),
    P_l = p0_l |V_b|^ep_l (1 + kpf_l (f_k - f_nom)/f_nom), Q_l likewise with eq_l, kqf_l
    (p0, q0 = p_mw, q_mvar * scaling [pu]); :meth:`load_injection` adds them and
    :meth:`dependent_injection` gives the Jacobian's d/d|V| and d/df terms.
    With ``load_z_model="series_rl"`` the constant-impedance share of each load is not in
    ``s_z`` (pandapower's |V|^2 law, frequency independent) but a series R-L of its own
    whose reactance follows f (:meth:`series_rl_loads`; also in those two methods).

    Droop unit d at bus b_d, island k_d (all in pu of ``net.sn_mva``):
        P_d = p_ref_d + (f_ref_d - f_k) / mp_d,   Q_d = q_ref_d + (vm_ref_d - |V_b|) / nq_d
    within its limits (:meth:`limit_droop`). mp_d = 0 (isochronous): f_k = f_ref_d and P_d
    balances the island; nq_d = 0: |V_b| = vm_ref_d and Q_d balances the bus
    (:meth:`droop_pq`; ``inv_mp``, ``inv_nq`` hold 1/mp, 1/nq with 0 for those units).

    Virtual impedance (``virtual``, :mod:`pp_islanded.virtual_impedance`): b_d is then the
    unit's internal bus (``d_bus``; its own bus is ``d_term_bus``), joined to its terminal by
    an appended ppci branch r_v + j x_v k that the branch arrays treat like any line, so
    |V_b| above is the internal |E| and P_d, Q_d the power leaving E. Island references
    (``ref_bus``) stay at the terminal bus of each island's first unit.
    Secondary frequency control (:meth:`configure_secondary`): ``p_ref`` is the set-point
    shifted by the island's signal, p_ref0_d + alpha_d s_k (``p_ref0`` the table's value),
    so the laws, limits and balances above apply unchanged.
    """

    def __init__(
        self,
        net,
        ppc: dict,
        ppci: dict,
        droop: pd.DataFrame,
        trafo_model: str,
        load_z_model: str = "admittance",
        virtual: VirtualImpedances | None = None,
    ):
        self.net = net
        self.ppc = ppc
        self.ppci = ppci
        self.base_mva = float(ppci["baseMVA"])
        self.f_nom = float(net.f_hz)
        bus = ppci["bus"]
        self.n_bus = nb = bus.shape[0]
        lookup = net["_pd2ppc_lookups"]["bus"]
        self.bus_lookup = lookup

        self.branches = self._branches(net, ppc, ppci, trafo_model)
        br = self.branches

        # -- islands: numbered in the order of their first droop unit in net.droop, then
        # the islands with a slack (ext_grid / slack gen) but no droop unit
        labels = connected_islands(nb, br.f_bus, br.t_bus)
        d_bus = lookup[droop.bus.values.astype(np.int64)]
        slack_bus = np.flatnonzero(bus[:, BUS_TYPE] == REF)
        first_units = pd.unique(np.concatenate([labels[d_bus], labels[slack_bus]]))
        remap = np.full(labels.max() + 1 if nb else 0, -1, dtype=np.int64)
        remap[first_units] = np.arange(len(first_units))
        self.bus_island = remap[labels]
        if (self.bus_island < 0).any():  # the conversion energises supplied islands only
            raise RuntimeError("internal error: energised island without droop unit or slack")
        self.n_island = ni = len(first_units)
        self.branch_island = self.bus_island[br.f_bus]
        self._grid_elements(bus, slack_bus)
        # angle reference of each island: the bus of its first droop unit at 0 degrees, in
        # a grid-connected island its first slack bus at that slack's va_degree
        ref = np.full(ni, -1, dtype=np.int64)
        isl, first = np.unique(self.bus_island[d_bus], return_index=True)
        ref[isl] = d_bus[first]
        isl, first = np.unique(self.slack_island, return_index=True)
        ref[isl] = slack_bus[first]
        self.ref_bus = ref
        self.ref_va = np.zeros(ni)  # [rad]
        self.ref_va[isl] = self.slack_va[first]
        #: slack buses other than their island's reference (their angle is fixed too)
        self.slack_extra = np.ones(len(slack_bus), dtype=bool)
        self.slack_extra[first] = False

        # -- droop units; one with a virtual impedance (pp_islanded.virtual_impedance)
        # injects at its internal bus, whose |V| is its laws' |E|; d_term_bus: its own bus
        self.virtual = virtual
        self.d_term_bus = d_bus
        if virtual is not None:
            d_bus = d_bus.copy()
            d_bus[virtual.unit] = virtual.bus
        self.droop_index = droop.index.values
        self.droop_bus_pp = droop.bus.values.astype(np.int64)  # pandapower bus of each unit
        self.d_bus = d_bus
        self.d_island = self.bus_island[d_bus]
        self.mp = droop.mp_hz_per_mw.values * self.base_mva  # Hz per pu
        self.nq = droop.nq_pu_per_mvar.values * self.base_mva  # pu V per pu Q
        # isochronous units (mp = 0) hold f at f_ref, voltage-holding units (nq = 0) hold
        # |V| at vm_ref; 1/mp, 1/nq are 0 for them (never divide by mp or nq elsewhere)
        # an mp = 0 unit in a grid-connected island cannot hold f (the grid does): it runs
        # on base load, P = p_ref (within its limits), like a governor switched to base-load
        # control when the breaker to the grid closes
        self.base_load = (self.mp == 0) & self.grid[self.d_island]
        self.iso = (self.mp == 0) & ~self.base_load
        self.vfix = self.nq == 0
        with np.errstate(divide="ignore"):
            zero = self.mp == 0  # isochronous or base-load
            self.inv_mp = np.where(zero, 0.0, 1.0 / np.where(zero, 1.0, self.mp))
            self.inv_nq = np.where(self.vfix, 0.0, 1.0 / np.where(self.vfix, 1.0, self.nq))
        self.p_ref = droop.p_ref_mw.values / self.base_mva
        self.q_ref = droop.q_ref_mvar.values / self.base_mva
        self.f_ref = droop.f_ref_hz.values.astype(float)
        self.vm_ref = droop.vm_ref_pu.values.astype(float)
        self.limits = DroopLimits.from_table(droop, self.base_mva)
        nd = len(d_bus)
        # at most one isochronous unit per island (validate.py checks nq = 0 per bus)
        iso_pos = np.flatnonzero(self.iso)
        _, first_iso = np.unique(self.d_island[iso_pos], return_index=True)
        second = np.setdiff1d(np.arange(len(iso_pos)), first_iso)
        if len(second):
            u = int(iso_pos[second[0]])
            other = int(
                iso_pos[
                    first_iso[np.searchsorted(np.unique(self.d_island[iso_pos]), self.d_island[u])]
                ]
            )
            raise input_error(
                "droop",
                self.droop_index[u],
                "mp_hz_per_mw",
                f"a second isochronous unit (mp_hz_per_mw = 0) in the island of "
                f"row {self.droop_index[other]!r}: at most one unit per island "
                "can hold the frequency",
            )
        #: per island: the position of its isochronous unit, -1 if none
        self.island_iso = np.full(self.n_island, -1, dtype=np.int64)
        self.island_iso[self.d_island[iso_pos]] = iso_pos
        self.C_droop = csr_matrix((np.ones(nd), (d_bus, np.arange(nd))), shape=(nb, nd))
        # a voltage-holding unit cannot share its bus with another voltage controller
        held = np.zeros(nb, dtype=bool)
        held[self.slack_bus] = True
        held[self.pv_bus] = True
        clash = np.flatnonzero(self.vfix & held[d_bus]) if self.vfix.any() else []
        if len(clash):
            u = int(clash[0])
            raise input_error(
                "droop",
                self.droop_index[u],
                "nq_pu_per_mvar",
                "a unit with nq_pu_per_mvar = 0 holds the voltage of a bus that "
                "an ext_grid or gen already holds (directly or through closed "
                "switches): give it nq_pu_per_mvar > 0",
            )

        # -- bus shunts: pandapower's GS/BS minus the elements with a frequency law
        base_kv = bus[:, BASE_KV]
        q_sh, b_sh = _pu_shunt_mvar(net, lookup, base_kv)
        b_el = -q_sh  # MVAr absorbed at 1 pu -> susceptance (capacitive > 0)
        self.bs_cap = np.bincount(b_sh, weights=np.where(b_el > 0, b_el, 0.0), minlength=nb).astype(
            float
        )
        self.bs_ind = np.bincount(b_sh, weights=np.where(b_el < 0, b_el, 0.0), minlength=nb).astype(
            float
        )
        star = self._trafo3w_star_magnetising(net, lookup, base_kv)
        self.bs_ind += star
        self.gs = bus[:, GS].copy()
        self.bs_fixed = bus[:, BS] - self.bs_cap - self.bs_ind
        for a in ("gs", "bs_cap", "bs_ind", "bs_fixed"):
            setattr(self, a, getattr(self, a) / self.base_mva)

        # -- loads (injections, generator sign)
        self.s_const = -(bus[:, PD] + 1j * bus[:, QD]) / self.base_mva
        self.s_i = np.zeros(nb, dtype=complex)
        self.s_z = np.zeros(nb, dtype=complex)
        dep_rows = self._load_dependencies(net, lookup)
        self.rl_load = self.rl_bus = np.zeros(0, dtype=np.int64)
        self.rl_z = self.rl_c0 = self.rl_ci = np.zeros(0, dtype=complex)
        if net["_options"]["voltage_depend_loads"] and len(net.load):
            self._voltage_dependent_loads(net, lookup, dep_rows, load_z_model)

        self._ybus_structure()
        # secondary frequency control: off until run.py configures it
        self.configure_secondary(np.full(self.n_island, np.nan), np.full(nd, np.nan))

    def _grid_elements(self, bus: np.ndarray, slack_bus: np.ndarray) -> None:
        """Slack buses (ext_grid, gen with slack=True) and voltage-controlled (PV) gen buses
        from pandapower's ppci (its bus types, gen table and set-points).

        Per bus, as pandapower's Newton solver: the voltage set-point of a bus with gens is
        the gen table's VG (ext_grid or gen ``vm_pu``), the slack angle the bus's VA
        (``va_degree``); a PV bus injects the sum of its gens' P (``p_mw * scaling``) and,
        with ``enforce_q_lims``, keeps its gens' summed Q within [sum QMIN, sum QMAX]
        (``min_q_mvar``, ``max_q_mvar``; NaN is pandapower's +-1e9 MVAr).
        """
        self.grid = np.zeros(self.n_island, dtype=bool)
        gen = self.ppci["gen"]
        if not len(gen) and not len(slack_bus):  # an islanded net: no ext_grid, no gen
            empty_i, empty_f = np.zeros(0, dtype=np.int64), np.zeros(0)
            self.gen_on = self.gen_bus = self.slack_bus = self.slack_island = empty_i
            self.pv_bus = self.pv_island = empty_i
            self.slack_vm = self.slack_va = empty_f
            self.pv_p = self.pv_qmin = self.pv_qmax = self.pv_vm = empty_f
            return
        base = self.base_mva
        nb = self.n_bus
        on = np.flatnonzero(gen[:, GEN_STATUS] > 0) if len(gen) else np.zeros(0, np.int64)
        g_bus = gen[on, GEN_BUS].real.astype(np.int64)
        vset = bus[:, VM].real.copy()
        vset[g_bus] = gen[on, VG].real  # pandapower's start voltage rule
        self.gen_on = on  # ppci gen rows in service
        self.gen_bus = g_bus
        self.slack_bus = slack_bus
        self.slack_island = self.bus_island[slack_bus]
        self.slack_vm = vset[slack_bus]
        self.slack_va = np.deg2rad(bus[slack_bus, VA].real)
        self.grid[self.slack_island] = True
        pv = np.intersect1d(np.flatnonzero(bus[:, BUS_TYPE] == PV), g_bus)
        self.pv_bus = pv
        self.pv_island = self.bus_island[pv]

        def per_bus(column):
            return np.bincount(g_bus, weights=gen[on, column].real, minlength=nb)[pv] / base

        self.pv_p = per_bus(PG)
        self.pv_qmin = per_bus(QMIN)
        self.pv_qmax = per_bus(QMAX)
        self.pv_vm = vset[pv]

    def ppci_to_pp_bus(self) -> np.ndarray:
        """The (first) pandapower bus index of each ppci bus (buses fused by closed
        bus-bus switches share one ppci bus)."""
        pp = self.net.bus.index.values
        lk = self.bus_lookup[pp]
        live = lk < self.n_bus
        out = np.full(self.n_bus, -1, dtype=np.int64)
        out[lk[live][::-1]] = pp[live][::-1]
        return out

    # ------------------------------------------------------------------ construction
    @staticmethod
    def _branches(net, ppc, ppci, trafo_model: str) -> Branches:
        branch = ppci["branch"]
        n_ppc = ppc["branch"].shape[0]
        is_trafo_ppc = np.zeros(n_ppc, dtype=bool)
        r_ratio_ppc = np.full(n_ppc, 0.5)
        x_ratio_ppc = np.full(n_ppc, 0.5)
        ranges = net["_pd2ppc_lookups"]["branch"]
        for element in ("trafo", "trafo3w"):
            if element not in ranges:
                continue
            f, t = ranges[element]
            is_trafo_ppc[f:t] = True
            if element == "trafo":
                tab = net.trafo
                rr = tab.get("leakage_resistance_ratio_hv")
                xr = tab.get("leakage_reactance_ratio_hv")
            else:
                from pandapower.build_branch import _trafo_df_from_trafo3w

                tab = _trafo_df_from_trafo3w(net)
                rr = tab.get("leakage_resistance_ratio_hv")
                xr = tab.get("leakage_reactance_ratio_hv")
            if rr is not None:
                r_ratio_ppc[f:t] = np.asarray(rr, dtype=float)
            if xr is not None:
                x_ratio_ppc[f:t] = np.asarray(xr, dtype=float)
        br_is = ppci["internal"]["branch_is"]
        is_trafo = is_trafo_ppc[br_is]
        g = branch[:, BR_G].real
        b = branch[:, BR_B].real
        t_model = is_trafo & (trafo_model == "t") & ((g != 0) | (b != 0))
        tap = branch[:, TAP].real.copy()
        tap[tap == 0] = 1.0
        tap = tap * np.exp(1j * np.pi / 180 * branch[:, SHIFT].real)
        r = branch[:, BR_R].real
        x = branch[:, BR_X].real
        return Branches(
            f_bus=branch[:, F_BUS].real.astype(np.int64),
            t_bus=branch[:, T_BUS].real.astype(np.int64),
            tap=tap,
            r=r,
            x=x,
            r_t=r + branch[:, BR_R_ASYM].real,
            x_t=x + branch[:, BR_X_ASYM].real,
            g_f=g,
            b_f=b,
            g_t=g + branch[:, BR_G_ASYM].real,
            b_t=b + branch[:, BR_B_ASYM].real,
            is_trafo=is_trafo,
            t_model=t_model,
            r_ratio=r_ratio_ppc[br_is],
            x_ratio=x_ratio_ppc[br_is],
        )

    @staticmethod
    def _trafo3w_star_magnetising(net, lookup, base_kv) -> np.ndarray:
        """Magnetising susceptance [MVAr at 1 pu] placed at trafo3w star buses."""
        out = np.zeros(len(base_kv))
        t3 = net.trafo3w
        if len(t3) == 0 or net["_options"]["trafo3w_losses"].lower() != "star":
            return out
        q = (t3.sn_hv_mva.values * t3.i0_percent.values / 100.0) ** 2 - (
            t3.pfe_kw.values * 1e-3
        ) ** 2
        q = np.sqrt(np.clip(q, 0, None))
        v_ratio = (base_kv[lookup[t3.hv_bus.values]] / t3.vn_hv_kv.values) ** 2
        aux = lookup[net["_pd2ppc_lookups"]["aux"]["trafo3w"]]
        ok = (aux < len(out)) & t3.in_service.values
        np.add.at(out, aux[ok], -(q * v_ratio)[ok])
        return out

    def _load_dependencies(self, net, lookup) -> np.ndarray:
        """Per-load exponent / frequency loads of ``net.load_dependency`` (arrays over the
        dependent loads; see :meth:`dependent_loads`). Their p0 = p_mw * scaling is taken
        out of s_const (pandapower's PD/QD hold it). Returns the positions in ``net.load``
        of the dependent loads (in service or not), which the ZIP model must skip."""
        nb = self.n_bus
        self.dep_bus = np.zeros(0, dtype=np.int64)
        self.dep_load = np.zeros(0, dtype=np.int64)
        self.dep_p0 = self.dep_q0 = self.dep_ep = self.dep_eq = np.zeros(0)
        self.dep_kpf = self.dep_kqf = np.zeros(0)
        table = net.get("load_dependency")
        if not isinstance(table, pd.DataFrame) or not len(table) or not len(net.load):
            return np.zeros(0, dtype=np.int64)
        dep = table[table.in_service.values.astype(bool)]
        pos = net.load.index.get_indexer(dep["load"].values.astype(np.int64))
        load = net.load
        active = net["_is_elements"]["load"].astype(bool)[pos]
        bus = lookup[load.bus.values.astype(np.int64)[pos]]
        active &= bus < nb
        self.dep_load = pos[active]
        self.dep_bus = bus[active]
        scale = load.scaling.values[pos][active].astype(float)
        self.dep_p0 = load.p_mw.values[pos][active].astype(float) * scale / self.base_mva
        self.dep_q0 = load.q_mvar.values[pos][active].astype(float) * scale / self.base_mva
        self.dep_ep = dep.vm_exponent_p.values[active].astype(float)
        self.dep_eq = dep.vm_exponent_q.values[active].astype(float)
        self.dep_kpf = dep.kpf.values[active].astype(float)
        self.dep_kqf = dep.kqf.values[active].astype(float)
        self.s_const += np.bincount(
            self.dep_bus, weights=self.dep_p0, minlength=nb
        ) + 1j * np.bincount(self.dep_bus, weights=self.dep_q0, minlength=nb)
        return pos

    def dependent_loads(self, vm: np.ndarray, f_island=None, derivative: bool = False):
        """Draw [pu, consumption sign] of each dependent load at bus voltages ``vm`` [pu]
        and island frequencies ``f_island`` [Hz] (None: f_nom):

            P_l = p0_l vm_b^ep_l (1 + kpf_l (f_k - f_nom)/f_nom),  likewise Q_l with eq, kqf

        With ``derivative`` also d(P + jQ)/d|V_b| and d(P + jQ)/df_k per load.
        """
        v = vm[self.dep_bus]
        if f_island is None:
            df = np.zeros(len(v))
        else:
            df = (
                np.asarray(f_island, dtype=float)[self.bus_island[self.dep_bus]] - self.f_nom
            ) / self.f_nom
        vp = v**self.dep_ep
        vq = v**self.dep_eq
        fp = 1.0 + self.dep_kpf * df
        fq = 1.0 + self.dep_kqf * df
        s = self.dep_p0 * vp * fp + 1j * self.dep_q0 * vq * fq
        if not derivative:
            return s
        with np.errstate(divide="ignore", invalid="ignore"):
            dvp = np.where(self.dep_ep == 0, 0.0, self.dep_ep * vp / v)
            dvq = np.where(self.dep_eq == 0, 0.0, self.dep_eq * vq / v)
        ds_dvm = self.dep_p0 * dvp * fp + 1j * self.dep_q0 * dvq * fq
        ds_df = (
            self.dep_p0 * vp * self.dep_kpf + 1j * self.dep_q0 * vq * self.dep_kqf
        ) / self.f_nom
        return s, ds_dvm, ds_df

    def _per_bus(self, values: np.ndarray, bus: np.ndarray | None = None) -> np.ndarray:
        """Sum per ppci bus of per-load complex ``values`` at ``bus`` (default: the
        dependent loads' buses)."""
        nb = self.n_bus
        bus = self.dep_bus if bus is None else bus
        return np.bincount(bus, weights=values.real, minlength=nb) + 1j * np.bincount(
            bus, weights=values.imag, minlength=nb
        )

    def series_rl_loads(self, vm: np.ndarray, f_island=None, derivative: bool = False):
        """Draw [pu, consumption sign] of the loads' constant-impedance shares modelled as
        a series R-L (``load_z_model="series_rl"``) at bus voltages ``vm`` [pu] and island
        frequencies ``f_island`` [Hz] (None: f_nom), one value per such load:

            Z_l(f) = R_l + j X_l * frequency_factor(X_l, f/f_nom),   S_l = |V_b|^2 / conj(Z_l(f))

        (R_l + j X_l = 1 / conj(S_z,l), S_z,l = p_mw cz_p + j q_mvar cz_q [pu, at 1 pu and
        f_nom]: an inductive share's reactance grows with f, a capacitive one's magnitude
        falls). With ``derivative`` also dS/d|V_b| = 2 |V_b| / conj(Z) and
        dS/df_k = -|V_b|^2 conj(j X dk/df) / conj(Z)^2.
        """
        v = vm[self.rl_bus]
        if f_island is None:
            k = np.ones(len(v))
        else:
            k = np.asarray(f_island, dtype=float)[self.bus_island[self.rl_bus]] / self.f_nom
        x = self.rl_z.imag
        y = 1.0 / np.conj(self.rl_z.real + 1j * x * frequency_factor(x, k))
        s = v * v * y
        if not derivative:
            return s
        dz = 1j * x * frequency_factor_derivative(x, k, self.f_nom)
        return s, 2.0 * v * y, -v * v * np.conj(dz) * y * y

    def load_draw(self, vm: np.ndarray, f_island=None) -> np.ndarray:
        """Draw [pu, consumption sign] of each load with a series R-L impedance share
        (positions ``rl_load`` in ``net.load``): constant power + current + R-L parts."""
        v = vm[self.rl_bus]
        return self.rl_c0 + self.rl_ci * v + self.series_rl_loads(vm, f_island)

    def dependent_injection(self, vm: np.ndarray, f_island=None):
        """Injection of the dependent loads and of the series R-L load shares per bus
        [pu, generator sign] and its derivatives: (S, dS/d|V_b| per bus (the Jacobian's
        diagonal), dS/df per bus (in the column of the bus's island))."""
        z = np.zeros(self.n_bus, dtype=complex)
        s_bus, dv_bus, df_bus = z, z.copy(), z.copy()
        if len(self.dep_bus):
            s, dv, dfk = self.dependent_loads(vm, f_island, derivative=True)
            s_bus, dv_bus, df_bus = -self._per_bus(s), -self._per_bus(dv), -self._per_bus(dfk)
        if len(self.rl_bus):
            s, dv, dfk = self.series_rl_loads(vm, f_island, derivative=True)
            s_bus = s_bus - self._per_bus(s, self.rl_bus)
            dv_bus = dv_bus - self._per_bus(dv, self.rl_bus)
            df_bus = df_bus - self._per_bus(dfk, self.rl_bus)
        return s_bus, dv_bus, df_bus

    def _voltage_dependent_loads(
        self, net, lookup, skip: np.ndarray, load_z_model: str = "admittance"
    ):
        load = net.load
        active = net["_is_elements"]["load"].astype(bool).copy()
        active[skip] = False  # dependent loads follow net.load_dependency instead
        bus = lookup[load.bus.values.astype(np.int64)]
        active &= bus < self.n_bus
        p0 = (load.p_mw.values * load.scaling.values)[active] / self.base_mva
        q0 = (load.q_mvar.values * load.scaling.values)[active] / self.base_mva
        ci_p = load.const_i_p_percent.values[active] / 100.0
        cz_p = load.const_z_p_percent.values[active] / 100.0
        ci_q = load.const_i_q_percent.values[active] / 100.0
        cz_q = load.const_z_q_percent.values[active] / 100.0
        b = bus[active]
        nb = self.n_bus

        def per_bus(values):
            return np.bincount(b, weights=values, minlength=nb)

        # pandapower's PD/QD hold the full p0, q0: move the I and Z shares out of s_const
        self.s_const += per_bus(p0 * (ci_p + cz_p)) + 1j * per_bus(q0 * (ci_q + cz_q))
        self.s_i -= per_bus(p0 * ci_p) + 1j * per_bus(q0 * ci_q)
        s_z = p0 * cz_p + 1j * q0 * cz_q  # consumption at 1 pu and f_nom
        if load_z_model == "series_rl":
            # the Z share as a physical series R-L (series_rl_loads), per load
            rl = s_z != 0
            self.rl_load = np.flatnonzero(active)[rl]
            self.rl_bus = b[rl]
            self.rl_z = 1.0 / np.conj(s_z[rl])
            self.rl_c0 = (p0 * (1 - ci_p - cz_p) + 1j * q0 * (1 - ci_q - cz_q))[rl]
            self.rl_ci = (p0 * ci_p + 1j * q0 * ci_q)[rl]
            s_z = np.where(rl, 0.0, s_z)
        self.s_z -= per_bus(s_z.real) + 1j * per_bus(s_z.imag)

    def _ybus_structure(self):
        nb = self.n_bus
        br = self.branches
        diag = np.arange(nb)
        rows = np.concatenate([br.f_bus, br.f_bus, br.t_bus, br.t_bus, diag])
        cols = np.concatenate([br.f_bus, br.t_bus, br.f_bus, br.t_bus, diag])
        keys, self._inverse = np.unique(rows * nb + cols, return_inverse=True)
        self._indices = (keys % nb).astype(np.int32)
        self._indptr = np.searchsorted(keys // nb, np.arange(nb + 1)).astype(np.int32)
        self._nnz = len(keys)

    # ------------------------------------------------------------------ frequency laws
    def ratios(self, f_island: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """f/f_nom of each branch and each bus for island frequencies ``f_island`` [Hz]."""
        k = np.asarray(f_island, dtype=float) / self.f_nom
        return k[self.branch_island], k[self.bus_island]

    def branch_admittances(self, f_island, derivative: bool = False):
        """Branch admittance vectors (Yff, Yft, Ytf, Ytt) at the island frequencies [pu].

        With ``derivative=True`` also returns their derivatives d/df [pu/Hz] as a second
        tuple. Series element y = 1/(r + j x k): dy/df = -j x dk/df y^2.
        """
        br = self.branches
        k, _ = self.ratios(f_island)
        fn = self.f_nom
        tr = br.is_trafo
        # series reactance factor (trafo leakage always inductive) and shunt factor
        kx_f = np.where(tr, k, frequency_factor(br.x, k))
        kx_t = np.where(tr, k, frequency_factor(br.x_t, k))
        kb_f = np.where(tr, 1.0 / k, frequency_factor(br.b_f, k))
        kb_t = np.where(tr, 1.0 / k, frequency_factor(br.b_t, k))
        y_sf = 1.0 / (br.r + 1j * br.x * kx_f)
        y_st = 1.0 / (br.r_t + 1j * br.x_t * kx_t)
        sh_f = (br.g_f + 1j * br.b_f * kb_f) / 2
        sh_t = (br.g_t + 1j * br.b_t * kb_t) / 2
        if derivative:
            dkx_f = np.where(tr, 1.0 / fn, frequency_factor_derivative(br.x, k, fn))
            dkx_t = np.where(tr, 1.0 / fn, frequency_factor_derivative(br.x_t, k, fn))
            dkb_f = np.where(tr, -1.0 / (k * k * fn), frequency_factor_derivative(br.b_f, k, fn))
            dkb_t = np.where(tr, -1.0 / (k * k * fn), frequency_factor_derivative(br.b_t, k, fn))
            dy_sf = -1j * br.x * dkx_f * y_sf * y_sf
            dy_st = -1j * br.x_t * dkx_t * y_st * y_st
            dsh_f = 1j * br.b_f * dkb_f / 2
            dsh_t = 1j * br.b_t * dkb_t / 2
        tm = br.t_model
        if tm.any():
            # T circuit at f: z_a, z_b leakage halves, y_m magnetising; exact pi by Kron
            kt = k[tm]
            za = br.r[tm] * br.r_ratio[tm] + 1j * br.x[tm] * br.x_ratio[tm] * kt
            zb = br.r[tm] * (1 - br.r_ratio[tm]) + 1j * br.x[tm] * (1 - br.x_ratio[tm]) * kt
            ym = br.g_f[tm] + 1j * br.b_f[tm] / kt
            ya, yb = 1.0 / za, 1.0 / zb
            s = ya + yb + ym
            ys = ya * yb / s
            sa = ya * ym / s
            sb = yb * ym / s
            y_sf[tm] = ys
            y_st[tm] = ys
            sh_f[tm] = sa
            sh_t[tm] = sb
            if derivative:
                dya = -ya * ya * 1j * br.x[tm] * br.x_ratio[tm] / fn
                dyb = -yb * yb * 1j * br.x[tm] * (1 - br.x_ratio[tm]) / fn
                dym = -1j * br.b_f[tm] / (kt * kt * fn)
                ds = dya + dyb + dym
                dys = (dya * yb + ya * dyb - ys * ds) / s
                dy_sf[tm] = dys
                dy_st[tm] = dys
                dsh_f[tm] = (dya * ym + ya * dym - sa * ds) / s
                dsh_t[tm] = (dyb * ym + yb * dym - sb * ds) / s
        tap = br.tap
        tap2 = (tap * np.conj(tap)).real
        Y = ((y_sf + sh_f) / tap2, -y_sf / np.conj(tap), -y_st / tap, y_st + sh_t)
        if not derivative:
            return Y
        dY = ((dy_sf + dsh_f) / tap2, -dy_sf / np.conj(tap), -dy_st / tap, dy_st + dsh_t)
        return Y, dY

    def bus_shunts(self, f_island, derivative: bool = False):
        """Bus shunt admittance [pu] at the island frequencies (and d/df [pu/Hz])."""
        _, k = self.ratios(f_island)
        y = self.gs + 1j * (self.bs_fixed + self.bs_cap * k + self.bs_ind / k)
        if not derivative:
            return y
        return y, 1j * (self.bs_cap - self.bs_ind / (k * k)) / self.f_nom

    def _assemble(self, y_branch, y_shunt) -> csr_matrix:
        values = np.concatenate([*y_branch, y_shunt])
        data = np.bincount(
            self._inverse, weights=values.real, minlength=self._nnz
        ) + 1j * np.bincount(self._inverse, weights=values.imag, minlength=self._nnz)
        return csr_matrix((data, self._indices, self._indptr), shape=(self.n_bus, self.n_bus))

    def ybus(self, f_island) -> csr_matrix:
        """Y_bus at the island frequencies ``f_island`` [Hz] (csr, pu)."""
        return self._assemble(self.branch_admittances(f_island), self.bus_shunts(f_island))

    def ybus_and_derivative(self, f_island) -> tuple[csr_matrix, csr_matrix]:
        """Y_bus(f) and dY_bus/df [pu/Hz]; the derivative of island k's block is taken with
        respect to f_k (islands are decoupled, so one matrix holds all of them)."""
        y_br, dy_br = self.branch_admittances(f_island, derivative=True)
        y_sh, dy_sh = self.bus_shunts(f_island, derivative=True)
        return self._assemble(y_br, y_sh), self._assemble(dy_br, dy_sh)

    def branch_flows(self, V: np.ndarray, f_island) -> tuple[np.ndarray, np.ndarray]:
        """Complex power [pu] entering each branch at its from and to end."""
        yff, yft, ytf, ytt = self.branch_admittances(f_island)
        br = self.branches
        vf, vt = V[br.f_bus], V[br.t_bus]
        return vf * np.conj(yff * vf + yft * vt), vt * np.conj(ytf * vf + ytt * vt)

    # ------------------------------------------------------------------ injections
    def bus_residual(
        self, V: np.ndarray, f_island, p_d: np.ndarray, q_d: np.ndarray, Ybus=None, s_other=None
    ) -> np.ndarray:
        """Bus mismatch [pu] at voltages ``V`` and island frequencies ``f_island`` [Hz]
        with the droop units injecting ``p_d + j q_d`` [pu]:

            F = V conj(Y_bus(f) V) - (S_load(|V|, f) + C_droop (p_d + j q_d) + s_other)

        ``s_other`` [pu per bus]: further injections (ext_grids, gens; None: none). Where
        the droop units, loads and gens balance a bus F is 0; elsewhere F is what another
        injection (e.g. a slack) would have to supply. ``Ybus``: Y_bus(f) when known."""
        if Ybus is None:
            Ybus = self.ybus(f_island)
        s_spec = self.load_injection(np.abs(V), f_island) + self.C_droop @ (p_d + 1j * q_d)
        if s_other is not None:
            s_spec = s_spec + s_other
        return V * np.conj(Ybus @ V) - s_spec

    def load_injection(self, vm: np.ndarray, f_island=None) -> np.ndarray:
        """Injection of loads and other PQ elements per bus [pu, generator sign] at bus
        voltages ``vm`` [pu] and island frequencies ``f_island`` [Hz] (None: f_nom):
        s_const + s_i |V| + s_z |V|^2 minus the dependent loads' draw
        (:meth:`dependent_loads`) and the series R-L load shares' (:meth:`series_rl_loads`)."""
        s = self.s_const + self.s_i * vm + self.s_z * vm * vm
        if len(self.dep_bus):
            s = s - self._per_bus(self.dependent_loads(vm, f_island))
        if len(self.rl_bus):
            s = s - self._per_bus(self.series_rl_loads(vm, f_island), self.rl_bus)
        return s

    def droop_pq(
        self, vm: np.ndarray, f_island: np.ndarray, p_fix=None, q_fix=None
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
        f_d = np.asarray(f_island, dtype=float)[self.d_island]
        v_d = vm[self.d_bus]
        p = self.p_ref + (self.f_ref - f_d) * self.inv_mp
        q = self.q_ref + (self.vm_ref - v_d) * self.inv_nq
        if self.iso.any():
            edge = np.where(
                f_d < self.f_ref, np.inf, np.where(f_d > self.f_ref, -np.inf, self.p_ref)
            )
            fix = np.full(len(p), np.nan) if p_fix is None else np.asarray(p_fix, float)
            p = np.where(self.iso, np.where(np.isfinite(fix), fix, edge), p)
        if self.vfix.any():
            edge = np.where(
                v_d < self.vm_ref, np.inf, np.where(v_d > self.vm_ref, -np.inf, self.q_ref)
            )
            fix = np.full(len(q), np.nan) if q_fix is None else np.asarray(q_fix, float)
            q = np.where(self.vfix, np.where(np.isfinite(fix), fix, edge), q)
        return p, q

    # ------------------------------------------------------------------ limits
    def q_bounds(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Reactive power bounds [pu] of each unit at active power ``p`` [pu] (P priority).

            q_hi = min(q_max, sqrt(sn^2 - P^2)),   q_lo = max(q_min, -sqrt(sn^2 - P^2))

        Returns (q_lo, q_hi, d q_lo/dP, d q_hi/dP); the derivatives are nonzero where the
        rating's circle is the binding bound.
        """
        lim = self.limits
        cap = np.sqrt(np.maximum(lim.sn * lim.sn - p * p, 0.0))
        on_hi = cap < lim.q_max
        on_lo = -cap > lim.q_min
        with np.errstate(divide="ignore", invalid="ignore"):
            dcap = np.where(np.isfinite(cap) & (cap > 0), -p / cap, 0.0)
        return (
            np.where(on_lo, -cap, lim.q_min),
            np.where(on_hi, cap, lim.q_max),
            np.where(on_lo, -dcap, 0.0),
            np.where(on_hi, dcap, 0.0),
        )

    def _apply_states(self, p_law, q_law, p_state, q_state):
        """Injections for a given active set: P, Q at the limit the state names, else on
        the law; also d Q/d P of the units whose Q is held at the rating's circle."""
        lim = self.limits
        p = np.where(p_state > 0, lim.p_hi, np.where(p_state < 0, lim.p_lo, p_law))
        # an isochronous / voltage-holding unit without its unknown P / Q has an infinite
        # law (droop_pq): inject p_ref / q_ref rather than an infinite power
        p = np.where(np.isfinite(p), p, self.p_ref)
        q_lo, q_hi, dlo, dhi = self.q_bounds(p)
        q = np.where(q_state > 0, q_hi, np.where(q_state < 0, q_lo, q_law))
        q = np.where(np.isfinite(q), q, self.q_ref)
        dq_dp = np.where(q_state > 0, dhi, np.where(q_state < 0, dlo, 0.0))
        return p, q, dq_dp

    def limit_droop(
        self, p_law: np.ndarray, q_law: np.ndarray, p_state=None, q_state=None, tol: float = 0.0
    ) -> DroopState:
        """The limit rule of the droop units, given their law values ``p_law``, ``q_law``
        [pu] (:meth:`droop_pq`); the one place both algorithms take it from.

        P first: a unit whose law asks for more than p_hi (less than p_lo) holds that limit,
        else it follows its law. Then Q within the bounds at that P (:meth:`q_bounds`, the
        apparent power rating with P priority), likewise. With ``tol = 0`` and no states
        this is P = clip(P_law, p_lo, p_hi), Q = clip(Q_law, q_lo(P), q_hi(P)).

        ``p_state``, ``q_state`` (the current active set, see :class:`DroopState`) add
        hysteresis: a unit at a limit stays there while its law asks for at least the limit
        minus ``tol`` [pu]; a unit on its law moves to a limit only when its law exceeds it
        by more than ``tol``. A state this returns for the same law values is its own fixed
        point, so an active-set iteration ends when it stops changing the state.
        """
        nd = len(p_law)
        zero = np.zeros(nd, dtype=np.int8)
        lim = self.limits
        ps = _next_state(p_law, lim.p_lo, lim.p_hi, zero if p_state is None else p_state, tol)
        # an isochronous / voltage-holding unit back from a limit (infinite law, see
        # droop_pq) keeps that limit's value until its P / Q becomes the unknown again
        old_p = zero if p_state is None else p_state
        p_law = np.where(
            np.isinf(p_law) & (ps == 0),
            np.where(old_p > 0, lim.p_hi, np.where(old_p < 0, lim.p_lo, p_law)),
            p_law,
        )
        p = np.where(ps > 0, lim.p_hi, np.where(ps < 0, lim.p_lo, p_law))
        q_lo, q_hi, _, _ = self.q_bounds(np.where(np.isfinite(p), p, self.p_ref))
        qs = _next_state(q_law, q_lo, q_hi, zero if q_state is None else q_state, tol)
        old_q = zero if q_state is None else q_state
        q_law = np.where(
            np.isinf(q_law) & (qs == 0),
            np.where(old_q > 0, q_hi, np.where(old_q < 0, q_lo, q_law)),
            q_law,
        )
        p, q, _ = self._apply_states(p_law, q_law, ps, qs)
        return DroopState(p=p, q=q, p_state=ps, q_state=qs)

    def droop_injection(
        self,
        vm: np.ndarray,
        f_island: np.ndarray,
        p_state=None,
        q_state=None,
        p_fix=None,
        q_fix=None,
    ):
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
        p, q, dq_dp = self._apply_states(p_law, q_law, p_state, q_state)
        dp_df = np.where(p_state == 0, -self.inv_mp, 0.0)
        dq_dvm = np.where(q_state == 0, -self.inv_nq, 0.0)
        return p, q, dp_df, dq_dvm, dq_dp * dp_df, dq_dp

    def _p_clipped_sum(self, f: np.ndarray, island: np.ndarray, droop: np.ndarray) -> np.ndarray:
        """sum over the units of island[i] with ``droop`` True (mp > 0) of
        clip(P_law(f[i]), p_lo, p_hi) [pu]."""
        law = self.p_ref + (self.f_ref - f[:, None]) * self.inv_mp
        val = np.clip(law, self.limits.p_lo, self.limits.p_hi)
        take = (self.d_island == island[:, None]) & droop
        return np.where(take, val, 0.0).sum(axis=1)

    def _balance_drooping(
        self, demand: np.ndarray, droop: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`balance_frequency` over the drooping units ``droop`` (mp > 0) only."""
        ni = self.n_island
        lim = self.limits
        isl = self.d_island
        w = droop.astype(float)
        inv = self.inv_mp
        num = np.bincount(isl, weights=w * (self.p_ref + self.f_ref * inv), minlength=ni)
        with np.errstate(divide="ignore", invalid="ignore"):
            f_free = (num - demand) / np.bincount(isl, weights=w * inv, minlength=ni)
        sum_hi = np.bincount(isl, weights=np.where(droop, lim.p_hi, 0.0), minlength=ni)
        sum_lo = np.bincount(isl, weights=np.where(droop, lim.p_lo, 0.0), minlength=ni)
        shortfall = np.where(
            demand > sum_hi, demand - sum_hi, np.where(demand < sum_lo, demand - sum_lo, 0.0)
        )
        if not np.isfinite(lim.p_lo[droop]).any() and not np.isfinite(lim.p_hi[droop]).any():
            return f_free, shortfall
        with np.errstate(invalid="ignore"):
            f_hi = np.where(droop, self.f_ref - self.mp * (lim.p_hi - self.p_ref), np.inf)
            f_lo = np.where(droop, self.f_ref - self.mp * (lim.p_lo - self.p_ref), -np.inf)
        bp = np.concatenate([f_hi, f_lo])
        bp_isl = np.concatenate([isl, isl])
        keep = np.isfinite(bp)
        bp, bp_isl = bp[keep], bp_isl[keep]
        g_bp = self._p_clipped_sum(bp, bp_isl, droop)
        above = g_bp >= demand[bp_isl]
        below = g_bp <= demand[bp_isl]
        left = np.full(ni, -np.inf)
        right = np.full(ni, np.inf)
        np.maximum.at(left, bp_isl[above], bp[above])
        np.minimum.at(right, bp_isl[below], bp[below])
        fl, fr = np.isfinite(left), np.isfinite(right)
        islands = np.arange(ni)
        g_left = self._p_clipped_sum(np.where(fl, left, 0.0), islands, droop)
        g_right = self._p_clipped_sum(np.where(fr, right, 0.0), islands, droop)
        s_left = np.bincount(isl, weights=np.where(np.isinf(lim.p_hi), w * inv, 0.0), minlength=ni)
        s_right = np.bincount(isl, weights=np.where(np.isinf(lim.p_lo), w * inv, 0.0), minlength=ni)
        with np.errstate(divide="ignore", invalid="ignore"):
            denom = g_left - g_right
            inner = np.where(denom > 0, left + (g_left - demand) / denom * (right - left), left)
            f = np.where(
                fl & fr,
                inner,
                np.where(
                    fr,
                    right - (demand - g_right) / s_left,
                    np.where(fl, left + (g_left - demand) / s_right, f_free),
                ),
            )
        sat_hi = np.full(ni, np.inf)
        sat_lo = np.full(ni, -np.inf)
        np.minimum.at(sat_hi, isl, f_hi)
        np.maximum.at(sat_lo, isl, f_lo)
        f = np.where(shortfall > 0, sat_hi, np.where(shortfall < 0, sat_lo, f))
        return f, shortfall

    def balance_frequency(self, p_demand: np.ndarray, return_p_fix: bool = False):
        """Island frequencies [Hz] at which the limited units supply ``p_demand`` [pu].

        Solves sum_d clip(p_ref_d + (f_ref_d - f)/mp_d, p_lo_d, p_hi_d) = p_demand per
        island exactly: the left side is continuous, non-increasing and piecewise linear in
        f with breakpoints where a law meets a limit; the root lies on the segment between
        the last breakpoint above and the first below the demand. Without limits this is
        f = (sum (p_ref + f_ref/mp) - p_demand) / sum 1/mp. It is the sharing rule of the
        nested P loop too: every unit still on its law takes its share in inverse
        proportion to mp.

        An island with an isochronous unit u (mp = 0, the limit mp -> 0 of its law: a step
        from p_hi below f_ref_u to p_lo above): f = f_ref_u and P_u = p_demand - sum of the
        drooping units at f_ref_u when that lies within [p_lo_u, p_hi_u]; otherwise u holds
        the limit it exceeds and the drooping units balance the rest (f free).

        Returns:
            (f, shortfall [pu]) and, with ``return_p_fix``, p_fix [pu] per unit (the P of
            each isochronous unit that holds f, NaN elsewhere): shortfall = demand - sum
            p_hi > 0 where the demand exceeds the units' limits, demand - sum p_lo < 0 below
            them, else 0; there f is the frequency at which every unit has just reached
            that limit.
        """
        demand = np.asarray(p_demand, dtype=float)
        nd = len(self.d_bus)
        p_fix = np.full(nd, np.nan)
        droop = ~self.iso & ~self.base_load  # mp > 0 (base-load units: grid islands)
        if not self.iso.any():
            f, shortfall = self._grid_frequency(*self._balance_drooping(demand, droop))
            return (f, shortfall, p_fix) if return_p_fix else (f, shortfall)
        lim = self.limits
        has = self.island_iso >= 0
        u = np.where(has, self.island_iso, 0)
        islands = np.arange(self.n_island)
        f_ref = np.where(has, self.f_ref[u], np.nan)
        rest = demand - self._p_clipped_sum(np.where(has, f_ref, 0.0), islands, droop)
        lo, hi = lim.p_lo[u], lim.p_hi[u]
        holds = has & (rest >= lo) & (rest <= hi)
        fixed = np.where(has & (rest > hi), hi, np.where(has & (rest < lo), lo, 0.0))
        f, shortfall = self._balance_drooping(demand - np.where(holds, 0.0, fixed), droop)
        f = np.where(holds, f_ref, f)
        shortfall = np.where(holds, 0.0, shortfall)
        # an island whose only unit is a limited isochronous one: f undefined, report f_ref
        f = np.where(has & ~np.isfinite(f), f_ref, f)
        p_fix[u[holds]] = rest[holds]
        f, shortfall = self._grid_frequency(f, shortfall)
        return (f, shortfall, p_fix) if return_p_fix else (f, shortfall)

    # ------------------------------------------------------------------ secondary control
    def configure_secondary(self, f_target: np.ndarray, participation: np.ndarray) -> None:
        """Set up secondary frequency control (``runpp_droop(secondary="frequency")``).

        In an island k with a target f_t,k (``f_target`` [Hz] per island, NaN = off) the
        units' set-points are shifted by the island's secondary signal s_k [pu]:

            P_d = clip(p_ref_d + alpha_d s_k + (f_ref_d - f_k) / mp_d, p_lo_d, p_hi_d)

        and s_k is what holds f_k = f_t,k (steady state of an integral controller).
        alpha_d = w_d / sum_{island} w (so sum alpha_d = 1 and s_k is the island's total
        shift), w_d = ``participation`` (NaN: 1/mp_hz_per_mw [MW/Hz], the primary sharing;
        0: the unit takes no part). While the model carries a signal (:meth:`set_secondary`)
        :attr:`p_ref` is the shifted set-point p_ref_d + alpha_d s_k and every other method
        (laws, limits, balances) sees it; :attr:`p_ref0` keeps the table's value.

        An island with an isochronous unit already holds f = f_ref of that unit: there s_k
        stays 0 (secondary control is moot) and a target other than that f_ref is refused.

        Raises:
            DroopInputError: a target that contradicts an isochronous unit (column
                ``f_ref_hz``), or an island with a target in which no unit participates
                (column ``participation``).
        """
        ni = self.n_island
        if not hasattr(self, "p_ref0"):
            self.p_ref0 = self.p_ref.copy()
        self.p_ref = self.p_ref0.copy()
        target = np.asarray(f_target, dtype=float)
        self.f_target = target.copy()  #: target [Hz] per island, NaN = no secondary
        has_iso = self.island_iso >= 0
        on = np.isfinite(target)
        for k in np.flatnonzero(on & has_iso & ~self.grid):
            u = int(self.island_iso[k])
            if abs(self.f_ref[u] - target[k]) > 1e-9:
                raise input_error(
                    "droop",
                    self.droop_index[u],
                    "f_ref_hz",
                    f"secondary frequency control asks for {target[k]:g} Hz in "
                    f"island {k}, but this isochronous unit (mp_hz_per_mw = 0) "
                    f"holds it at {self.f_ref[u]:g} Hz; set the target to its "
                    "f_ref_hz or leave the island out (secondary_f_hz NaN)",
                )
        #: islands whose signal s_k is solved for (a target, no isochronous unit, not
        #: grid-connected: there the grid holds f = net.f_hz and secondary control is idle)
        self.sec_island = on & ~has_iso & ~self.grid
        w = np.asarray(participation, dtype=float)
        w = np.where(np.isfinite(w), w, self.inv_mp * self.base_mva)
        w = np.where(self.sec_island[self.d_island], w, 0.0)
        total = np.bincount(self.d_island, weights=w, minlength=ni)
        none = np.flatnonzero(self.sec_island & (total <= 0))
        if len(none):
            k = int(none[0])
            first = self.droop_index[np.flatnonzero(self.d_island == k)[0]]
            raise input_error(
                "droop",
                first,
                "participation",
                f"no unit of island {k} (the island of this row) takes part in "
                f"secondary frequency control (participation 0 everywhere): "
                f"give a unit a weight > 0 or leave the island out "
                f"(secondary_f_hz NaN for it)",
            )
        with np.errstate(divide="ignore", invalid="ignore"):
            #: normalised participation alpha_d (0 outside secondary islands)
            self.alpha = np.where(w > 0, w / total[self.d_island], 0.0)
        self.secondary_any = bool(self.sec_island.any())
        self.set_secondary(np.zeros(ni))

    def set_secondary(self, s_island: np.ndarray) -> None:
        """Set the islands' secondary signals s_k [pu] (0 outside :attr:`sec_island`):
        :attr:`p_ref` = p_ref0 + alpha_d s_k."""
        s = np.where(self.sec_island, np.asarray(s_island, dtype=float), 0.0)
        self.secondary_signal = s
        self.p_ref = self.p_ref0 + self.alpha * s[self.d_island] if len(s) else self.p_ref0

    def secondary_balance(self, p_demand: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signals s_k [pu] that balance ``p_demand`` [pu] at f_k = f_t,k, per island.

        Solves, per island with secondary control, exactly (piecewise linear, non-decreasing
        in s):

            sum_d clip(p_ref0_d + alpha_d s + (f_ref_d - f_t) / mp_d, p_lo_d, p_hi_d)
                = p_demand

        Where the participants' limits cannot cover the demand at f_t, the island cannot be
        restored: s is the edge at which the last participant reaches its limit (then every
        participant holds its limit for any f on the far side of f_t, and the frequency is
        set by the others' primary droop, :meth:`balance_frequency`).

        Returns:
            (s [pu] per island, 0 outside secondary islands; restorable, bool per island,
            False outside secondary islands).
        """
        ni = self.n_island
        s = np.zeros(ni)
        ok = np.zeros(ni, dtype=bool)
        lim = self.limits
        demand = np.asarray(p_demand, dtype=float)
        for k in np.flatnonzero(self.sec_island):
            unit = self.d_island == k
            part = unit & (self.alpha > 0)
            a = self.p_ref0 + (self.f_ref - self.f_target[k]) * self.inv_mp
            fixed = np.clip(a[unit & ~part], lim.p_lo[unit & ~part], lim.p_hi[unit & ~part]).sum()
            s[k], ok[k] = _solve_clipped_sum(
                a[part], self.alpha[part], lim.p_lo[part], lim.p_hi[part], demand[k] - fixed
            )
        return s, ok

    def secondary_holding(self, p_state: np.ndarray) -> np.ndarray:
        """Islands whose f is held at the target (bool per island): secondary islands with
        at least one participating unit on its P law (``p_state == 0``)."""
        on = (self.alpha > 0) & (p_state == 0)
        return self.sec_island & (
            np.bincount(self.d_island, weights=on, minlength=self.n_island) > 0
        )

    def secondary_unit_shift(self, p: np.ndarray, f_island: np.ndarray) -> np.ndarray:
        """Shift [pu] of each unit's output by secondary control at injections ``p`` [pu]
        and island frequencies ``f_island`` [Hz]:

            shift_d = P_d - clip(p_ref0_d + (f_ref_d - f_k) / mp_d, p_lo_d, p_hi_d)

        i.e. alpha_d s_k for a unit on its law, what its limit leaves for one that the shift
        drove to a limit, 0 for units without participation (and outside secondary
        islands)."""
        f_d = np.asarray(f_island, dtype=float)[self.d_island]
        primary = np.clip(
            self.p_ref0 + (self.f_ref - f_d) * self.inv_mp, self.limits.p_lo, self.limits.p_hi
        )
        return np.where(self.alpha > 0, p - primary, 0.0)

    def _grid_frequency(self, f: np.ndarray, shortfall: np.ndarray):
        """A grid-connected island runs at net.f_hz and its slack balances any demand."""
        if not self.grid.any():
            return f, shortfall
        return (np.where(self.grid, self.f_nom, f), np.where(self.grid, 0.0, shortfall))

    def lossless_demand(self) -> np.ndarray:
        """Active power demand [pu] on the droop units of each island without losses:
        the loads at 1 pu minus the fixed P of the PV gens."""
        s = self.load_injection(np.ones(self.n_bus))
        demand = -np.bincount(self.bus_island, weights=s.real, minlength=self.n_island)
        if len(self.pv_bus):  # the PV gens' fixed P covers part of it
            demand -= np.bincount(self.pv_island, weights=self.pv_p, minlength=self.n_island)
        return demand

    def check_lossless_balance(self, algorithm: str) -> None:
        """Fail fast, before iterating, where an island's lossless demand (loads at 1 pu)
        lies outside [sum p_min, sum p_max] of its units.

        Raises:
            IslandInfeasible: naming the first such island and the shortfall in MW.
        """
        if not self.limits.any:
            return
        demand = self.lossless_demand()
        f, shortfall = self.balance_frequency(demand)
        bad = np.flatnonzero(np.abs(shortfall) > 1e-12 * np.maximum(np.abs(demand), 1.0))
        if len(bad):
            k = int(bad[0])
            base = self.base_mva
            raise island_infeasible(
                k,
                demand[k] * base,
                (demand[k] - shortfall[k]) * base,
                lossless=True,
                algorithm=algorithm,
                iterations=0,
                f_hz=f,
            )

    def check_saturation(
        self, p_state: np.ndarray, p: np.ndarray, *, algorithm: str, iterations: int, f_hz
    ) -> None:
        """Raise where every unit of an island sits at a P limit (none sets f).

        ``p`` [pu] are the injections of the state just solved, so their island sum is the
        load plus losses there; the shortfall is that minus the sum of the limits.

        Raises:
            IslandInfeasible: naming the first such island and the shortfall in MW.
        """
        ni = self.n_island
        free = np.bincount(self.d_island, weights=(p_state == 0), minlength=ni)
        bad = np.flatnonzero((free == 0) & ~self.grid)  # a slack balances grid islands
        if not len(bad):
            return
        k = int(bad[0])
        lim = self.limits
        at = np.where(p_state > 0, lim.p_hi, lim.p_lo)
        unit = self.d_island == k
        base = self.base_mva
        raise island_infeasible(
            k,
            float(p[unit].sum()) * base,
            float(at[unit].sum()) * base,
            lossless=False,
            algorithm=algorithm,
            iterations=iterations,
            f_hz=f_hz,
        )

    def q_saturation_note(self, q_state: np.ndarray, q: np.ndarray) -> str:
        """A sentence for a failure message when every unit of an island sits at a Q limit
        (nobody sets the voltage; the reactive demand may exceed the limits), else ""."""
        ni = self.n_island
        free = np.bincount(self.d_island, weights=(q_state == 0), minlength=ni)
        bad = np.flatnonzero((free == 0) & ~self.grid)
        if not self.limits.any or not len(bad):
            return ""
        k = int(bad[0])
        total = float(q[self.d_island == k].sum()) * self.base_mva
        return (
            f"; every droop unit of island {k} sits at a reactive power limit (together "
            f"{total:.6g} MVAr), so none sets the voltage: the island's reactive demand "
            f"may exceed its units' Q limits"
        )
