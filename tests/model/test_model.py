"""The frequency-aware island model: Y_bus(f), dY_bus/df and the frequency laws."""

import copy

import numpy as np
import pandapower as pp
import pytest
from conftest import meshed_mv_lv_net

import pp_islanded as ppi
from pp_islanded.engine import build_island_model
from pp_islanded.model import frequency_factor
from pp_islanded.validate import validate_net


def build_model(net, trafo_model="t"):
    """The model exactly as runpp_droop builds it."""
    options = dict(ppi.default_options, trafo_model=trafo_model)
    return build_island_model(net, validate_net(net), options)


def pandapower_ybus(net, trafo_model):
    """pandapower's own Y_bus (at net.f_hz) with a temporary ext_grid, by pandapower bus."""
    work = copy.deepcopy(net)
    pp.create_ext_grid(work, work.droop.bus.iloc[0])
    pp.runpp(work, trafo_model=trafo_model)
    return work._ppc["internal"]["Ybus"], work._pd2ppc_lookups["bus"]


@pytest.mark.parametrize("trafo_model", ["t", "pi"])
def test_ybus_at_nominal_frequency_equals_pandapower(trafo_model):
    net = meshed_mv_lv_net()
    model = build_model(net, trafo_model)
    y_pp, lk_pp = pandapower_ybus(net, trafo_model)
    buses = net.bus.index.values
    ours = model.ybus([net.f_hz]).toarray()[
        np.ix_(model.topology.bus_lookup[buses], model.topology.bus_lookup[buses])
    ]
    theirs = y_pp.toarray()[np.ix_(lk_pp[buses], lk_pp[buses])]
    np.testing.assert_allclose(ours, theirs, rtol=1e-12, atol=1e-9 * np.abs(theirs).max())


@pytest.mark.parametrize("trafo_model", ["t", "pi"])
def test_dybus_df_matches_finite_differences(trafo_model):
    model = build_model(meshed_mv_lv_net(), trafo_model)
    f, h = np.array([49.3]), 1e-4
    _, dy = model.ybus_and_derivative(f)
    fd = (model.ybus(f + h) - model.ybus(f - h)).toarray() / (2 * h)
    np.testing.assert_allclose(dy.toarray(), fd, rtol=1e-6, atol=1e-8 * np.abs(fd).max())


def test_line_admittance_follows_the_frequency_law(cigre):
    model = build_model(cigre)
    line = cigre.line.iloc[0]
    base_z = 0.4**2 / cigre.sn_mva
    r = line.r_ohm_per_km * line.length_km / base_z
    x = line.x_ohm_per_km * line.length_km / base_z
    for f in (48.0, 50.0, 52.5):
        yff = model.branch_admittances([f])[0][0]
        assert yff == pytest.approx(1 / (r + 1j * x * f / 50.0), rel=1e-12)


@pytest.mark.parametrize("trafo_model", ["t", "pi"])
def test_pi_sections_of_many_steps_are_those_of_each_step(trafo_model):
    """The step axis (the block path's S frequencies at once) gives, column by column, the
    pi sections of one step at that frequency; T-circuit trafos, a series capacitor (x < 0)
    and a reactor (b < 0) included."""
    net = meshed_mv_lv_net()
    net.line.loc[0, "x_ohm_per_km"] = -0.05  # a series capacitor
    pp.create_impedance(net, 5, 6, rft_pu=0.01, xft_pu=0.02, sn_mva=1.0, bf_pu=-0.001)
    network = build_model(net, trafo_model).network
    f = np.array([[47.5, 50.0, 51.3]])
    many = network.pi_sections(f)
    for s in range(f.shape[1]):
        one = network.pi_sections(f[:, s])
        for a, b in zip(many, one, strict=True):
            np.testing.assert_array_equal(a[:, s], b)
    # and the laws are what they say: x < 0 follows 1/f, the trafo leakage f
    flags = network.growth_flags
    assert flags[:, 0].min() == 0 and flags[network.branches.is_trafo, 0].all()


def test_frequency_factor_signs():
    np.testing.assert_allclose(
        frequency_factor(np.array([2.0, -2.0, 0.0]), 1.1), [1.1, 1 / 1.1, 1.1]
    )


def test_voltage_dependent_loads_are_per_load_not_averaged():
    """Two loads at one bus must act like their power-weighted merge."""
    net = meshed_mv_lv_net()
    merged = copy.deepcopy(net)
    a, b = net.load.index[(net.load.bus == 3)]
    la, lb = net.load.loc[a], net.load.loc[b]
    p, q = la.p_mw + lb.p_mw, la.q_mvar + lb.q_mvar
    merged.load.loc[a, ["p_mw", "q_mvar"]] = p, q
    for col, base, tot in (
        ("const_z_p_percent", "p_mw", p),
        ("const_i_p_percent", "p_mw", p),
        ("const_z_q_percent", "q_mvar", q),
        ("const_i_q_percent", "q_mvar", q),
    ):
        merged.load.loc[a, col] = (la[col] * la[base] + lb[col] * lb[base]) / tot
    merged.load = merged.load.drop(b)
    ppi.runpp_droop(net)
    ppi.runpp_droop(merged)
    np.testing.assert_allclose(net.res_bus.vm_pu, merged.res_bus.vm_pu, atol=1e-10)
    assert net.res_island.f_hz.iloc[0] == pytest.approx(merged.res_island.f_hz.iloc[0], abs=1e-10)
    vm = net.res_bus.vm_pu.at[3]
    expected_p = la.p_mw * (1 - 0.4 + 0.4 * vm**2)
    assert net.res_load.p_mw.at[a] == pytest.approx(expected_p, rel=1e-10)


def _two_island_net():
    """meshed_mv_lv_net and a second island: a series capacitor (x < 0), a shunt reactor
    and a capacitor bank, so that every frequency law of the Y_bus kernel is used."""
    net = meshed_mv_lv_net()
    f = [pp.create_bus(net, 0.4, name=f"F{i}") for i in range(3)]
    pp.create_line_from_parameters(net, f[0], f[1], 0.1, 0.2, 0.08, 10.0, 0.3)
    pp.create_line_from_parameters(net, f[1], f[2], 0.1, 0.2, -0.3, 0.0, 0.3)
    pp.create_shunt(net, f[1], q_mvar=0.01)
    pp.create_shunt(net, f[2], q_mvar=-0.02)
    pp.create_load(net, f[2], p_mw=0.03, q_mvar=0.01)
    ppi.create_droop(net, f[0], mp_hz_per_mw=20.0, nq_pu_per_mvar=2.0)
    return net


@pytest.mark.parametrize("trafo_model", ["t", "pi"])
def test_ybus_kernel_equals_the_numpy_assembly(trafo_model, monkeypatch):
    from pp_islanded.model import ybus_kernel

    if not ybus_kernel.AVAILABLE:
        pytest.skip("numba is not installed: there is no kernel to compare")
    model = build_model(_two_island_net(), trafo_model)
    br = model.network.branches
    assert model.n_island == 2 and (br.x < 0).any() and (br.b_f < 0).any()
    assert br.t_model.any() == (trafo_model == "t")
    f = np.array([49.3, 50.8])
    y, dy = model.ybus_and_derivative(f)
    y_only = model.ybus(f)
    monkeypatch.setattr(ybus_kernel, "AVAILABLE", False)
    y0, dy0 = model.ybus_and_derivative(f)
    for ours, theirs in ((y, y0), (y_only, y0), (dy, dy0)):
        assert (ours.indptr == theirs.indptr).all() and (ours.indices == theirs.indices).all()
        np.testing.assert_allclose(ours.data, theirs.data, rtol=1e-13, atol=1e-13)


def test_numeric_history_frame_equals_the_frame_of_history_rows():
    import pandas as pd

    from pp_islanded.solution import history_frame, history_row, numeric_history_frame

    rng = np.random.default_rng(0)
    units = np.array([3, 7, 11])
    records, rows = [], []
    for it in range(4):
        f, p, q, mis = rng.random(2) + 49, rng.random(3), rng.random(3), float(rng.random())
        pq = np.column_stack([p, q]).ravel()
        records.append(np.concatenate([[it], f, pq, [mis, 1 + it // 2]]))
        rows.append(history_row(it, f, p, q, units, mis, limit_pass=1 + it // 2))
    got = numeric_history_frame(records, 2, units)
    want = history_frame(rows)
    pd.testing.assert_frame_equal(got, want, check_exact=True)
    assert list(got.columns[:4]) == ["f_hz_0", "f_hz_1", "p_mw_3", "q_mvar_3"]
    got.index.name = "renamed"  # a frame's own index: the next frame keeps its name
    assert numeric_history_frame(records, 2, units).index.name == "iteration"
