"""Loads: the ZIP model per bus, dependent loads and series R-L impedance shares.

Each bus injects ``s_const + s_i |V| + s_z |V|^2`` [pu, generator sign], summed over its
loads with their own ZIP fractions. A load with a row in ``net.load_dependency`` draws
P_l = p0_l |V_b|^ep_l (1 + kpf_l (f_k - f_nom)/f_nom), Q_l likewise with eq_l, kqf_l. With
``load_z_model="series_rl"`` the constant-impedance share of a load is a series R-L whose
reactance follows f. :class:`Loads` gives S, dS/d|V| and dS/df of all of them in one place.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike
from pandapower.auxiliary import pandapowerNet
from pandapower.pypower.idx_bus import PD, QD
from scipy.sparse import csr_matrix

from pp_islanded.model.frozen import Part
from pp_islanded.model.laws import frequency_factor, frequency_factor_derivative


def _no_int():
    return field(default_factory=lambda: np.zeros(0, dtype=np.int64))


def _no_float():
    return field(default_factory=lambda: np.zeros(0))


def _no_complex():
    return field(default_factory=lambda: np.zeros(0, dtype=complex))


@dataclass(frozen=True, eq=False)
class Loads(Part):
    """The loads of the energised buses (ppci indexing, pu of ``net.sn_mva``).

    Attributes:
        s_const, s_i, s_z: ZIP injection per bus [pu, generator sign].
        dep_load, dep_bus: positions in ``net.load`` and ppci buses of the dependent loads;
            dep_p0, dep_q0 [pu], dep_ep, dep_eq, dep_kpf, dep_kqf their laws.
        rl_load, rl_bus: positions in ``net.load`` and buses of the loads with a series
            R-L share; rl_z its impedance [pu] at f_nom, rl_c0, rl_ci their constant
            power and constant current parts [pu, consumption sign].
    """

    n_bus: int
    f_nom: float
    bus_island: np.ndarray
    s_const: np.ndarray
    s_i: np.ndarray
    s_z: np.ndarray
    dep_load: np.ndarray = _no_int()
    dep_bus: np.ndarray = _no_int()
    dep_p0: np.ndarray = _no_float()
    dep_q0: np.ndarray = _no_float()
    dep_ep: np.ndarray = _no_float()
    dep_eq: np.ndarray = _no_float()
    dep_kpf: np.ndarray = _no_float()
    dep_kqf: np.ndarray = _no_float()
    rl_load: np.ndarray = _no_int()
    rl_bus: np.ndarray = _no_int()
    rl_z: np.ndarray = _no_complex()
    rl_c0: np.ndarray = _no_complex()
    rl_ci: np.ndarray = _no_complex()

    def dependent_loads(
        self,
        vm: np.ndarray,
        f_island: ArrayLike | None = None,
        derivative: bool = False,
        p0: np.ndarray | None = None,
        q0: np.ndarray | None = None,
    ) -> np.ndarray | tuple:
        """Draw [pu, consumption sign] of each dependent load at bus voltages ``vm`` [pu]
        and island frequencies ``f_island`` [Hz] (None: f_nom):

            P_l = p0_l vm_b^ep_l (1 + kpf_l (f_k - f_nom)/f_nom),  likewise Q_l with eq, kqf

        ``vm`` (n_bus x S) and ``f_island`` (n_island x S) with ``p0``, ``q0`` [pu]
        (n_dependent x S; None: the model's) give the draws of S steps at once. With
        ``derivative`` (one step) also d(P + jQ)/d|V_b| and d(P + jQ)/df_k per load.
        """
        v = vm[self.dep_bus]
        steps = v.ndim == 2

        def c(a: np.ndarray) -> np.ndarray:  # a load parameter against the step axis
            return a[:, None] if steps else a

        p0 = c(self.dep_p0) if p0 is None else p0
        q0 = c(self.dep_q0) if q0 is None else q0
        if f_island is None:
            df = np.zeros(v.shape)
        else:
            df = (
                np.asarray(f_island, dtype=float)[self.bus_island[self.dep_bus]] - self.f_nom
            ) / self.f_nom
        ep, eq, kpf, kqf = c(self.dep_ep), c(self.dep_eq), c(self.dep_kpf), c(self.dep_kqf)
        vp = v**ep
        vq = v**eq
        fp = 1.0 + kpf * df
        fq = 1.0 + kqf * df
        s = p0 * vp * fp + 1j * q0 * vq * fq
        if not derivative:
            return s
        with np.errstate(divide="ignore", invalid="ignore"):
            dvp = np.where(ep == 0, 0.0, ep * vp / v)
            dvq = np.where(eq == 0, 0.0, eq * vq / v)
        ds_dvm = p0 * dvp * fp + 1j * q0 * dvq * fq
        ds_df = (p0 * vp * kpf + 1j * q0 * vq * kqf) / self.f_nom
        return s, ds_dvm, ds_df

    def per_bus(self, values: np.ndarray, bus: np.ndarray | None = None) -> np.ndarray:
        """Sum per ppci bus of per-load complex ``values`` at ``bus`` (default: the
        dependent loads' buses); ``values`` (loads x S) give (n_bus x S)."""
        nb = self.n_bus
        bus = self.dep_bus if bus is None else bus
        if values.ndim == 2:
            inc = csr_matrix((np.ones(len(bus)), (bus, np.arange(len(bus)))), (nb, len(bus)))
            return inc @ values
        return np.bincount(bus, weights=values.real, minlength=nb) + 1j * np.bincount(
            bus, weights=values.imag, minlength=nb
        )

    def series_rl_loads(
        self,
        vm: np.ndarray,
        f_island: ArrayLike | None = None,
        derivative: bool = False,
        z: np.ndarray | None = None,
    ) -> np.ndarray | tuple:
        """Draw [pu, consumption sign] of the loads' constant-impedance shares modelled as
        a series R-L (``load_z_model="series_rl"``) at bus voltages ``vm`` [pu] and island
        frequencies ``f_island`` [Hz] (None: f_nom), one value per such load:

            Z_l(f) = R_l + j X_l * frequency_factor(X_l, f/f_nom),   S_l = |V_b|^2 / conj(Z_l(f))

        (R_l + j X_l = 1 / conj(S_z,l), S_z,l = p_mw cz_p + j q_mvar cz_q [pu, at 1 pu and
        f_nom]: an inductive share's reactance grows with f, a capacitive one's magnitude
        falls). ``vm`` (n_bus x S) and ``f_island`` (n_island x S) with ``z`` (R-L loads x
        S; None: the model's ``rl_z``) give S steps at once; an infinite ``z`` draws 0.
        With ``derivative`` (one step) also dS/d|V_b| = 2 |V_b| / conj(Z) and
        dS/df_k = -|V_b|^2 conj(j X dk/df) / conj(Z)^2.
        """
        v = vm[self.rl_bus]
        if z is None:
            z = self.rl_z[:, None] if v.ndim == 2 else self.rl_z
        if f_island is None:
            k = np.ones(v.shape)
        else:
            k = np.asarray(f_island, dtype=float)[self.bus_island[self.rl_bus]] / self.f_nom
        x = z.imag
        with np.errstate(invalid="ignore"):
            y = 1.0 / np.conj(z.real + 1j * x * frequency_factor(x, k))
        y = np.where(np.isfinite(z), y, 0.0)
        s = v * v * y
        if not derivative:
            return s
        dz = 1j * x * frequency_factor_derivative(x, k, self.f_nom)
        return s, 2.0 * v * y, -v * v * np.conj(dz) * y * y

    def load_draw(self, vm: np.ndarray, f_island: ArrayLike | None = None) -> np.ndarray:
        """Draw [pu, consumption sign] of each load with a series R-L impedance share
        (positions ``rl_load`` in ``net.load``): constant power + current + R-L parts."""
        v = vm[self.rl_bus]
        return self.rl_c0 + self.rl_ci * v + self.series_rl_loads(vm, f_island)

    def dependent_injection(self, vm: np.ndarray, f_island: ArrayLike | None = None) -> tuple:
        """Injection of the dependent loads and of the series R-L load shares per bus
        [pu, generator sign] and its derivatives: (S, dS/d|V_b| per bus (the Jacobian's
        diagonal), dS/df per bus (in the column of the bus's island))."""
        z = np.zeros(self.n_bus, dtype=complex)
        s_bus, dv_bus, df_bus = z, z.copy(), z.copy()
        if len(self.dep_bus):
            s, dv, dfk = self.dependent_loads(vm, f_island, derivative=True)
            s_bus, dv_bus, df_bus = -self.per_bus(s), -self.per_bus(dv), -self.per_bus(dfk)
        if len(self.rl_bus):
            s, dv, dfk = self.series_rl_loads(vm, f_island, derivative=True)
            s_bus = s_bus - self.per_bus(s, self.rl_bus)
            dv_bus = dv_bus - self.per_bus(dv, self.rl_bus)
            df_bus = df_bus - self.per_bus(dfk, self.rl_bus)
        return s_bus, dv_bus, df_bus

    def injection(
        self,
        vm: np.ndarray,
        f_island: ArrayLike | None = None,
        zip_shares: tuple | None = None,
        dep_p0: np.ndarray | None = None,
        dep_q0: np.ndarray | None = None,
        rl_z: np.ndarray | None = None,
    ) -> np.ndarray:
        """Injection of loads and other PQ elements per bus [pu, generator sign] at bus
        voltages ``vm`` [pu] and island frequencies ``f_island`` [Hz] (None: f_nom):
        s_const + s_i |V| + s_z |V|^2 minus the dependent loads' and the series R-L load
        shares' draw.

        For S steps at once (``vm`` n_bus x S, ``f_island`` n_island x S):
        ``zip_shares`` = (s_const, s_i, s_z) per bus and step (s_i, s_z None: none) and
        the dependent loads' ``dep_p0``, ``dep_q0`` and the R-L shares' ``rl_z`` per step
        (None: the model's).
        """
        s_const, s_i, s_z = (self.s_const, self.s_i, self.s_z) if zip_shares is None else zip_shares
        s = s_const if s_i is None else s_const + s_i * vm + s_z * vm * vm
        if len(self.dep_bus):
            s = s - self.per_bus(self.dependent_loads(vm, f_island, p0=dep_p0, q0=dep_q0))
        if len(self.rl_bus):
            s = s - self.per_bus(self.series_rl_loads(vm, f_island, z=rl_z), self.rl_bus)
        return s

    def derivatives(
        self, vm: np.ndarray, f_island: ArrayLike | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """dS/d|V_b| per bus (the Jacobian's diagonal: s_i + 2 s_z |V| and the dependent and
        R-L loads' terms) and dS/df per bus (in the column of the bus's island) [pu]."""
        _, dv_bus, df_bus = self.dependent_injection(vm, f_island)
        return self.s_i + 2.0 * self.s_z * vm + dv_bus, df_bus


def _dependencies(net, lookup, nb: int, base: float) -> tuple[dict, np.ndarray]:
    """The dependent loads' fields of :class:`Loads` (``net.load_dependency``) and the
    positions in ``net.load`` of the dependent loads (in service or not), which the ZIP model
    must skip."""
    table = net.get("load_dependency")
    if not isinstance(table, pd.DataFrame) or not len(table) or not len(net.load):
        return {}, np.zeros(0, dtype=np.int64)
    dep = table[table.in_service.values.astype(bool)]
    pos = net.load.index.get_indexer(dep["load"].values.astype(np.int64))
    load = net.load
    active = net["_is_elements"]["load"].astype(bool)[pos]
    bus = lookup[load.bus.values.astype(np.int64)[pos]]
    active &= bus < nb
    scale = load.scaling.values[pos][active].astype(float)
    out = {
        "dep_load": pos[active],
        "dep_bus": bus[active],
        "dep_p0": load.p_mw.values[pos][active].astype(float) * scale / base,
        "dep_q0": load.q_mvar.values[pos][active].astype(float) * scale / base,
        "dep_ep": dep.vm_exponent_p.values[active].astype(float),
        "dep_eq": dep.vm_exponent_q.values[active].astype(float),
        "dep_kpf": dep.kpf.values[active].astype(float),
        "dep_kqf": dep.kqf.values[active].astype(float),
    }
    return out, pos


def _zip_loads(net, lookup, nb: int, base: float, skip: np.ndarray, z_model: str) -> dict:
    """The I and Z shares of the voltage-dependent loads (per bus), moved out of s_const
    (pandapower's PD/QD hold the full p0, q0), and the series R-L shares per load."""
    load = net.load
    active = net["_is_elements"]["load"].astype(bool).copy()
    active[skip] = False  # dependent loads follow net.load_dependency instead
    bus = lookup[load.bus.values.astype(np.int64)]
    active &= bus < nb
    p0 = (load.p_mw.values * load.scaling.values)[active] / base
    q0 = (load.q_mvar.values * load.scaling.values)[active] / base
    ci_p = load.const_i_p_percent.values[active] / 100.0
    cz_p = load.const_z_p_percent.values[active] / 100.0
    ci_q = load.const_i_q_percent.values[active] / 100.0
    cz_q = load.const_z_q_percent.values[active] / 100.0
    b = bus[active]

    def per_bus(values):
        return np.bincount(b, weights=values, minlength=nb)

    out = {
        "const": per_bus(p0 * (ci_p + cz_p)) + 1j * per_bus(q0 * (ci_q + cz_q)),
        "i": per_bus(p0 * ci_p) + 1j * per_bus(q0 * ci_q),
    }
    s_z = p0 * cz_p + 1j * q0 * cz_q  # consumption at 1 pu and f_nom
    if z_model == "series_rl":  # the Z share as a physical series R-L, per load
        rl = s_z != 0
        out["rl"] = {
            "rl_load": np.flatnonzero(active)[rl],
            "rl_bus": b[rl],
            "rl_z": 1.0 / np.conj(s_z[rl]),
            "rl_c0": (p0 * (1 - ci_p - cz_p) + 1j * q0 * (1 - ci_q - cz_q))[rl],
            "rl_ci": (p0 * ci_p + 1j * q0 * ci_q)[rl],
        }
        s_z = np.where(rl, 0.0, s_z)
    out["z"] = per_bus(s_z.real) + 1j * per_bus(s_z.imag)
    return out


def build_loads(net: pandapowerNet, ppci: dict, bus_island: np.ndarray, load_z_model: str) -> Loads:
    """The :class:`Loads` of a converted net (``load_z_model``: "admittance" or
    "series_rl")."""
    bus = ppci["bus"]
    nb = bus.shape[0]
    base = float(ppci["baseMVA"])
    lookup = net["_pd2ppc_lookups"]["bus"]
    s_const = -(bus[:, PD] + 1j * bus[:, QD]) / base
    s_i = np.zeros(nb, dtype=complex)
    s_z = np.zeros(nb, dtype=complex)
    dep, skip = _dependencies(net, lookup, nb, base)
    if dep:
        s_const += np.bincount(
            dep["dep_bus"], weights=dep["dep_p0"], minlength=nb
        ) + 1j * np.bincount(dep["dep_bus"], weights=dep["dep_q0"], minlength=nb)
    rl = {}
    if net["_options"]["voltage_depend_loads"] and len(net.load):
        z = _zip_loads(net, lookup, nb, base, skip, load_z_model)
        s_const += z["const"]
        s_i -= z["i"]
        s_z -= z["z"]
        rl = z.get("rl", {})
    return Loads(
        n_bus=nb,
        f_nom=float(net.f_hz),
        bus_island=bus_island,
        s_const=s_const,
        s_i=s_i,
        s_z=s_z,
        **dep,
        **rl,
    )
