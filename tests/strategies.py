"""Hypothesis strategies for the property tests: random islanded (and grid-connected) nets.

``islanded_cases()`` draws ``(net, options)``: 1-2 LV islands (0.4 kV, radial or meshed,
line charging, sometimes behind a 20/0.4 kV transformer and with a capacitor bank), at 50 or
60 Hz, with droop units that may carry P/Q/S limits, be isochronous or voltage-holding,
sit behind a virtual impedance, ZIP and voltage/frequency-dependent loads (negative
exponents too), the series R-L load model and secondary control. Every island keeps one
unlimited drooping unit and the load stays far below the feeder's loadability, so every draw
has a solution (a failed solve is a test failure).
``nested=True`` keeps to what the nested algorithm accepts (at most one voltage-holding unit
per island, no Q limits on it).
"""

from __future__ import annotations

import copy
import functools

import numpy as np
import pandapower as pp
from hypothesis import strategies as st

import pp_islanded as ppi


@functools.cache
def _empty() -> pp.pandapowerNet:
    return pp.create_empty_network(sn_mva=1.0)


def empty_network(f_hz: float) -> pp.pandapowerNet:
    """A copy of one cached empty net (``pp.create_empty_network`` costs ~0.2-1 s)."""
    net = copy.deepcopy(_empty())
    net.f_hz = f_hz
    return net


def _feeder(net, rng, n: int, lossless: bool, with_trafo: bool) -> list[int]:
    """Buses of one radial-or-meshed LV feeder; with a 20 kV root behind a transformer."""
    vn = np.full(n, 0.4)
    vn[0] = 20.0 if with_trafo else 0.4
    buses = list(pp.create_buses(net, n, vn))
    edges = [(int(rng.integers(0, i)), i) for i in range(1, n)]
    if with_trafo:  # the 20 kV root feeds bus 1 only: the feeder stays one island
        edges = [(max(a, 1) if i > 1 else a, i) for a, i in edges]
    edges += [tuple(sorted(rng.choice(n, 2, replace=False))) for _ in range(rng.integers(0, 3))]
    if with_trafo:
        pp.create_transformer_from_parameters(
            net, buses[0], buses[1], sn_mva=0.4, vn_hv_kv=20.0, vn_lv_kv=0.4,
            vkr_percent=1.0, vk_percent=4.0, pfe_kw=0.6, i0_percent=0.3,
        )  # fmt: skip
        edges = [e for e in edges if 0 not in e]
    m = len(edges)
    pp.create_lines_from_parameters(
        net, [buses[a] for a, _ in edges], [buses[b] for _, b in edges],
        length_km=rng.uniform(0.01, 0.3, m),
        r_ohm_per_km=np.zeros(m) if lossless else rng.uniform(0.05, 1.0, m),
        x_ohm_per_km=rng.uniform(0.05, 0.4, m),
        c_nf_per_km=np.zeros(m) if lossless else rng.uniform(0.0, 300.0, m),
        max_i_ka=np.full(m, 0.3),
    )  # fmt: skip
    return buses


def _loadability_mw(net, buses) -> float:
    """A load [MW] every bus of the feeder can carry with a wide margin: a fifth of
    V^2 / Z, with Z the sum of the |z| of the feeder's lines and the largest virtual
    reactance (an upper bound of any path's impedance; V = 0.4 kV). The nose of a radial
    feeder lies at V^2 / (2 |Z_path|), so the draws stay well inside the region where a
    power flow solution exists (seed 12498 drew 150 kW on a 0.4 kV feeder of 1.4 ohm, past
    its nose: no solver can converge there)."""
    line = net.line[net.line.from_bus.isin(buses)]
    z = float((line.length_km * np.hypot(line.r_ohm_per_km, line.x_ohm_per_km)).sum())
    droop = net.droop[net.droop.bus.isin(buses)]
    if "x_virtual_ohm" in droop:
        z += float(np.nan_to_num(droop.x_virtual_ohm.values.astype(float)).max(initial=0.0))
    return 0.2 * 0.4**2 / max(z, 1e-6)


def _units(net, rng, buses, f_nom, features: bool, nested: bool, lossless: bool):
    """Droop units of one island; returns their 1/mp sum [MW/Hz] for the load sizing.
    With ``features`` the units after the first may carry limits and virtual impedances,
    the second may hold its voltage (nq = 0), the third be isochronous (mp = 0)."""
    cand = np.array(buses[1:])
    m = int(rng.integers(1, min(6, len(cand)) + 1))
    mp = rng.uniform(20.0, 100.0, m)
    nq = rng.uniform(1.0, 10.0, m)
    f_ref = f_nom + (np.full(m, 0.5) if lossless else rng.uniform(0.5, 1.0, m))
    extra = {}
    if features:
        share = 1.0 / mp  # MW per Hz of frequency drop

        def maybe(prob, values):
            hit = rng.random(m) < prob
            hit[0] = False  # the first unit stays an unlimited droop unit
            return np.where(hit, values, np.nan)

        extra["p_max_mw"] = maybe(0.3, share * rng.uniform(0.2, 1.5, m))
        extra["q_max_mvar"] = maybe(0.2, share * rng.uniform(0.05, 0.5, m))
        extra["sn_mva"] = maybe(0.15, share * rng.uniform(0.8, 1.6, m))
        extra["x_virtual_ohm"] = maybe(0.3, rng.uniform(0.02, 0.2, m))
        extra["r_virtual_ohm"] = np.where(np.isnan(extra["x_virtual_ohm"]), np.nan, 0.03)
        if m > 1 and rng.random() < 0.3:
            nq[1] = 0.0
            if nested:
                extra["q_max_mvar"][1] = extra["sn_mva"][1] = np.nan
        if m > 2 and rng.random() < 0.25:
            mp[2], f_ref[2] = 0.0, f_nom + rng.uniform(-0.3, 0.3)
    ppi.create_droops(
        net, rng.choice(cand, m, replace=False), mp_hz_per_mw=mp, nq_pu_per_mvar=nq,
        f_ref_hz=f_ref, vm_ref_pu=1.0 if lossless else rng.uniform(1.0, 1.04, m), **extra,
    )  # fmt: skip
    return np.sum(1 / mp[mp > 0])


def _loads(net, rng, buses, p_total, features: bool, zip_loads: bool):
    at = rng.choice(np.array(buses[1:]), int(rng.integers(1, len(buses))), replace=True)
    m = len(at)
    p = rng.uniform(0.0, 1.0, m)
    p *= p_total / p.sum()
    q = p * np.tan(np.arccos(rng.uniform(0.9, 1.0, m)))
    zipped = rng.random(m) < (0.3 if zip_loads else 0.0)
    zp = np.where(zipped, rng.uniform(0, 100, m), 0.0)
    ip = np.where(zipped, rng.uniform(0, 1, m) * (100 - zp), 0.0)
    zq = np.where(zipped, rng.uniform(0, 100, m), 0.0)
    loads = pp.create_loads(
        net, at, p_mw=p, q_mvar=q, const_z_p_percent=zp, const_i_p_percent=ip,
        const_z_q_percent=zq, const_i_q_percent=np.zeros(m),
    )  # fmt: skip
    dep = rng.random(m) < (0.25 if features else 0.0)
    k = int(dep.sum())
    if k:
        ppi.create_load_dependencies(
            net, np.asarray(loads)[dep], vm_exponent_p=rng.uniform(-1.0, 2.5, k),
            vm_exponent_q=rng.uniform(-1.0, 2.5, k), kpf=rng.uniform(-1.0, 3.0, k),
            kqf=rng.uniform(-2.0, 2.0, k),
        )  # fmt: skip


def random_case(
    seed: int,
    features: bool = True,
    nested: bool = False,
    lossless: bool = False,
    zip_loads: bool = True,
    max_buses: int = 20,
    secondary: bool | None = None,
):
    """``(net, runpp_droop options)`` of the random net number ``seed`` (module docstring);
    a failing draw is reproduced by its seed alone."""
    rng = np.random.default_rng(seed)
    f_nom = float(rng.choice([50.0, 60.0]))
    net = empty_network(f_nom)
    n_islands = int(rng.integers(1, 3)) if features else 1
    drop = rng.uniform(0.1, 1.5)
    islands = []
    for k in range(n_islands):
        n = int(rng.integers(4, max_buses + 1))
        with_trafo = not lossless and k == 0 and rng.random() < 0.5
        buses = _feeder(net, rng, n, lossless, with_trafo)
        inv_mp = _units(net, rng, buses, f_nom, features, nested, lossless)
        _loads(net, rng, buses, min(drop * inv_mp, _loadability_mw(net, buses)), features,
               zip_loads)  # fmt: skip
        if features and not lossless and rng.random() < 0.3:
            pp.create_shunt(net, int(rng.choice(buses[1:])), q_mvar=-float(rng.uniform(1e-3, 0.02)))
        islands.append(buses)
    if len(islands) == 2:  # joined by a line behind an open switch
        tie = pp.create_line_from_parameters(
            net, islands[0][-1], islands[1][-1], 0.05, 0.2, 0.08, 100.0, 0.3
        )
        pp.create_switch(net, islands[0][-1], tie, et="l", closed=False)
    options = {}
    if features:
        options["load_z_model"] = str(rng.choice(["admittance", "series_rl"]))
        use_secondary = rng.random() < 0.3 if secondary is None else secondary
        if use_secondary and (net.droop.mp_hz_per_mw > 0).all():
            options["secondary"] = "frequency"
            options["secondary_f_hz"] = f_nom + float(rng.uniform(-0.1, 0.1))
            if rng.random() < 0.5:
                net.droop["participation"] = rng.uniform(0.1, 2.0, len(net.droop))
    return net, options


def islanded_cases(**kwargs):
    """Strategy of :func:`random_case` draws (hypothesis draws the seed)."""
    return st.builds(lambda seed: random_case(seed, **kwargs), st.integers(0, 2**32 - 1))


def _mv_island(net, rng, f_nom: float) -> None:
    """One MV island for :func:`random_mv_case`: a 20 kV feeder (radial or meshed), often
    with a weak LV part behind a 0.63 MVA 20/0.4 kV transformer, units on both levels, loads
    below a fifth of each level's loadability."""
    n = int(rng.integers(4, 16))
    mv = list(pp.create_buses(net, n, 20.0))
    edges = [(int(rng.integers(0, i)), i) for i in range(1, n)]
    edges += [tuple(sorted(rng.choice(n, 2, replace=False))) for _ in range(rng.integers(0, 3))]
    m = len(edges)
    km, r, x = rng.uniform(0.2, 2.0, m), rng.uniform(0.1, 0.6, m), rng.uniform(0.1, 0.4, m)
    pp.create_lines_from_parameters(
        net, [mv[a] for a, _ in edges], [mv[b] for _, b in edges], length_km=km,
        r_ohm_per_km=r, x_ohm_per_km=x, c_nf_per_km=rng.uniform(0.0, 300.0, m),
        max_i_ka=np.full(m, 0.4),
    )  # fmt: skip
    z_mv = float(np.sum(km * np.hypot(r, x)))
    p_mv = 0.2 * 20.0**2 / z_mv  # [MW] a fifth of V^2 / Z over all MV lines
    lv: list[int] = []
    p_lv = 0.0
    if rng.random() < 0.6:
        k = int(rng.integers(2, 7))
        lv = list(pp.create_buses(net, k, 0.4))
        vk = float(rng.uniform(4.0, 6.0))
        pp.create_transformer_from_parameters(
            net, mv[int(rng.integers(0, n))], lv[0], sn_mva=0.63, vn_hv_kv=20.0, vn_lv_kv=0.4,
            vkr_percent=1.0, vk_percent=vk, pfe_kw=1.0, i0_percent=0.3,
        )  # fmt: skip
        e = [(int(rng.integers(0, i)), i) for i in range(1, k)]
        km_l, r_l = rng.uniform(0.01, 0.1, len(e)), rng.uniform(0.05, 1.0, len(e))
        x_l = rng.uniform(0.05, 0.3, len(e))
        if e:
            pp.create_lines_from_parameters(
                net, [lv[a] for a, _ in e], [lv[b] for _, b in e], length_km=km_l,
                r_ohm_per_km=r_l, x_ohm_per_km=x_l, c_nf_per_km=np.zeros(len(e)),
                max_i_ka=np.full(len(e), 0.3),
            )  # fmt: skip
        z_lv = vk / 100.0 * 0.4**2 / 0.63 + float(np.sum(km_l * np.hypot(r_l, x_l)))
        p_lv = min(0.2 * 0.4**2 / z_lv, 0.5)
    buses = mv + lv
    n_units = int(rng.integers(1, min(6, len(buses) - 1) + 1))
    at = rng.choice(buses, n_units, replace=False)
    at[0] = mv[int(rng.integers(0, n))]  # the first (unlimited) unit on the MV feeder
    rating = np.where(
        np.isin(at, lv), rng.uniform(0.05, 0.3, n_units), rng.uniform(0.5, 2.0, n_units)
    )
    on_lv = np.isin(at, lv)
    if on_lv.any() and rating[on_lv].sum() > 0.3 * p_lv:  # their export fits the LV part too
        rating[on_lv] *= 0.3 * p_lv / rating[on_lv].sum()
    limited = rng.random(n_units) < 0.25
    limited[0] = False
    ppi.create_droops(
        net, at, mp_hz_per_mw=0.01 * f_nom / rating * rng.uniform(0.5, 2.0, n_units),
        nq_pu_per_mvar=0.05 / rating * rng.uniform(0.5, 2.0, n_units),
        f_ref_hz=f_nom + rng.uniform(0.2, 0.8, n_units),
        vm_ref_pu=rng.uniform(1.0, 1.03, n_units),
        q_max_mvar=np.where(limited, 0.3 * rating, np.nan),
        p_max_mw=np.where(limited & (rng.random(n_units) < 0.5), 0.8 * rating, np.nan),
    )  # fmt: skip
    loads = []
    for level, p_cap in ((mv, min(p_mv, 0.5 * rating.sum())), (lv, p_lv)):
        if not level:
            continue
        where = rng.choice(level, int(rng.integers(1, len(level) + 1)), replace=True)
        p = rng.uniform(0.0, 1.0, len(where))
        p *= rng.uniform(0.2, 1.0) * p_cap / p.sum()
        q = p * np.tan(np.arccos(rng.uniform(0.9, 1.0, len(where))))
        loads += list(pp.create_loads(net, where, p_mw=p, q_mvar=q))
    if rng.random() < 0.3:
        dep = rng.choice(loads, max(1, len(loads) // 2), replace=False)
        ppi.create_load_dependencies(
            net, dep, vm_exponent_p=float(rng.uniform(0, 2)),
            vm_exponent_q=float(rng.uniform(0, 3)), kpf=float(rng.uniform(0, 2)),
            kqf=float(rng.uniform(-1, 1)),
        )  # fmt: skip


def random_mv_case(seed: int):
    """``(net, {})``: 1-2 MV islands (20 kV feeders, radial or meshed, line charging), most
    with a weak LV part behind a 0.63 MVA transformer, 1-6 units per island on both levels,
    Q and P limits on some, dependent loads in some islands (the nested method's hard
    cases: the LV part's units carry its reactive demand). Every draw is solvable (loads
    below a fifth of each level's loadability); reproduced by its seed alone."""
    rng = np.random.default_rng(seed)
    f_nom = float(rng.choice([50.0, 60.0]))
    net = empty_network(f_nom)
    for _ in range(int(rng.integers(1, 3))):
        _mv_island(net, rng, f_nom)
    return net, {}


def mv_islanded_cases():
    """Strategy of :func:`random_mv_case` draws (hypothesis draws the seed)."""
    return st.builds(random_mv_case, st.integers(0, 2**32 - 1))
