"""Property-based tests over random islanded networks (hypothesis).

Profiles (registered in conftest.py): the default ``ci`` keeps the run short;
``HYPOTHESIS_PROFILE=thorough`` draws many more cases for local use.
"""

from __future__ import annotations

import copy
import os
import warnings

import numpy as np
import pandapower as pp
import pytest
from conftest import input_tables_json
from hypothesis import given, settings
from hypothesis import strategies as st

import pp_islanded as ppi


@st.composite
def islanded_nets(draw, lossless: bool = False, zip_loads: bool = True, max_buses: int = 60):
    """A random LV island (0.4 kV), radial or meshed, 5..60 buses, sometimes fed through a
    20/0.4 kV transformer from an MV bus, with 1..8 droop units."""
    n = draw(st.integers(5, max_buses))
    net = pp.create_empty_network(sn_mva=1.0, f_hz=50.0)
    with_trafo = not lossless and draw(st.booleans())
    buses = [pp.create_bus(net, 20.0 if (with_trafo and i == 0) else 0.4) for i in range(n)]
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    edges = [(int(rng.integers(0, i)), i) for i in range(1, n)]
    edges += [
        tuple(sorted(rng.choice(n, 2, replace=False))) for _ in range(draw(st.integers(0, 3)))
    ]
    for a, b in edges:
        if with_trafo and 0 in (a, b):
            if (a, b) != edges[0]:
                continue
            pp.create_transformer_from_parameters(
                net,
                buses[0],
                buses[b if a == 0 else a],
                sn_mva=0.4,
                vn_hv_kv=20.0,
                vn_lv_kv=0.4,
                vkr_percent=1.0,
                vk_percent=4.0,
                pfe_kw=0.6,
                i0_percent=0.3,
            )
            continue
        pp.create_line_from_parameters(
            net,
            buses[a],
            buses[b],
            length_km=float(rng.uniform(0.01, 0.3)),
            r_ohm_per_km=0.0 if lossless else float(rng.uniform(0.05, 1.0)),
            x_ohm_per_km=float(rng.uniform(0.05, 0.4)),
            c_nf_per_km=float(rng.uniform(0.0, 300.0)),
            max_i_ka=0.3,
        )
    n_units = draw(st.integers(1, min(8, n - 1)))
    unit_buses = rng.choice(np.arange(1, n), n_units, replace=False)
    mp = rng.uniform(20.0, 100.0, n_units)
    ppi.create_droops(
        net,
        unit_buses,
        mp_hz_per_mw=mp,
        nq_pu_per_mvar=rng.uniform(1.0, 10.0, n_units),
        f_ref_hz=50.5 if lossless else rng.uniform(50.5, 51.0, n_units),
        vm_ref_pu=1.0 if lossless else rng.uniform(1.0, 1.04, n_units),
    )
    load_buses = rng.choice(np.arange(1, n), int(rng.integers(1, n)), replace=True)
    p = rng.uniform(0.0, 1.0, len(load_buses))
    # total load: a frequency drop of 0.1..1.5 Hz at lossless sharing
    p *= draw(st.floats(0.1, 1.5)) * np.sum(1 / mp) / p.sum()
    pf = rng.uniform(0.9, 1.0, len(load_buses))
    for bus, pl, f in zip(load_buses, p, pf, strict=True):
        zip_kw = {}
        if zip_loads and rng.random() < 0.3:
            zip_kw = {
                "const_z_p_percent": float(rng.uniform(0, 100)),
                "const_i_q_percent": float(rng.uniform(0, 100)),
            }
        pp.create_load(
            net, buses[bus], p_mw=float(pl), q_mvar=float(pl * np.tan(np.arccos(f))), **zip_kw
        )
    return net


def solve_or_check_failure(net):
    """Solve; on failure assert the documented exception and an unchanged net."""
    before = input_tables_json(net)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ppi.runpp_droop(net)
    except ppi.IslandedNotConverged:
        assert not net.converged
        assert input_tables_json(net) == before
        return False
    assert input_tables_json(net) == before
    return True


@given(islanded_nets())
def test_balances_and_droop_laws_hold(net):
    if not solve_or_check_failure(net):
        return
    d, r = net.droop, net.res_droop
    f = net.res_island.f_hz.values[r.island.values]
    np.testing.assert_allclose(f, d.f_ref_hz - d.mp_hz_per_mw * (r.p_mw - d.p_ref_mw), atol=1e-8)
    np.testing.assert_allclose(
        r.vm_pu, d.vm_ref_pu - d.nq_pu_per_mvar * (r.q_mvar - d.q_ref_mvar), atol=1e-8
    )
    # every bus balances: S = V conj(Y(f) V) against the res_bus consumption
    ppc = net._ppc
    V = ppc["bus"][:, 7] * np.exp(1j * np.deg2rad(ppc["bus"][:, 8]))
    nb = ppc["internal"]["Ybus"].shape[0]
    s = V[:nb] * np.conj(ppc["internal"]["Ybus"] @ V[:nb])
    lookup = net._pd2ppc_lookups["bus"][net.bus.index.values]
    live = lookup < nb  # buses of islands without a unit are de-energised
    np.testing.assert_allclose(-net.res_bus.p_mw.values[live], s.real[lookup[live]], atol=1e-8)
    np.testing.assert_allclose(-net.res_bus.q_mvar.values[live], s.imag[lookup[live]], atol=1e-8)
    assert net.res_bus.vm_pu[~live].isna().all()


@given(islanded_nets(lossless=True, zip_loads=False), st.floats(0.3, 3.0))
def test_lossless_sharing_and_gain_scaling(net, factor):
    if not solve_or_check_failure(net):
        return
    # equal f_ref, p_ref = 0, no losses: P_d proportional to 1/mp_d, summing to the load
    share = net.res_droop.p_mw.values * net.droop.mp_hz_per_mw.values
    np.testing.assert_allclose(share, share[0], rtol=1e-9, atol=1e-12)
    assert net.res_droop.p_mw.sum() == pytest.approx(net.load.p_mw.sum(), rel=1e-9)
    drop = 50.5 - net.res_island.f_hz.iloc[0]
    scaled = copy.deepcopy(net)
    scaled.droop["mp_hz_per_mw"] *= factor
    if not solve_or_check_failure(scaled):
        return
    assert 50.5 - scaled.res_island.f_hz.iloc[0] == pytest.approx(drop * factor, rel=1e-8)


@given(islanded_nets())
def test_more_load_lowers_the_frequency(net):
    if not solve_or_check_failure(net):
        return
    f0 = net.res_island.f_hz.values
    heavier = copy.deepcopy(net)
    heavier.load["p_mw"] *= 1.1
    if not solve_or_check_failure(heavier):
        return
    f1 = heavier.res_island.f_hz.values
    loaded = net.res_island.p_load_mw.values > 1e-9  # loads of de-energised buses count not
    assert np.all(f1[loaded] < f0[loaded])
    np.testing.assert_allclose(f1[~loaded], f0[~loaded], rtol=0, atol=1e-9)


@settings(max_examples=4 if os.environ.get("HYPOTHESIS_PROFILE", "ci") == "ci" else 60)
@given(islanded_nets(max_buses=20))
def test_newton_and_nested_agree(net):
    if not solve_or_check_failure(net):
        return
    nested = copy.deepcopy(net)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ppi.runpp_droop(nested, algorithm="nested")
    except ppi.IslandedNotConverged:
        return  # the nested loops may fail where Newton converges (documented); not the reverse
    np.testing.assert_allclose(nested.res_island.f_hz, net.res_island.f_hz, atol=1e-5)
    np.testing.assert_allclose(nested.res_bus.vm_pu, net.res_bus.vm_pu, atol=1e-6)
    np.testing.assert_allclose(nested.res_droop.p_mw, net.res_droop.p_mw, atol=1e-5)
    np.testing.assert_allclose(nested.res_droop.q_mvar, net.res_droop.q_mvar, atol=1e-5)
