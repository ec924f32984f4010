"""Test helpers: the tolerances (one per comparison kind), the independent frozen re-solve
and the one "both algorithms agree" check.

The frozen re-solve (:func:`frozen_resolve`) is written here from the equations, not taken
from pp_islanded: every island's reactances and susceptances are scaled to its solved
frequency (k = f / f_nom; series X * k, or X / k if X < 0; shunt B * k, or B / k if B < 0;
transformer leakage X * k and magnetising B / k), every load becomes the constant power its
own law draws at the solved V and f, every droop unit an sgen at its solved P/Q, a PV gen a
gen at its solved |V| (a slack gen an ext_grid), and
each island without a slack gets an ext_grid at one unit's bus at its solved |V| and angle.
``pp.runpp`` must then give the same voltages, the ext_grid the unit's P/Q. The unit
injections recovered from pandapower's branch flows (bus balance from element data) are
what :func:`assert_droop_laws` checks the droop laws on.

Tolerances were measured on the golden cases and the property generators (Dec 2026, main
e5ecce9); each is 10-100x the largest measured value, written next to it.
"""

from __future__ import annotations

import copy
import functools
import warnings
from dataclasses import astuple, dataclass

import numpy as np
import pandapower as pp
import pandapower.topology as top
import pandas as pd

import pp_islanded as ppi


# --- nets built once per process ----------------------------------------------------------
@functools.cache
def _built(make, args: tuple, kwargs: tuple):
    return make(*args, **dict(kwargs))


def fresh(make, *args, **kwargs):
    """A deep copy of ``make(*args, **kwargs)``, built once per process: pandapower's
    constructors cost 0.2 s (``create_empty_network``) to 10 s (``mv_oberrhein``), a deep
    copy 0.01-0.04 s. Every caller gets its own copy, so a test may change it freely."""
    return copy.deepcopy(_built(make, args, tuple(sorted(kwargs.items()))))


def empty_network(**kwargs) -> pp.pandapowerNet:
    """A fresh ``pp.create_empty_network(**kwargs)`` (built once per process)."""
    return fresh(pp.create_empty_network, **kwargs)


# --- tolerances, one per comparison kind --------------------------------------------------
#: runpp_droop tolerance of the reference and property tests [MVA] (nested: its defaults)
SOLVE_TOL_MVA = 1e-11


@dataclass(frozen=True)
class FrozenTol:
    """Tolerances of a droop solution against its frozen pandapower re-solve."""

    vm_pu: float  # |V| [pu]
    va_deg: float  # angles [degree]
    pq_mva: float  # ext_grid P/Q, recovered unit injections, load draw [MW, MVAr]
    law_mva: float  # droop laws on the recovered injections, power residual [MW, MVAr]
    law_f_hz: float  # isochronous f, secondary targets, grid f [Hz]


#: frozen re-solve, per algorithm (Newton at SOLVE_TOL_MVA, nested at its own defaults
#: tol_p_mw = tol_q_mvar = 1e-7, tol_vm_pu = 1e-8). Measured maxima over the 15 golden
#: cases: Newton |V| 3e-12, angle 3e-10, P/Q 3e-11, laws 3e-11 (f exact); nested |V| 3e-9,
#: angle 1e-7, P/Q 1e-7, laws 1e-7. Each tolerance is 30-100x that.
FROZEN_TOL = {
    "newton": FrozenTol(vm_pu=1e-10, va_deg=1e-8, pq_mva=1e-9, law_mva=1e-9, law_f_hz=1e-9),
    "nested": FrozenTol(vm_pu=1e-7, va_deg=1e-5, pq_mva=3e-6, law_mva=3e-6, law_f_hz=1e-9),
}
#: newton vs nested at nested's default tolerances, measured maxima over the golden cases:
#: |V| 2.3e-7 pu, angle 1.6e-6 degree, f 1.5e-6 Hz, unit P/Q 7.7e-8 MW/MVAr
AGREE_VM_PU = 3e-6
AGREE_VA_DEG = 3e-5
AGREE_F_HZ = 2e-5
AGREE_PQ_MVA = 1e-6
#: published tables (PSIM, 4 significant digits): relative [-]
PUBLISHED_REL = 5e-4


def solve(net, **kwargs):
    """``runpp_droop`` at :data:`SOLVE_TOL_MVA` with warnings silenced (returns ``net``)."""
    kwargs.setdefault("tolerance_mva", SOLVE_TOL_MVA)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ppi.runpp_droop(net, **kwargs)
    return net


def _kfac(value, k):
    """Frequency factor of a reactance/susceptance given at f_nom: k if >= 0, else 1/k."""
    return np.where(np.asarray(value, float) >= 0, k, 1.0 / k)


def bus_frequency_ratio(net) -> dict:
    """{bus: f/f_nom} from the solved islands (pandapower's own topology, open switches
    respected); buses of de-energised islands get 1."""
    graph = top.create_nxgraph(net, respect_switches=True, include_out_of_service=False)
    f_of_bus = {}
    units = net.droop[net.droop.in_service.astype(bool)]
    for comp in top.connected_components(graph):
        f = net.f_hz
        for idx in units.index[units.bus.isin(comp)]:
            f = float(net.res_island.f_hz.at[int(net.res_droop.island.at[idx])])
            break
        for b in comp:
            f_of_bus[b] = f / net.f_hz
    return f_of_bus


def load_draw(net, load_z_model: str = "admittance"):
    """(P, Q) [MW, MVAr] every load draws by its own law at the solved V and f (README):
    ZIP per load, the series R-L share, or a ``net.load_dependency`` row."""
    ld = net.load
    vm = net.res_bus.vm_pu.reindex(ld.bus).values
    kr = np.array([bus_frequency_ratio(net).get(b, 1.0) for b in ld.bus])
    on = ld.in_service.values.astype(bool)
    p0 = ld.p_mw.values * ld.scaling.values
    q0 = ld.q_mvar.values * ld.scaling.values
    zp, ip = ld.const_z_p_percent.values / 100, ld.const_i_p_percent.values / 100
    zq, iq = ld.const_z_q_percent.values / 100, ld.const_i_q_percent.values / 100
    p = p0 * (1 - zp - ip + ip * vm)
    q = q0 * (1 - zq - iq + iq * vm)
    if load_z_model == "series_rl":
        s_z = p0 * zp + 1j * q0 * zq
        with np.errstate(divide="ignore", invalid="ignore"):
            z = 1 / np.conj(s_z)
            s = vm**2 / np.conj(z.real + 1j * z.imag * _kfac(z.imag, kr))
        s = np.where(s_z != 0, s, 0)
        p, q = p + s.real, q + s.imag
    else:
        p, q = p + p0 * zp * vm**2, q + q0 * zq * vm**2
    dep = net.get("load_dependency")
    if dep is not None and len(dep):
        rows = dep[dep.in_service.astype(bool)]
        pos = ld.index.get_indexer(rows.load.values)
        df = kr[pos] - 1.0
        p[pos] = p0[pos] * vm[pos] ** rows.vm_exponent_p.values * (1 + rows.kpf.values * df)
        q[pos] = q0[pos] * vm[pos] ** rows.vm_exponent_q.values * (1 + rows.kqf.values * df)
    return np.where(on, p, 0.0), np.where(on, q, 0.0)


def _branch_ratio(net, et: str, a, b, ratio: dict) -> np.ndarray:
    """f/f_nom of each branch's island: that of bus ``a`` unless an open switch separates
    the branch from ``a`` (then it hangs at, and is charged from, bus ``b``)."""
    sw = net.switch[(net.switch.et == et) & ~net.switch.closed.astype(bool)]
    cut = set(zip(sw.element, sw.bus, strict=True))
    return np.array(
        [
            ratio.get(tb if (i, fb) in cut else fb, 1.0)
            for i, fb, tb in zip(a.index, a.values, b.values, strict=True)
        ]
    )


def _scale_trafo(t, k, pairs, sn_mva) -> None:
    """Leakage reactance (each short-circuit voltage's reactive part) * k, magnetising
    susceptance (the reactive part of i0 beyond pfe) / k."""
    for vk, vkr in pairs:
        x = np.sqrt(t[vk] ** 2 - t[vkr] ** 2) * k
        t[vk] = np.sqrt(t[vkr] ** 2 + x**2)
    pfe = t.pfe_kw / 1e3
    b = np.sqrt(np.maximum((t.i0_percent / 100 * sn_mva) ** 2 - pfe**2, 0)) / k
    t["i0_percent"] = 100 * np.sqrt(b**2 + pfe**2) / sn_mva


def _scale_network(work, ratio: dict) -> None:
    """Reactances and susceptances of ``work`` scaled to each element's island frequency."""
    for table in ("xward", "ward", "dcline"):
        assert len(work[table]) == 0, f"frozen_resolve: {table} not supported"
    ln = work.line
    k = _branch_ratio(work, "l", ln.from_bus, ln.to_bus, ratio)
    ln["x_ohm_per_km"] = ln.x_ohm_per_km * _kfac(ln.x_ohm_per_km, k)
    ln["c_nf_per_km"] = ln.c_nf_per_km * k
    im = work.impedance
    k = np.array([ratio.get(b, 1.0) for b in im.from_bus])
    for col in ("xft_pu", "xtf_pu", "bf_pu", "bt_pu"):
        if col in im:
            im[col] = im[col] * _kfac(im[col], k)
    t = work.trafo
    k = _branch_ratio(work, "t", t.hv_bus, t.lv_bus, ratio)
    _scale_trafo(t, k, [("vk_percent", "vkr_percent")], t.sn_mva)
    t3 = work.trafo3w
    k = np.array([ratio.get(b, 1.0) for b in t3.hv_bus])
    pairs = [(f"vk_{w}_percent", f"vkr_{w}_percent") for w in ("hv", "mv", "lv")]
    _scale_trafo(t3, k, pairs, t3.sn_hv_mva)
    sh = work.shunt
    k = np.array([ratio.get(b, 1.0) for b in sh.bus])
    # q_mvar < 0 is a capacitor (B > 0): Q * k; a reactor (q > 0, B < 0): Q / k
    sh["q_mvar"] = sh.q_mvar * np.where(sh.q_mvar < 0, k, 1 / k)


def frozen_resolve(net, load_z_model: str = "admittance", trafo_model: str = "t"):
    """The solved ``net`` frozen into a plain pandapower net and re-solved by ``pp.runpp``.

    Returns ``(work, anchors)``: the solved pandapower net and {ext_grid index: (kind, index)}
    naming the element (``"droop"``, ``"gen"`` or ``"ext_grid"``) whose P/Q it reproduces.
    """
    ratio = bus_frequency_ratio(net)
    work = copy.deepcopy(net)
    _scale_network(work, ratio)
    p, q = load_draw(net, load_z_model)
    # loads of de-energised buses (NaN voltage) draw nothing
    work.load["p_mw"], work.load["q_mvar"] = np.nan_to_num(p), np.nan_to_num(q)
    work.load["scaling"] = 1.0
    for col in ("const_z_p_percent", "const_i_p_percent", "const_z_q_percent"):
        work.load[col] = 0.0
    work.load["const_i_q_percent"] = 0.0
    for key in ("droop", "load_dependency"):
        if key in work:
            del work[key]
    anchors = {int(i): ("ext_grid", int(i)) for i in work.ext_grid.index}
    held = {int(b) for b in work.ext_grid.bus[work.ext_grid.in_service.astype(bool)]}
    for g in net.gen.index[net.gen.in_service.astype(bool)]:
        b = int(net.gen.bus.at[g])
        if bool(net.gen.slack.at[g]):
            if b not in held:
                vm, va = net.res_bus.vm_pu.at[b], net.res_bus.va_degree.at[b]
                anchors[int(pp.create_ext_grid(work, b, vm_pu=vm, va_degree=va))] = ("gen", g)
                held.add(b)
            work.gen = work.gen.drop(g)
        else:  # a PV bus at its solved voltage (at a Q limit or not) and its given P
            work.gen.loc[g, "vm_pu"] = net.res_bus.vm_pu.at[b]
    graph = top.create_nxgraph(work, respect_switches=True, include_out_of_service=False)
    held_comps = [c for c in top.connected_components(graph) if c & held]
    units = net.droop[net.droop.in_service.astype(bool)]
    for d in units.index:
        b = int(units.bus.at[d])
        if np.isnan(net.res_droop.p_mw.at[d]):
            continue
        if not any(b in c for c in held_comps):
            e = pp.create_ext_grid(
                work, b, vm_pu=net.res_bus.vm_pu.at[b], va_degree=net.res_bus.va_degree.at[b]
            )
            anchors[int(e)] = ("droop", int(d))
            held_comps.append(next(c for c in top.connected_components(graph) if b in c))
            continue
        pp.create_sgen(
            work, b, p_mw=net.res_droop.p_mw.at[d], q_mvar=net.res_droop.q_mvar.at[d], name="unit"
        )
    # start from the droop solution: a heavily loaded net has a second, low-voltage power
    # flow solution, and the check is that the droop solution is one of the frozen net
    work.res_bus = net.res_bus.fillna({"vm_pu": 1.0, "va_degree": 0.0})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pp.runpp(
            work,
            init="results",
            tolerance_mva=1e-12,
            max_iteration=30,
            trafo_model=trafo_model,
            calculate_voltage_angles=True,
            numba=False,  # no JIT compilation per test process
        )
    return work, anchors


def bus_injection(work):
    """Complex power [MVA] each bus injects into the network, from pandapower's branch flows
    and its loads and shunts (generator sign: positive = into the network)."""
    s = np.zeros(len(work.bus), complex)
    pos = work.bus.index.get_indexer

    def add(buses, p, q, sign):
        np.add.at(s, pos(buses), sign * (np.nan_to_num(p) + 1j * np.nan_to_num(q)))

    add(work.line.from_bus, work.res_line.p_from_mw, work.res_line.q_from_mvar, 1)
    add(work.line.to_bus, work.res_line.p_to_mw, work.res_line.q_to_mvar, 1)
    add(work.trafo.hv_bus, work.res_trafo.p_hv_mw, work.res_trafo.q_hv_mvar, 1)
    add(work.trafo.lv_bus, work.res_trafo.p_lv_mw, work.res_trafo.q_lv_mvar, 1)
    for w in ("hv", "mv", "lv"):
        t3, r3 = work.trafo3w, work.res_trafo3w
        add(t3[f"{w}_bus"], r3[f"p_{w}_mw"], r3[f"q_{w}_mvar"], 1)
    add(work.impedance.from_bus, work.res_impedance.p_from_mw, work.res_impedance.q_from_mvar, 1)
    add(work.impedance.to_bus, work.res_impedance.p_to_mw, work.res_impedance.q_to_mvar, 1)
    add(work.load.bus, work.res_load.p_mw, work.res_load.q_mvar, 1)
    add(work.shunt.bus, work.res_shunt.p_mw, work.res_shunt.q_mvar, 1)
    other = work.sgen[work.sgen.name != "unit"]
    add(other.bus, work.res_sgen.p_mw[other.index], work.res_sgen.q_mvar[other.index], -1)
    return s


def _fused_group(net) -> dict:
    """{bus: representative bus} of the groups joined by closed bus-bus switches."""
    graph = top.create_nxgraph(
        net,
        include_lines=False,
        include_impedances=False,
        include_trafos=False,
        include_trafo3ws=False,
        include_out_of_service=True,
    )
    return {b: min(c) for c in top.connected_components(graph) for b in c}


def assert_frozen_resolve(net, tol: FrozenTol, load_z_model: str = "admittance", trafo_model="t"):
    """Re-solve ``net`` frozen (:func:`frozen_resolve`); assert the voltages, the anchors'
    P/Q, the loads' draw and every unit bus's balance. Returns the recovered injection
    [MVA] of each in-service droop unit (index of ``net.droop``; at buses with several units
    their ``res_droop`` split, checked in sum)."""
    work, anchors = frozen_resolve(net, load_z_model, trafo_model)
    vm, vm0 = work.res_bus.vm_pu.values, net.res_bus.vm_pu.values
    np.testing.assert_array_equal(np.isnan(vm), np.isnan(vm0), err_msg="energised buses")
    np.testing.assert_allclose(vm, vm0, rtol=0, atol=tol.vm_pu, err_msg="frozen |V|")
    np.testing.assert_allclose(
        work.res_bus.va_degree, net.res_bus.va_degree, rtol=0, atol=tol.va_deg
    )
    p, q = load_draw(net, load_z_model)
    on = ~np.isnan(p)  # energised loads; the others draw nothing
    assert (net.res_load.p_mw.values[~on] == 0).all()
    np.testing.assert_allclose(net.res_load.p_mw.values[on], p[on], atol=tol.pq_mva)
    np.testing.assert_allclose(net.res_load.q_mvar.values[on], q[on], atol=tol.pq_mva)
    inj = bus_injection(work)
    units = net.droop[net.droop.in_service.astype(bool) & net.res_droop.p_mw.notna()]
    s_unit = (net.res_droop.p_mw + 1j * net.res_droop.q_mvar)[units.index]
    pos = work.bus.index.get_indexer
    slack = work.ext_grid[work.ext_grid.in_service.astype(bool)]
    for e, (kind, idx) in anchors.items():
        if e not in slack.index:
            continue
        got = work.res_ext_grid.p_mw.at[e] + 1j * work.res_ext_grid.q_mvar.at[e]
        table = net[f"res_{kind}"]
        want = table.p_mw.at[idx] + 1j * table.q_mvar.at[idx]
        if kind != "droop":  # the ext_grid is no unit: out of the units' bus balance
            inj[pos([work.ext_grid.bus.at[e]])[0]] -= got
        # pandapower's res_gen carries float32 precision (pp.runpp itself): rel 1e-6 there
        limit = tol.pq_mva + (1e-6 * abs(want) if kind == "gen" else 0.0)
        assert abs(got - want) < limit, f"ext_grid {e} ({kind} {idx}): {got} vs {want}"
    per_bus = s_unit.groupby(units.bus).sum()
    expected = np.zeros(len(work.bus), complex)
    expected[pos(per_bus.index)] = per_bus.values
    # buses fused by closed bus-bus switches balance together
    group = pos([_fused_group(work)[b] for b in work.bus.index])
    live = ~np.isnan(vm)
    live[pos(work.gen.bus[work.gen.in_service.astype(bool)])] = False  # PV buses: Q free
    got_g, want_g = np.zeros(len(vm), complex), np.zeros(len(vm), complex)
    np.add.at(got_g, group[live], inj[live])
    np.add.at(want_g, group[live], expected[live])
    np.testing.assert_allclose(got_g, want_g, rtol=0, atol=tol.pq_mva, err_msg="balance")
    recovered = s_unit.copy()
    single = units.bus.map(units.bus.value_counts()) == 1
    recovered[single] = inj[pos(units.bus[single])]
    return recovered


def _unit_state(net, d, s_t, ratio):
    """(internal S [MVA], |E| [pu]) of unit ``d`` from its terminal injection ``s_t``: the
    test's own virtual impedance, z_v = (r + j x k) sn / vn^2."""
    b = int(net.droop.bus.at[d])
    v_t = net.res_bus.vm_pu.at[b] * np.exp(1j * np.deg2rad(net.res_bus.va_degree.at[b]))
    r, x = (
        np.nan_to_num(float(net.droop[c].at[d])) if c in net.droop else 0.0
        for c in ("r_virtual_ohm", "x_virtual_ohm")
    )
    if r == 0 and x == 0:
        return s_t, abs(v_t)
    z = (r + 1j * x * ratio) * net.sn_mva / net.bus.vn_kv.at[b] ** 2
    i = np.conj(s_t / net.sn_mva / v_t)
    e = v_t + z * i
    return e * np.conj(i) * net.sn_mva, abs(e)


def _limits(net, d):
    def col(c, default):
        v = net.droop[c].at[d] if c in net.droop else np.nan
        return default if np.isnan(v) else float(v)

    return (
        col("p_min_mw", -np.inf),
        col("p_max_mw", np.inf),
        col("q_min_mvar", -np.inf),
        col("q_max_mvar", np.inf),
        col("sn_mva", np.inf),
    )


def assert_droop_laws(net, injections, tol: FrozenTol):
    """Every unit's law (README: limits, isochronous, voltage-holding, virtual impedance,
    secondary control, grid-connected) on the ``injections`` [MVA] the caller recovered."""
    ratio = bus_frequency_ratio(net)
    dr = net.droop
    shifts = {}
    for d, s_t in injections.items():
        isl = int(net.res_droop.island.at[d])
        f = float(net.res_island.f_hz.at[isl])
        s_int, e = _unit_state(net, d, s_t, ratio[int(dr.bus.at[d])])
        p, q = s_int.real, s_int.imag
        p_lo, p_hi, q_min, q_max, sn = _limits(net, d)
        q0 = max(q_min, -q_max, 0.0)
        room = np.sqrt(max(sn**2 - q0**2, 0)) if np.isfinite(sn) else np.inf
        p_lo, p_hi = max(p_lo, -room), min(p_hi, room)
        mp = float(dr.mp_hz_per_mw.at[d])
        f_ref, p_ref = float(dr.f_ref_hz.at[d]), float(dr.p_ref_mw.at[d])
        grid = bool(net.res_island.grid_connected.at[isl])
        where = f"droop {d}"
        at_lo, at_hi = abs(p - p_lo) < tol.law_mva, abs(p - p_hi) < tol.law_mva
        assert p_lo - tol.law_mva <= p <= p_hi + tol.law_mva, f"{where}: P {p} outside limits"
        target = net.res_island.f_target_hz.at[isl]
        if grid:
            assert abs(f - net.f_hz) < tol.law_f_hz
            law = p_ref if mp == 0 else p_ref + (f_ref - f) / mp
            assert abs(p - np.clip(law, p_lo, p_hi)) < tol.law_mva, f"{where}: P law (grid)"
        elif mp == 0:
            if not (at_lo or at_hi):
                assert abs(f - f_ref) < tol.law_f_hz, f"{where}: isochronous f {f} vs {f_ref}"
            else:
                assert (f <= f_ref + tol.law_f_hz) if at_hi else (f >= f_ref - tol.law_f_hz), where
        elif np.isfinite(target):
            w = dr.participation.at[d] if "participation" in dr else np.nan
            w = 1 / mp if np.isnan(w) else float(w)
            primary = p_ref + (f_ref - f) / mp
            shifts.setdefault(isl, []).append((w, p - primary, at_lo, at_hi))
        else:
            law = p_ref + (f_ref - f) / mp
            assert abs(p - np.clip(law, p_lo, p_hi)) < tol.law_mva, f"{where}: P {p} vs law {law}"
        _assert_q_law(dr, d, (p, q, e), (q_min, q_max, sn), tol)
    for isl, rows in shifts.items():
        _assert_secondary_shares(net, isl, np.array(rows, float), tol)


def _assert_q_law(dr, d, state, limits, tol: FrozenTol):
    """Q = clip(Q_law(|E|), q_lo(P), q_hi(P)); the rating's room sqrt(sn^2 - P^2) taken at
    P -+ tol.law_mva (the square root turns a tiny P error into a large room error near sn)."""
    (p, q, e), (q_min, q_max, sn) = state, limits
    wide, narrow = (
        np.sqrt(max(sn**2 - (abs(p) + dp) ** 2, 0)) if np.isfinite(sn) else np.inf
        for dp in (-tol.law_mva, tol.law_mva)
    )
    where = f"droop {d}"
    assert max(q_min, -wide) - tol.law_mva <= q <= min(q_max, wide) + tol.law_mva, f"{where}: Q {q}"
    at_qlo = q <= max(q_min, -narrow) + tol.law_mva
    at_qhi = q >= min(q_max, narrow) - tol.law_mva
    nq, vm_ref = float(dr.nq_pu_per_mvar.at[d]), float(dr.vm_ref_pu.at[d])
    if nq == 0:
        assert at_qlo or at_qhi or abs(e - vm_ref) < tol.law_mva, f"{where}: |E| {e} vs {vm_ref}"
        return
    law = float(dr.q_ref_mvar.at[d]) + (vm_ref - e) / nq
    ok = abs(q - law) < tol.law_mva or (at_qhi and law > q) or (at_qlo and law < q)
    assert ok, f"{where}: Q {q} vs law {law}"


def _assert_secondary_shares(net, isl, rows, tol: FrozenTol):
    """Secondary control: the units on their laws share one signal s by participation
    (P - P_primary = alpha s), the limited ones have theirs asking beyond the limit, and a
    restored island sits at its target."""
    w, dp, lo, hi = rows.T
    alpha = w / w.sum()
    free = (lo == 0) & (hi == 0)
    if free.any():
        s = dp[free].sum() / alpha[free].sum()
        np.testing.assert_allclose(dp[free], alpha[free] * s, atol=tol.law_mva)
        assert np.all(alpha[hi == 1] * s >= dp[hi == 1] - tol.law_mva)
        assert np.all(alpha[lo == 1] * s <= dp[lo == 1] + tol.law_mva)
    f, target = net.res_island.f_hz.at[isl], net.res_island.f_target_hz.at[isl]
    if bool(net.res_island.restored.at[isl]):
        assert abs(f - target) < tol.law_f_hz, f"island {isl}: f {f} vs target {target}"
    else:
        assert not free.any() or abs(f - target) > tol.law_f_hz


def assert_reference(
    net,
    algorithm: str = "newton",
    load_z_model: str = "admittance",
    trafo_model: str = "t",
    tol: FrozenTol | None = None,
):
    """The frozen re-solve and the droop laws on its recovered injections, at the
    ``FROZEN_TOL`` of the ``algorithm`` that solved ``net``."""
    assert net.converged
    if tol is None:
        tol = FROZEN_TOL[algorithm]
        history = net.get("res_droop_history")
        if algorithm == "newton" and history is not None and len(history):
            # measured at SOLVE_TOL_MVA; a solve stopped at a larger residual (e.g. the
            # default 1e-8) carries proportionally more noise
            scale = max(1.0, float(history.max_mismatch_mva.iloc[-1]) / SOLVE_TOL_MVA)
            tol = FrozenTol(*(scale * v for v in astuple(tol)))
    injections = assert_frozen_resolve(net, tol, load_z_model, trafo_model)
    assert_droop_laws(net, injections, tol)


def assert_algorithms_agree(newton, nested):
    """The one "both algorithms agree" check: f, every |V| and angle, unit P/Q, gens and
    ext_grids, to the AGREE_* tolerances."""
    np.testing.assert_allclose(
        nested.res_island.f_hz, newton.res_island.f_hz, rtol=0, atol=AGREE_F_HZ
    )
    np.testing.assert_allclose(nested.res_bus.vm_pu, newton.res_bus.vm_pu, atol=AGREE_VM_PU)
    np.testing.assert_allclose(
        nested.res_bus.va_degree, newton.res_bus.va_degree, rtol=0, atol=AGREE_VA_DEG
    )
    for table in ("res_droop", "res_gen", "res_ext_grid"):
        for col in ("p_mw", "q_mvar"):
            if table in newton and len(newton[table]):
                np.testing.assert_allclose(
                    nested[table][col], newton[table][col], rtol=0, atol=AGREE_PQ_MVA
                )


def solve_step(net, profiles: dict, step, **kwargs):
    """An independent cold runpp_droop of one step of a batch's ``profiles`` (a deepcopy)."""
    one = copy.deepcopy(net)
    for key, df in profiles.items():
        table, column = key.split(".")
        one[table].loc[df.columns, column] = df.loc[step].values
    ppi.runpp_droop(one, **kwargs)
    return one


def control_load_p(net, profile: np.ndarray) -> pd.DataFrame:
    """A ConstControl that scales every load's p_mw by ``profile`` (one factor per time
    step, DFData); returns the profile of p_mw [MW] (steps x loads)."""
    from pandapower.control import ConstControl
    from pandapower.timeseries import DFData

    p = pd.DataFrame(np.outer(profile, net.load.p_mw.values), columns=net.load.index)
    ConstControl(
        net,
        "load",
        "p_mw",
        element_index=net.load.index,
        data_source=DFData(p),
        profile_name=list(net.load.index),
    )
    return p
