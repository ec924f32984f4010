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
droop units mapped to internal bus indices and the island partition.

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
from pandapower.pypower.idx_bus import BASE_KV, BS, GS, PD, QD
from scipy.sparse import csr_matrix

from pp_islanded.conversion import connected_islands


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


class IslandModel:
    """Frequency-aware model of the energised islands of a net (ppci indexing, per unit).

    Loads: each bus carries its injection ``S_spec(V) = s_const + s_i*|V| + s_z*|V|^2``
    [pu, generator sign], summed over the loads *with their own* ZIP fractions (not
    pandapower's per-bus average of fractions, which is wrong when a bus mixes loads).

    Droop unit d at bus b_d, island k_d (all in pu of ``net.sn_mva``):
        P_d = p_ref_d + (f_ref_d - f_k) / mp_d,   Q_d = q_ref_d + (vm_ref_d - |V_b|) / nq_d.
    """

    def __init__(self, net, ppc: dict, ppci: dict, droop: pd.DataFrame, trafo_model: str):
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

        # -- islands: numbered in the order of their first droop unit in net.droop
        labels = connected_islands(nb, br.f_bus, br.t_bus)
        d_bus = lookup[droop.bus.values.astype(np.int64)]
        first_units = pd.unique(labels[d_bus])
        remap = np.full(labels.max() + 1 if nb else 0, -1, dtype=np.int64)
        remap[first_units] = np.arange(len(first_units))
        self.bus_island = remap[labels]
        if (self.bus_island < 0).any():  # the conversion energises islands with units only
            raise RuntimeError("internal error: energised island without droop unit")
        self.n_island = len(first_units)
        _, first = np.unique(self.bus_island[d_bus], return_index=True)
        self.ref_bus = d_bus[first]  # bus of the first droop unit of each island
        self.branch_island = self.bus_island[br.f_bus]

        # -- droop units
        self.droop_index = droop.index.values
        self.d_bus = d_bus
        self.d_island = self.bus_island[d_bus]
        self.mp = droop.mp_hz_per_mw.values * self.base_mva  # Hz per pu
        self.nq = droop.nq_pu_per_mvar.values * self.base_mva  # pu V per pu Q
        self.p_ref = droop.p_ref_mw.values / self.base_mva
        self.q_ref = droop.q_ref_mvar.values / self.base_mva
        self.f_ref = droop.f_ref_hz.values.astype(float)
        self.vm_ref = droop.vm_ref_pu.values.astype(float)
        nd = len(d_bus)
        self.C_droop = csr_matrix((np.ones(nd), (d_bus, np.arange(nd))), shape=(nb, nd))

        # -- bus shunts: pandapower's GS/BS minus the elements with a frequency law
        base_kv = bus[:, BASE_KV]
        q_sh, b_sh = _pu_shunt_mvar(net, lookup, base_kv)
        b_el = -q_sh  # MVAr absorbed at 1 pu -> susceptance (capacitive > 0)
        self.bs_cap = np.bincount(b_sh, weights=np.where(b_el > 0, b_el, 0.0),
                                  minlength=nb).astype(float)
        self.bs_ind = np.bincount(b_sh, weights=np.where(b_el < 0, b_el, 0.0),
                                  minlength=nb).astype(float)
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
        if net["_options"]["voltage_depend_loads"] and len(net.load):
            self._voltage_dependent_loads(net, lookup)

        self._ybus_structure()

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
            tap=tap, r=r, x=x,
            r_t=r + branch[:, BR_R_ASYM].real, x_t=x + branch[:, BR_X_ASYM].real,
            g_f=g, b_f=b,
            g_t=g + branch[:, BR_G_ASYM].real, b_t=b + branch[:, BR_B_ASYM].real,
            is_trafo=is_trafo, t_model=t_model,
            r_ratio=r_ratio_ppc[br_is], x_ratio=x_ratio_ppc[br_is],
        )

    @staticmethod
    def _trafo3w_star_magnetising(net, lookup, base_kv) -> np.ndarray:
        """Magnetising susceptance [MVAr at 1 pu] placed at trafo3w star buses."""
        out = np.zeros(len(base_kv))
        t3 = net.trafo3w
        if len(t3) == 0 or net["_options"]["trafo3w_losses"].lower() != "star":
            return out
        q = (t3.sn_hv_mva.values * t3.i0_percent.values / 100.0) ** 2 - (t3.pfe_kw.values
                                                                         * 1e-3) ** 2
        q = np.sqrt(np.clip(q, 0, None))
        v_ratio = (base_kv[lookup[t3.hv_bus.values]] / t3.vn_hv_kv.values) ** 2
        aux = lookup[net["_pd2ppc_lookups"]["aux"]["trafo3w"]]
        ok = (aux < len(out)) & t3.in_service.values
        np.add.at(out, aux[ok], -(q * v_ratio)[ok])
        return out

    def _voltage_dependent_loads(self, net, lookup):
        load = net.load
        active = net["_is_elements"]["load"].astype(bool)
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
        self.s_z -= per_bus(p0 * cz_p) + 1j * per_bus(q0 * cz_q)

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
        data = (np.bincount(self._inverse, weights=values.real, minlength=self._nnz)
                + 1j * np.bincount(self._inverse, weights=values.imag, minlength=self._nnz))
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
    def load_injection(self, vm: np.ndarray) -> np.ndarray:
        """Injection of loads and other PQ elements per bus [pu, generator sign]."""
        return self.s_const + self.s_i * vm + self.s_z * vm * vm

    def droop_pq(self, vm: np.ndarray, f_island: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """P and Q [pu] of each droop unit from its droop laws."""
        p = self.p_ref + (self.f_ref - np.asarray(f_island)[self.d_island]) / self.mp
        q = self.q_ref + (self.vm_ref - vm[self.d_bus]) / self.nq
        return p, q

    def lossless_frequency(self) -> np.ndarray:
        """Island frequencies [Hz] that balance the constant-power load without losses.

        sum_d (p_ref_d + (f_ref_d - f)/mp_d) = P_load  ->  f = (sum (p_ref + f_ref/mp)
        - P_load) / sum 1/mp. A good initial guess for any algorithm.
        """
        ni = self.n_island
        p_load = -np.bincount(self.bus_island, weights=(self.s_const + self.s_i
                                                        + self.s_z).real, minlength=ni)
        inv = np.bincount(self.d_island, weights=1.0 / self.mp, minlength=ni)
        num = np.bincount(self.d_island, weights=self.p_ref + self.f_ref / self.mp, minlength=ni)
        return (num - p_load) / inv
