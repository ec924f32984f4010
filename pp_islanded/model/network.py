"""Network: the branches and bus shunts with their frequency laws, Y_bus(f) and dY_bus/df.

Series reactance of lines, impedances, switches and xward branches: X(f) = X * k for X > 0
(inductive), X / k for X < 0 (a series capacitor); shunt susceptance of line charging,
impedance shunts and ``net.shunt``: B(f) = B * k for B > 0 (capacitive), B / k for B < 0
(a reactor); transformers: leakage X(f) = X * k, magnetising B_m(f) = B_m / k, with
``trafo_model="t"`` the T circuit scaled first and then reduced to its exact pi equivalent
(pandapower's reduction, at f). Resistances, conductances, taps and phase shifts do not
depend on f (k = f / f_nom, f_nom = ``net.f_hz``). The rule is
:func:`pp_islanded.model.frequency_factor`, shared with the nested algorithm.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike
from pandapower.auxiliary import pandapowerNet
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
from pandapower.pypower.idx_bus import BASE_KV, BS, GS
from scipy.sparse import csr_matrix

from pp_islanded.model import ybus_kernel
from pp_islanded.model.frozen import Part
from pp_islanded.model.laws import frequency_factor, frequency_factor_derivative
from pp_islanded.sparse import with_data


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


@dataclass(frozen=True, eq=False)
class Branches(Part):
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


def build_branches(net: pandapowerNet, ppc: dict, ppci: dict, trafo_model: str) -> Branches:
    """The in-service ppci branches with what their frequency laws need."""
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


def _trafo3w_star_magnetising(net, lookup, base_kv) -> np.ndarray:
    """Magnetising susceptance [MVAr at 1 pu] placed at trafo3w star buses."""
    out = np.zeros(len(base_kv))
    t3 = net.trafo3w
    if len(t3) == 0 or net["_options"]["trafo3w_losses"].lower() != "star":
        return out
    q = (t3.sn_hv_mva.values * t3.i0_percent.values / 100.0) ** 2 - (t3.pfe_kw.values * 1e-3) ** 2
    q = np.sqrt(np.clip(q, 0, None))
    v_ratio = (base_kv[lookup[t3.hv_bus.values]] / t3.vn_hv_kv.values) ** 2
    aux = lookup[net["_pd2ppc_lookups"]["aux"]["trafo3w"]]
    ok = (aux < len(out)) & t3.in_service.values
    np.add.at(out, aux[ok], -(q * v_ratio)[ok])
    return out


@dataclass(frozen=True, eq=False)
class Network(Part):
    """Branches and bus shunts (pu) with Y_bus(f), dY_bus/df and the branch flows.

    Attributes:
        n_bus, f_nom: ppci buses, nominal frequency [Hz].
        branches: the ppci branches (:class:`Branches`).
        bus_island, branch_island: island of each bus / branch (the f each one sees).
        gs, bs_fixed, bs_cap, bs_ind: bus shunt conductance, frequency independent
            susceptance and the capacitive (~ f) and inductive (~ 1/f) parts [pu].
        y_inverse, y_indices, y_indptr, y_nnz: the sparsity structure of Y_bus.
    """

    n_bus: int
    f_nom: float
    branches: Branches
    bus_island: np.ndarray
    branch_island: np.ndarray
    gs: np.ndarray
    bs_fixed: np.ndarray
    bs_cap: np.ndarray
    bs_ind: np.ndarray
    y_inverse: np.ndarray
    y_indices: np.ndarray
    y_indptr: np.ndarray
    y_nnz: int

    def ratios(self, f_island: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """f/f_nom of each branch and each bus for island frequencies ``f_island`` [Hz]."""
        k = np.asarray(f_island, dtype=float) / self.f_nom
        return k[self.branch_island], k[self.bus_island]

    @cached_property
    def growth_flags(self) -> np.ndarray:
        """Per branch (n_branch x 4, int8): do x, x_t, b_f, b_t grow with f (1) or with
        1/f (0)? The laws of :meth:`pi_sections` (:func:`frequency_factor`; trafo leakage
        always with f, trafo magnetising always with 1/f), for the compiled kernels."""
        br = self.branches
        tr = br.is_trafo

        def grows(value: np.ndarray) -> np.ndarray:
            return frequency_factor(value, 2.0) > 1.0

        flags = [tr | grows(br.x), tr | grows(br.x_t), ~tr & grows(br.b_f), ~tr & grows(br.b_t)]
        return np.stack(flags, axis=1).astype(np.int8)

    def pi_sections(self, f_island: ArrayLike, derivative: bool = False) -> tuple:
        """The branches' pi sections at the island frequencies [pu]: the series
        admittances seen from the from and the to end and the shunt halves (y_sf, y_st,
        sh_f, sh_t), the ideal tap apart (at the from end).

        ``f_island``: one frequency per island [Hz], or (n_island x S) for S steps at once
        (the results then have a trailing step axis). With ``derivative=True`` (one step)
        also their derivatives d/df [pu/Hz] as a second tuple. Series element
        y = 1/(r + j x k): dy/df = -j x dk/df y^2.
        """
        br = self.branches
        k, _ = self.ratios(f_island)
        steps = k.ndim == 2

        def c(a: np.ndarray) -> np.ndarray:  # a branch parameter against k's step axis
            return a[:, None] if steps else a

        fn = self.f_nom
        tr = c(br.is_trafo)
        x, x_t, b_f, b_t = c(br.x), c(br.x_t), c(br.b_f), c(br.b_t)
        # series reactance factor (trafo leakage always inductive) and shunt factor
        kx_f = np.where(tr, k, frequency_factor(x, k))
        kx_t = np.where(tr, k, frequency_factor(x_t, k))
        kb_f = np.where(tr, 1.0 / k, frequency_factor(b_f, k))
        kb_t = np.where(tr, 1.0 / k, frequency_factor(b_t, k))
        y_sf = 1.0 / (c(br.r) + 1j * x * kx_f)
        y_st = 1.0 / (c(br.r_t) + 1j * x_t * kx_t)
        sh_f = (c(br.g_f) + 1j * b_f * kb_f) / 2
        sh_t = (c(br.g_t) + 1j * b_t * kb_t) / 2
        if derivative:
            dkx_f = np.where(tr, 1.0 / fn, frequency_factor_derivative(x, k, fn))
            dkx_t = np.where(tr, 1.0 / fn, frequency_factor_derivative(x_t, k, fn))
            dkb_f = np.where(tr, -1.0 / (k * k * fn), frequency_factor_derivative(b_f, k, fn))
            dkb_t = np.where(tr, -1.0 / (k * k * fn), frequency_factor_derivative(b_t, k, fn))
            dy_sf = -1j * x * dkx_f * y_sf * y_sf
            dy_st = -1j * x_t * dkx_t * y_st * y_st
            dsh_f = 1j * b_f * dkb_f / 2
            dsh_t = 1j * b_t * dkb_t / 2
        tm = br.t_model
        if tm.any():
            # T circuit at f: z_a, z_b leakage halves, y_m magnetising; exact pi by Kron
            kt = k[tm]
            rt, xt, rr, xr = c(br.r[tm]), c(br.x[tm]), c(br.r_ratio[tm]), c(br.x_ratio[tm])
            za = rt * rr + 1j * xt * xr * kt
            zb = rt * (1 - rr) + 1j * xt * (1 - xr) * kt
            bm = c(br.b_f[tm])
            ym = c(br.g_f[tm]) + 1j * bm / kt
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
                dya = -ya * ya * 1j * xt * xr / fn
                dyb = -yb * yb * 1j * xt * (1 - xr) / fn
                dym = -1j * bm / (kt * kt * fn)
                ds = dya + dyb + dym
                dys = (dya * yb + ya * dyb - ys * ds) / s
                dy_sf[tm] = dys
                dy_st[tm] = dys
                dsh_f[tm] = (dya * ym + ya * dym - sa * ds) / s
                dsh_t[tm] = (dyb * ym + yb * dym - sb * ds) / s
        if not derivative:
            return y_sf, y_st, sh_f, sh_t
        return (y_sf, y_st, sh_f, sh_t), (dy_sf, dy_st, dsh_f, dsh_t)

    def branch_admittances(self, f_island: ArrayLike, derivative: bool = False) -> tuple:
        """Branch admittance vectors (Yff, Yft, Ytf, Ytt) at the island frequencies [pu]
        (:meth:`pi_sections` with the taps); with ``derivative=True`` also their
        derivatives d/df [pu/Hz] as a second tuple."""
        tap = self.branches.tap
        tap2 = (tap * np.conj(tap)).real

        def with_taps(y_sf, y_st, sh_f, sh_t) -> tuple:
            return ((y_sf + sh_f) / tap2, -y_sf / np.conj(tap), -y_st / tap, y_st + sh_t)

        if not derivative:
            return with_taps(*self.pi_sections(f_island))
        y, dy = self.pi_sections(f_island, derivative=True)
        return with_taps(*y), with_taps(*dy)

    def bus_shunts(
        self, f_island: ArrayLike, derivative: bool = False
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """Bus shunt admittance [pu] at the island frequencies (and d/df [pu/Hz]);
        ``f_island`` may carry a trailing step axis (then n_bus x S)."""
        _, k = self.ratios(f_island)

        def c(a: np.ndarray) -> np.ndarray:  # a bus parameter against k's step axis
            return a.reshape(a.shape + (1,) * (k.ndim - 1))

        cap, ind = c(self.bs_cap), c(self.bs_ind)
        y = c(self.gs) + 1j * (c(self.bs_fixed) + cap * k + ind / k)
        if not derivative:
            return y
        return y, 1j * (cap - ind / (k * k)) / self.f_nom

    def _assemble(self, y_branch, y_shunt) -> csr_matrix:
        values = np.concatenate([*y_branch, y_shunt])
        data = np.bincount(
            self.y_inverse, weights=values.real, minlength=self.y_nnz
        ) + 1j * np.bincount(self.y_inverse, weights=values.imag, minlength=self.y_nnz)
        return with_data(self._y_template, data)

    @cached_property
    def _y_template(self) -> csr_matrix:
        """Y_bus's structure (zero values), the template of :meth:`_assemble`'s matrices."""
        nnz, shape = self.y_nnz, (self.n_bus, self.n_bus)
        return csr_matrix((np.zeros(nnz, complex), self.y_indices, self.y_indptr), shape=shape)

    def ybus(self, f_island: ArrayLike) -> csr_matrix:
        """Y_bus at the island frequencies ``f_island`` [Hz] (csr, pu)."""
        if ybus_kernel.AVAILABLE:
            return with_data(self._y_template, self._kernel_values(f_island)[0])
        return self._assemble(self.branch_admittances(f_island), self.bus_shunts(f_island))

    def ybus_and_derivative(self, f_island: ArrayLike) -> tuple[csr_matrix, csr_matrix]:
        """Y_bus(f) and dY_bus/df [pu/Hz]; the derivative of island k's block is taken with
        respect to f_k (islands are decoupled, so one matrix holds all of them)."""
        if ybus_kernel.AVAILABLE:
            data, ddata = self._kernel_values(f_island)
            return with_data(self._y_template, data), with_data(self._y_template, ddata)
        y_br, dy_br = self.branch_admittances(f_island, derivative=True)
        y_sh, dy_sh = self.bus_shunts(f_island, derivative=True)
        return self._assemble(y_br, y_sh), self._assemble(dy_br, dy_sh)

    def _kernel_values(self, f_island: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Y_bus's and dY_bus/df's data by :func:`~pp_islanded.model.ybus_kernel.ybus_values`."""
        br = self.branches
        k_br, k_bus = self.ratios(f_island)
        return ybus_kernel.ybus_values(
            k_br, k_bus, br.r, br.x, br.r_t, br.x_t, br.g_f, br.b_f, br.g_t, br.b_t,
            br.is_trafo, br.t_model, br.r_ratio, br.x_ratio, br.tap,
            self.gs, self.bs_fixed, self.bs_cap, self.bs_ind, self.y_inverse, self.y_nnz,
            self.f_nom,
        )  # fmt: skip

    def branch_flows(self, V: np.ndarray, f_island: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Complex power [pu] entering each branch at its from and to end."""
        yff, yft, ytf, ytt = self.branch_admittances(f_island)
        br = self.branches
        vf, vt = V[br.f_bus], V[br.t_bus]
        return vf * np.conj(yff * vf + yft * vt), vt * np.conj(ytf * vf + ytt * vt)


def build_network(
    net: pandapowerNet,
    ppc: dict,
    ppci: dict,
    trafo_model: str,
    bus_island: np.ndarray,
    br: Branches | None = None,
) -> Network:
    """The :class:`Network` of a converted net (``bus_island`` from the topology; ``br``:
    the branches when already built)."""
    if br is None:
        br = build_branches(net, ppc, ppci, trafo_model)
    bus = ppci["bus"]
    nb = bus.shape[0]
    base = float(ppci["baseMVA"])
    lookup = net["_pd2ppc_lookups"]["bus"]
    # bus shunts: pandapower's GS/BS minus the elements with a frequency law
    base_kv = bus[:, BASE_KV]
    q_sh, b_sh = _pu_shunt_mvar(net, lookup, base_kv)
    b_el = -q_sh  # MVAr absorbed at 1 pu -> susceptance (capacitive > 0)
    bs_cap = np.bincount(b_sh, weights=np.where(b_el > 0, b_el, 0.0), minlength=nb).astype(float)
    bs_ind = np.bincount(b_sh, weights=np.where(b_el < 0, b_el, 0.0), minlength=nb).astype(float)
    bs_ind += _trafo3w_star_magnetising(net, lookup, base_kv)
    gs = bus[:, GS].copy()
    bs_fixed = bus[:, BS] - bs_cap - bs_ind
    diag = np.arange(nb)
    rows = np.concatenate([br.f_bus, br.f_bus, br.t_bus, br.t_bus, diag])
    cols = np.concatenate([br.f_bus, br.t_bus, br.f_bus, br.t_bus, diag])
    keys, inverse = np.unique(rows * nb + cols, return_inverse=True)
    return Network(
        n_bus=nb,
        f_nom=float(net.f_hz),
        branches=br,
        bus_island=bus_island,
        branch_island=bus_island[br.f_bus],
        gs=gs / base,
        bs_fixed=bs_fixed / base,
        bs_cap=bs_cap / base,
        bs_ind=bs_ind / base,
        y_inverse=inverse,
        y_indices=(keys % nb).astype(np.int32),
        y_indptr=np.searchsorted(keys // nb, np.arange(nb + 1)).astype(np.int32),
        y_nnz=len(keys),
    )
