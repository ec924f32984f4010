"""Networks for the nested-method tests: case33bw islanded, a 38-bus Baran-Wu microgrid and
a seeded generator of random islands (radial and meshed LV/MV, 1-8 units, limits,
dependent loads, several islands)."""

from __future__ import annotations

import copy
import functools

import numpy as np
import pandapower as pp
import pandapower.networks as pn
from helpers import empty_network

import pp_islanded as ppi

#: Units of the islanded case33bw (issue 10): buses and rating [MVA].
CASE33_UNITS = (17, 21, 24, 32)
CASE33_RATING_MVA = 1.5


@functools.cache
def _case33bw() -> pp.pandapowerNet:
    return pn.case33bw()  # about 0.8-1.2 s; every caller gets a deep copy


def case33bw() -> pp.pandapowerNet:
    """A fresh copy of MATPOWER's case33bw (``pandapower.networks.case33bw``)."""
    return copy.deepcopy(_case33bw())


def case33bw_island() -> pp.pandapowerNet:
    """MATPOWER's case33bw cut from its grid (ext_grid out of service) with four droop units
    at buses 17, 21, 24, 32 (1.5 MVA each, mp = 1 % of f_nom per rating, nq = 5 % per
    rating)."""
    net = case33bw()
    net.ext_grid["in_service"] = False
    f_nom = float(net.f_hz)
    for b in CASE33_UNITS:
        ppi.create_droop(
            net,
            b,
            mp_hz_per_mw=0.01 * f_nom / CASE33_RATING_MVA,
            nq_pu_per_mvar=0.05 / CASE33_RATING_MVA,
        )
    return net


def baran_wu_38_microgrid() -> pp.pandapowerNet:
    """A 38-bus 12.66 kV microgrid: the Baran-Wu feeder (case33bw, cut from its grid) plus
    five units, each on a new bus behind a short line (33 + 5 buses); exponential voltage-
    and frequency-dependent loads on every load; one unit (the one at bus 17) held at a
    reactive limit."""
    net = case33bw()
    net.ext_grid["in_service"] = False
    f_nom = float(net.f_hz)
    units = {17: 1.0, 21: 1.2, 24: 1.5, 29: 1.0, 32: 1.2}  # feeder bus: rating [MVA]
    for i, (b, sn) in enumerate(units.items()):
        nb = pp.create_bus(net, vn_kv=12.66, name=f"DG{i + 1}")
        pp.create_line_from_parameters(
            net,
            b,
            nb,
            length_km=0.2,
            r_ohm_per_km=0.3,
            x_ohm_per_km=0.35,
            c_nf_per_km=10.0,
            max_i_ka=0.5,
        )
        ppi.create_droop(
            net,
            nb,
            mp_hz_per_mw=0.01 * f_nom / sn,
            nq_pu_per_mvar=0.05 / sn,
            q_max_mvar=0.2 if b == 17 else None,
        )
    ppi.create_load_dependencies(
        net, net.load.index, vm_exponent_p=1.38, vm_exponent_q=3.22, kpf=1.0, kqf=-1.0
    )
    return net


def _feeder(net, rng, vn_kv: float, n: int, mv: bool) -> list[int]:
    """A radial feeder of n buses plus 0-3 meshing lines; returns its buses."""
    buses = [pp.create_bus(net, vn_kv) for _ in range(n)]
    edges = [(int(rng.integers(0, i)), i) for i in range(1, n)]
    edges += [tuple(sorted(rng.choice(n, 2, replace=False))) for _ in range(rng.integers(0, 4))]
    for a, b in edges:
        pp.create_line_from_parameters(
            net,
            buses[a],
            buses[b],
            length_km=float(rng.uniform(0.2, 2.0) if mv else rng.uniform(0.01, 0.1)),
            r_ohm_per_km=float(rng.uniform(0.1, 0.6) if mv else rng.uniform(0.05, 1.0)),
            x_ohm_per_km=float(rng.uniform(0.1, 0.4)),
            c_nf_per_km=float(rng.uniform(0.0, 300.0)),
            max_i_ka=0.4,
        )
    return buses


def _island(net, rng, k: int, options: dict) -> None:
    """One island: LV (0.4 kV) or MV (20 kV, sometimes an LV part behind a transformer)."""
    mv = bool(rng.random() < 0.4)
    n = int(rng.integers(4, 25))
    buses = _feeder(net, rng, 20.0 if mv else 0.4, n, mv)
    scale = 1.0 if mv else 0.05  # MW per unit, roughly
    if mv and rng.random() < 0.5:  # an LV part behind a 20/0.4 kV transformer
        lv = _feeder(net, rng, 0.4, int(rng.integers(2, 8)), False)
        pp.create_transformer_from_parameters(
            net,
            buses[int(rng.integers(0, n))],
            lv[0],
            sn_mva=0.63,
            vn_hv_kv=20.0,
            vn_lv_kv=0.4,
            vkr_percent=1.0,
            vk_percent=4.0,
            pfe_kw=1.0,
            i0_percent=0.3,
        )
        buses += lv
    n_units = int(rng.integers(1, min(8, len(buses) - 1) + 1))
    unit_buses = rng.choice(buses, n_units, replace=False)
    rating = scale * rng.uniform(0.5, 2.0, n_units)
    mp = 0.01 * 50.0 / rating * rng.uniform(0.5, 2.0, n_units)
    nq = 0.05 / rating * rng.uniform(0.5, 2.0, n_units)
    load_buses = rng.choice(buses, int(rng.integers(1, len(buses) + 1)), replace=True)
    p = rng.uniform(0.0, 1.0, len(load_buses))
    p *= rng.uniform(0.1, 0.5) * rating.sum() / p.sum()
    pf = rng.uniform(0.9, 1.0, len(load_buses))
    loads = pp.create_loads(net, load_buses, p_mw=p, q_mvar=p * np.tan(np.arccos(pf)))
    q_max = np.where(rng.random(n_units) < options["q_limit"], 0.25 * rating, np.nan)
    p_max = np.where(rng.random(n_units) < options["p_limit"], 0.6 * rating, np.nan)
    ppi.create_droops(
        net,
        unit_buses,
        mp_hz_per_mw=mp,
        nq_pu_per_mvar=nq,
        f_ref_hz=rng.uniform(50.2, 50.8, n_units),
        vm_ref_pu=rng.uniform(1.0, 1.03, n_units),
        q_max_mvar=q_max,
        p_max_mw=p_max,
    )
    if rng.random() < options["dependent"]:
        dep = rng.choice(loads, max(1, len(loads) // 2), replace=False)
        ppi.create_load_dependencies(
            net,
            dep,
            vm_exponent_p=float(rng.uniform(0, 2)),
            vm_exponent_q=float(rng.uniform(0, 3)),
            kpf=float(rng.uniform(0, 2)),
            kqf=float(rng.uniform(-1, 1)),
        )


def random_island_net(seed: int) -> pp.pandapowerNet:
    """A random net of 1-3 islands (seeded): radial or meshed LV/MV feeders, 1-8 droop
    units per island, P and Q limits on some units, dependent loads in some islands."""
    rng = np.random.default_rng(seed)
    net = empty_network(sn_mva=1.0, f_hz=50.0)
    options = {"q_limit": 0.2, "p_limit": 0.1, "dependent": 0.3}
    for k in range(int(rng.choice([1, 1, 2, 3]))):
        _island(net, rng, k, options)
    return net
