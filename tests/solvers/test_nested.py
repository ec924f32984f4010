"""Tests of ``algorithm="nested"`` (the study's nested loops around ``pandapower.runpp``)."""

from __future__ import annotations

import copy

import numpy as np
import pandapower as pp
import pandas as pd
import pytest
from conftest import input_tables_json, meshed_mv_lv_net, two_island_net
from helpers import assert_reference, empty_network

import pp_islanded as ppi
from pp_islanded.engine import build_island_model, default_options
from pp_islanded.exceptions import DroopInputError
from pp_islanded.nested import scale_net_to_frequency, solve_nested
from pp_islanded.validate import validate_net

#: The study's tolerances (0.01 kW, 0.01 kVAr on the slack, 1e-4 pu between two passes).
STUDY_TOL = {"tol_p_mw": 1e-5, "tol_q_mvar": 1e-5, "tol_vm_pu": 1e-4}


def feature_net() -> pp.pandapowerNet:
    """A meshed 20 kV ring (cable capacitance, a series-compensated line with x < 0), a
    three-winding 20/6/0.4 kV transformer with magnetising current, a 2-winding transformer,
    an asymmetric impedance element with shunt terms, a capacitor and a reactor, and three
    droop units with different f_ref, p_ref, q_ref, vm_ref (net.sn_mva = 2 MVA)."""
    net = empty_network(sn_mva=2.0, f_hz=50.0)
    hv = [pp.create_bus(net, 20.0, name=f"HV{i}") for i in range(4)]
    mv = pp.create_bus(net, 6.0, name="MV")
    lv = pp.create_bus(net, 0.4, name="LV")
    lv2 = pp.create_bus(net, 0.4, name="LV2")
    lv3 = pp.create_bus(net, 0.4, name="LV3")
    for a, b in [(0, 1), (1, 2), (2, 3), (3, 0)]:
        pp.create_line_from_parameters(net, hv[a], hv[b], 1.5, 0.16, 0.12, 250.0, 0.4)
    pp.create_line_from_parameters(net, hv[1], hv[3], 1.0, 0.05, -0.04, 0.0, 0.4)
    pp.create_transformer3w_from_parameters(
        net,
        hv[2],
        mv,
        lv,
        20.0,
        6.0,
        0.4,
        1.0,
        0.6,
        0.4,
        vk_hv_percent=6.0,
        vk_mv_percent=5.0,
        vk_lv_percent=4.5,
        vkr_hv_percent=0.8,
        vkr_mv_percent=0.7,
        vkr_lv_percent=0.6,
        pfe_kw=2.0,
        i0_percent=0.6,
        shift_mv_degree=30,
        shift_lv_degree=150,
    )
    pp.create_impedance(
        net,
        lv,
        lv2,
        rft_pu=0.01,
        xft_pu=0.05,
        rtf_pu=0.012,
        xtf_pu=0.06,
        sn_mva=1.0,
        gf_pu=0.0,
        bf_pu=0.002,
        gt_pu=0.0,
        bt_pu=-0.001,
    )
    pp.create_transformer_from_parameters(net, hv[0], lv3, 0.4, 20.0, 0.4, 1.0, 4.0, 1.0, 0.5)
    pp.create_shunt(net, hv[3], q_mvar=-0.4, p_mw=0.0, vn_kv=20.0)
    pp.create_shunt(net, mv, q_mvar=0.05, vn_kv=6.0)
    pp.create_load(net, hv[1], p_mw=0.5, q_mvar=0.1)
    pp.create_load(net, lv2, p_mw=0.2, q_mvar=0.05)
    pp.create_load(net, mv, p_mw=0.3, q_mvar=0.1)
    pp.create_load(net, lv3, p_mw=0.1, q_mvar=0.02)
    ppi.create_droop(net, hv[0], 0.6, 0.05, f_ref_hz=50.4, name="A")
    ppi.create_droop(
        net,
        hv[2],
        0.9,
        0.07,
        p_ref_mw=0.1,
        q_ref_mvar=0.02,
        f_ref_hz=50.2,
        vm_ref_pu=1.01,
        name="B",
    )
    ppi.create_droop(net, lv2, 5.0, 0.8, f_ref_hz=50.3, q_ref_mvar=-0.01, name="C")
    return net


def assert_agree(net_newton, net_nested):
    """The agreement asked of the nested method: 1e-6 pu, 1e-5 Hz, 1e-5 MW and MVAr."""
    np.testing.assert_allclose(
        net_nested.res_island.f_hz, net_newton.res_island.f_hz, rtol=0, atol=1e-5
    )
    np.testing.assert_allclose(
        net_nested.res_bus.vm_pu, net_newton.res_bus.vm_pu, rtol=0, atol=1e-6
    )
    np.testing.assert_allclose(
        net_nested.res_bus.va_degree, net_newton.res_bus.va_degree, rtol=0, atol=1e-4
    )
    np.testing.assert_allclose(
        net_nested.res_droop.p_mw, net_newton.res_droop.p_mw, rtol=0, atol=1e-5
    )
    np.testing.assert_allclose(
        net_nested.res_droop.q_mvar, net_newton.res_droop.q_mvar, rtol=0, atol=1e-5
    )


def solved(make, algorithm, **kwargs):
    net = make()
    ppi.runpp_droop(net, algorithm=algorithm, **kwargs)
    return net


_CACHE: dict = {}


def shared(make, algorithm, **kwargs):
    """A solved net shared by several tests (read only), and whether the call left the
    input tables unchanged (pp.to_json without res_* and private keys)."""
    key = (make.__name__, algorithm, tuple(sorted(kwargs.items())))
    if key not in _CACHE:
        net = make()
        before = input_tables_json(net)
        ppi.runpp_droop(net, algorithm=algorithm, **kwargs)
        _CACHE[key] = (net, input_tables_json(net) == before)
    return _CACHE[key]


# ---------------------------------------------------------------- frequency scaling
def _ybus_both(net, trafo_model, f_hz, **pp_kwargs):
    """(model Y_bus(f), pandapower's Y_bus of runpp on the scaled copy), same bus order."""
    options = dict(default_options, trafo_model=trafo_model)
    model = build_island_model(net, validate_net(net), options, **pp_kwargs)
    work = scale_net_to_frequency(net, f_hz)
    pp.create_ext_grid(work, int(net.droop.bus.iloc[0]))
    pp.runpp(work, trafo_model=trafo_model, calculate_voltage_angles=True, **pp_kwargs)
    y_pp = work._ppc["internal"]["Ybus"].toarray()
    lk_model = np.asarray(model.topology.bus_lookup)
    lk_work = np.asarray(work._pd2ppc_lookups["bus"])
    n = min(len(lk_model), len(lk_work))  # pandapower buses and trafo3w star buses
    ok = (lk_model[:n] >= 0) & (lk_model[:n] < model.n_bus)
    im, first = np.unique(lk_model[:n][ok], return_index=True)
    iw = lk_work[:n][ok][first]
    assert len(im) == model.n_bus
    return model.ybus([f_hz]).toarray()[np.ix_(im, im)], y_pp[np.ix_(iw, iw)]


@pytest.mark.parametrize("trafo_model", ["t", "pi"])
@pytest.mark.parametrize(
    "make, pp_kwargs",
    [
        (meshed_mv_lv_net, {}),
        (feature_net, {}),
        (feature_net, {"trafo3w_losses": "star"}),
        (feature_net, {"trafo3w_losses": "mv"}),
    ],
)
def test_scaled_copy_ybus_equals_model(make, pp_kwargs, trafo_model):
    net = make()
    before = input_tables_json(net)
    y_model, y_pp = _ybus_both(net, trafo_model, 49.0, **pp_kwargs)
    assert input_tables_json(net) == before  # scale_net_to_frequency works on a copy
    np.testing.assert_allclose(y_pp, y_model, rtol=1e-12, atol=1e-12)
    scale = np.abs(y_model).max()
    # and the scaling did something: at 50 Hz the matrices differ
    assert (
        np.abs(y_model - _ybus_both(make(), trafo_model, 50.0, **pp_kwargs)[0]).max() > 1e-6 * scale
    )


def test_scaling_rules_element_by_element():
    net = feature_net()
    work = scale_net_to_frequency(net, 49.0)
    r = 49.0 / 50.0
    ln, lw = net.line, work.line
    pos = ln.x_ohm_per_km > 0
    np.testing.assert_allclose(lw.x_ohm_per_km[pos], ln.x_ohm_per_km[pos] * r)
    np.testing.assert_allclose(lw.x_ohm_per_km[~pos], ln.x_ohm_per_km[~pos] / r)
    np.testing.assert_allclose(lw.c_nf_per_km, ln.c_nf_per_km * r)
    cap = net.shunt.q_mvar < 0  # capacitor: b > 0 ~ f; reactor: b < 0 ~ 1/f
    np.testing.assert_allclose(work.shunt.q_mvar[cap], net.shunt.q_mvar[cap] * r)
    np.testing.assert_allclose(work.shunt.q_mvar[~cap], net.shunt.q_mvar[~cap] / r)
    t, tw = net.trafo, work.trafo
    x = np.sqrt(t.vk_percent**2 - t.vkr_percent**2)
    np.testing.assert_allclose(np.sqrt(tw.vk_percent**2 - tw.vkr_percent**2), x * r)
    b = np.sqrt((t.i0_percent / 100 * t.sn_mva) ** 2 - (t.pfe_kw / 1e3) ** 2)
    bw = np.sqrt((tw.i0_percent / 100 * tw.sn_mva) ** 2 - (tw.pfe_kw / 1e3) ** 2)
    np.testing.assert_allclose(bw, b / r)
    imp, iw = net.impedance, work.impedance
    np.testing.assert_allclose(iw.xft_pu, imp.xft_pu * r)
    np.testing.assert_allclose(iw.bf_pu, imp.bf_pu * r)
    np.testing.assert_allclose(iw.bt_pu, imp.bt_pu / r)  # negative: inductive
    np.testing.assert_allclose(work.line.r_ohm_per_km, net.line.r_ohm_per_km)


def test_shunt_step_table_is_resolved_then_scaled():
    net = ppi.networks.cigre_lv_residential_island()
    net["shunt_characteristic_table"] = pd.DataFrame(
        {
            "id_characteristic": [0, 0, 0],
            "step": [1, 2, 3],
            "q_mvar": [-0.005, -0.01, -0.015],
            "p_mw": [0.0, 0.0001, 0.0002],
        }
    )
    pp.create_shunt(
        net,
        int(net.load.bus.iloc[2]),
        q_mvar=-0.004,
        step=2,
        max_step=3,
        step_dependency_table=True,
        id_characteristic_table=0,
        vn_kv=0.4,
    )
    work = scale_net_to_frequency(net, 49.0)
    assert work.shunt.q_mvar.iloc[0] == pytest.approx(-0.01 * 49.0 / 50.0)
    assert work.shunt.p_mw.iloc[0] == pytest.approx(0.0001)
    assert not work.shunt.step_dependency_table.iloc[0]
    assert net.shunt.step_dependency_table.iloc[0]  # the input is untouched


def test_unscalable_features_are_refused():
    net = ppi.networks.cigre_lv_residential_island()
    b0, b1 = net.bus.index[:2]
    pp.create_switch(net, b0, b1, et="b", closed=True, z_ohm=0.1)
    with pytest.raises(DroopInputError, match="switch") as err:
        ppi.runpp_droop(net, algorithm="nested")
    assert err.value.table == "switch" and err.value.column == "z_ohm"
    net = feature_net()
    net.trafo["tap_dependency_table"] = True
    net.trafo["id_characteristic_table"] = 0
    with pytest.raises(DroopInputError, match="tap_dependency_table"):
        scale_net_to_frequency(net, 49.0)


# ---------------------------------------------------------------- the published case
@pytest.mark.parametrize("k", [1, 2, 10])
def test_psim_reference(k):
    """The study ran its nested method with k = 1, 2 and 10 at its own tolerances."""
    ref = ppi.networks.cigre_lv_psim_reference()
    net = solved(ppi.networks.cigre_lv_residential_island, "nested", k=k, **STUDY_TOL)
    assert abs(net.res_island.f_hz.iloc[0] - ref["f_hz"]) <= 2e-4
    p_kw = net.res_droop.p_mw.values * 1e3
    q_kvar = net.res_droop.q_mvar.values * 1e3
    np.testing.assert_allclose(p_kw, [u["p_kw"] for u in ref["units"]], rtol=0, atol=0.01)
    np.testing.assert_allclose(q_kvar, [u["q_kvar"] for u in ref["units"]], rtol=0, atol=0.01)
    history = net.res_droop_history
    assert set(history.loop) == {"p", "q"}
    if k > 1:  # damping: more inner power flows than the undamped loop
        undamped = solved(ppi.networks.cigre_lv_residential_island, "nested", k=1, **STUDY_TOL)
        assert len(history) > len(undamped.res_droop_history)


# ---------------------------------------------------------------- agreement with Newton
@pytest.mark.parametrize(
    "make",
    [ppi.networks.cigre_lv_residential_island, meshed_mv_lv_net, feature_net, two_island_net],
    ids=["cigre", "meshed_zip_trafo", "trafo3w_impedance", "two_islands"],
)
def test_agrees_with_newton_and_leaves_net_unchanged(make):
    newton = solved(make, "newton")
    net, unchanged = shared(make, "nested")
    assert unchanged
    assert net.converged
    assert_agree(newton, net)
    # the final state is an honest steady state of the model
    assert net.res_droop_history.max_mismatch_mva.iloc[-1] < 1e-6


def test_honours_f_ref_p_ref_q_ref_vm_ref():
    net, _ = shared(feature_net, "nested")
    # the laws on the injections the frozen pandapower re-solve recovers
    assert_reference(net, "nested")


# ---------------------------------------------------------------- slack bus
def test_slack_bus_does_not_change_the_answer():
    make = ppi.networks.cigre_lv_residential_island
    default, _ = shared(make, "nested")
    net = make()
    dg4 = int(net.droop.bus.iloc[3])  # another droop unit's bus
    load_bus = int(net.load.bus.iloc[0])  # a bus without droop unit
    for slack in (dg4, load_bus):
        other = solved(make, "nested", slack_bus=slack)
        assert_agree(default, other)
        history = other.res_droop_history
        assert history.p_slack_mw.abs().iloc[-1] < default_options["tol_p_mw"]
        assert history.q_slack_mvar.abs().iloc[-1] < default_options["tol_q_mvar"]
    # the angle reference stays the first droop unit's bus
    assert other.res_bus.va_degree.at[int(net.droop.bus.iloc[0])] == pytest.approx(0, abs=1e-9)


def test_bad_slack_bus_is_refused():
    with pytest.raises(DroopInputError, match="slack_bus"):
        solved(ppi.networks.cigre_lv_residential_island, "nested", slack_bus=99999)
    with pytest.raises(DroopInputError, match="one bus index per island"):
        solved(two_island_net, "nested", slack_bus=0)


# ---------------------------------------------------------------- several islands
def two_islands_with_capacitors() -> pp.pandapowerNet:
    """:func:`two_island_net` with cable capacitance and a capacitor bank in each island, so
    that scaling an island with the other island's frequency would show."""
    net = two_island_net()
    net.line["c_nf_per_km"] = 300.0
    pp.create_shunt(net, 1, q_mvar=-0.01, vn_kv=0.4)
    pp.create_shunt(net, 5, q_mvar=-0.02, vn_kv=0.4)
    return net


def test_multi_island_scales_and_solves_each_island():
    newton, _ = shared(two_islands_with_capacitors, "newton")
    # one slack per island, given explicitly (island order of res_island)
    nested = solved(two_islands_with_capacitors, "nested", slack_bus=[1, 7])
    assert_agree(newton, nested)
    f = nested.res_island.f_hz.values
    assert len(f) == 2 and abs(f[0] - f[1]) > 0.5  # really different frequencies
    # each capacitor at its own island's frequency (q ~ f): a 1 % error would be 1e-4 MVAr
    np.testing.assert_allclose(nested.res_shunt.q_mvar, newton.res_shunt.q_mvar, rtol=0, atol=1e-6)
    history = nested.res_droop_history
    for col in ("f_hz_0", "f_hz_1", "p_slack_mw_0", "p_slack_mw_1", "vm_slack_pu_1"):
        assert col in history.columns
    with pytest.raises(DroopInputError, match="two slack buses in island"):
        solved(two_island_net, "nested", slack_bus=[1, 2])


# ---------------------------------------------------------------- history and counting
def test_iterations_count_real_pandapower_calls(monkeypatch):
    net = ppi.networks.cigre_lv_residential_island()
    options = dict(default_options, algorithm="nested", **STUDY_TOL)
    model = build_island_model(net, validate_net(net), options)
    calls = []
    real_runpp = pp.runpp

    def counting_runpp(work, **kwargs):
        assert work is not net
        calls.append(1)
        return real_runpp(work, **kwargs)

    monkeypatch.setattr(pp, "runpp", counting_runpp)
    sol = solve_nested(net, model, options)
    assert sol.converged and sol.algorithm == "nested"
    assert sol.iterations == len(calls) == len(sol.history)
    h = sol.history
    for col in (
        "loop",
        "vm_slack_pu",
        "p_slack_mw",
        "q_slack_mvar",
        "f_hz_0",
        "max_mismatch_mva",
        "p_mw_0",
        "q_mvar_5",
    ):
        assert col in h.columns
    assert h.loop.iloc[0] == "p" and h.loop.iloc[-1] == "q"
    # the first pass runs where the units' Q-V laws (vm_ref 1 pu, q_ref 0) cover the loads'
    # reactive demand with every bus at one voltage: V = 1 - Q_load / sum(1/nq)
    inv_nq = (1.0 / net.droop.nq_pu_per_mvar).sum()
    assert h.vm_slack_pu.iloc[0] == pytest.approx(1.0 - net.load.q_mvar.sum() / inv_nq)
    # the search stays inside the default search interval [0.8, 1.2] pu
    assert h.vm_slack_pu.between(0.8, 1.2).all()


# ---------------------------------------------------------------- failures
def test_not_converged_raises():
    net = ppi.networks.cigre_lv_residential_island()
    with pytest.raises(ppi.IslandedNotConverged, match="outer iterations") as err:
        ppi.runpp_droop(net, algorithm="nested", max_outer_iteration=1)
    assert err.value.algorithm == "nested"
    assert "k='auto'" in str(err.value) and "algorithm='newton'" in str(err.value)
    assert not net.converged
    assert len(net.res_droop_history) == err.value.iterations > 0
    with pytest.raises(ppi.IslandedNotConverged, match="search interval"):
        ppi.runpp_droop(net, algorithm="nested", vm_max_pu=0.9)


def test_bad_search_interval_is_refused():
    with pytest.raises(DroopInputError, match="vm_min_pu"):
        solved(ppi.networks.cigre_lv_residential_island, "nested", vm_min_pu=1.1, vm_max_pu=1.0)


def test_voltage_dependent_load_at_the_slack_bus():
    """pandapower's res_ext_grid counts a ZIP load at the slack bus at its 1 pu power; the
    nested loops read the slack's power from the model instead (found by hypothesis)."""
    net = empty_network()
    buses = [pp.create_bus(net, 0.4) for _ in range(4)]
    dead = pp.create_bus(net, 0.4)  # no unit in its island: de-energised
    for a, b in [(0, 1), (1, 2), (1, 3)]:
        pp.create_line_from_parameters(net, buses[a], buses[b], 0.2, 0.7, 0.3, 280.0, 0.3)
    pp.create_load(
        net, buses[2], p_mw=0.0128, q_mvar=0.0061, const_z_p_percent=67, const_i_q_percent=65
    )
    pp.create_load(net, buses[3], p_mw=0.01, q_mvar=0.002)
    pp.create_load(net, dead, p_mw=0.01, q_mvar=0.002, const_z_p_percent=50)
    ppi.create_droop(
        net, buses[2], mp_hz_per_mw=78.0, nq_pu_per_mvar=2.6, f_ref_hz=50.9, vm_ref_pu=1.02
    )
    newton = copy.deepcopy(net)
    with pytest.warns(UserWarning, match="de-energised"):
        ppi.runpp_droop(newton)
    with pytest.warns(UserWarning, match="de-energised"):
        ppi.runpp_droop(net, algorithm="nested")
    live = net.bus.index[:4]
    np.testing.assert_allclose(net.res_bus.vm_pu[live], newton.res_bus.vm_pu[live], atol=1e-6)
    assert abs(net.res_island.f_hz.iloc[0] - newton.res_island.f_hz.iloc[0]) < 1e-5
    np.testing.assert_allclose(net.res_droop.q_mvar, newton.res_droop.q_mvar, atol=1e-5)


def test_slack_bus_option_yields_to_a_voltage_holding_unit(cigre):
    cigre.droop.loc[2, "nq_pu_per_mvar"] = 0.0  # DG3 holds its bus voltage
    with pytest.warns(UserWarning, match="'slack_bus' ignored"):
        ppi.runpp_droop(cigre, algorithm="nested", slack_bus=int(cigre.droop.bus.iloc[0]))
    assert cigre.res_bus.vm_pu.at[cigre.droop.bus.iloc[2]] == pytest.approx(1.0, abs=1e-9)
