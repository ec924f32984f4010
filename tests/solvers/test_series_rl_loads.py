"""``load_z_model="series_rl"``: the constant-impedance share of loads as a series R-L.

The expected draw is written out here from the definition (R + jX = V_n^2 / conj(S_z) at
f_nom, X scaled with f/f_nom, S = |V|^2 / conj(R + jX f/f_nom)), independently of the
package's model, and checked at the solved state; a frozen pandapower net with the R-L
shares replaced by hand-computed shunts reproduces the voltages.
"""

import copy

import numpy as np
import pytest
from conftest import input_tables_json, meshed_mv_lv_net, solve_each_algorithm
from helpers import SOLVE_TOL_MVA, assert_reference

import pp_islanded as ppi

ALGORITHMS = ["newton", "nested"]


def rl_cigre(net):
    """CIGRE island with three mixed ZIP loads whose Z shares become series R-L."""
    loads = net.load.index.values[:3]
    net.load.loc[loads[0], ["const_z_p_percent", "const_z_q_percent"]] = 100.0
    net.load.loc[loads[1], ["const_z_p_percent", "const_z_q_percent", "const_i_p_percent"]] = [
        40.0,
        60.0,
        30.0,
    ]
    net.load.loc[loads[2], ["const_z_q_percent", "const_i_q_percent"]] = [50.0, 20.0]
    return loads


def expected_draw(net, loads):
    """p, q [MW, MVAr] each load draws at the solved |V| and f, from the definition."""
    f = net.res_island.f_hz.iloc[0]
    k = f / net.f_hz
    ld = net.load.loc[loads]
    vm = net.res_bus.vm_pu.loc[ld.bus].values
    p0 = ld.p_mw.values * ld.scaling.values
    q0 = ld.q_mvar.values * ld.scaling.values
    czp, czq = ld.const_z_p_percent.values / 100, ld.const_z_q_percent.values / 100
    cip, ciq = ld.const_i_p_percent.values / 100, ld.const_i_q_percent.values / 100
    s_z = p0 * czp + 1j * q0 * czq  # MVA at 1 pu, f_nom
    z = 1 / np.conj(s_z)  # pu on the load's MVA scale at 1 pu voltage
    z_f = z.real + 1j * z.imag * np.where(z.imag >= 0, k, 1 / k)
    s_rl = vm**2 / np.conj(z_f)
    p = p0 * (1 - cip - czp) + p0 * cip * vm + s_rl.real
    q = q0 * (1 - ciq - czq) + q0 * ciq * vm + s_rl.imag
    return p, q


@pytest.fixture(scope="module")
def solved(_cigre_base):
    return solve_each_algorithm(_cigre_base, rl_cigre, load_z_model="series_rl")


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_res_load_is_the_series_rl_draw(solved, algorithm):
    net, loads = solved[algorithm]
    assert net.converged
    p, q = expected_draw(net, loads)
    np.testing.assert_allclose(net.res_load.p_mw.loc[loads].values, p, rtol=0, atol=1e-10)
    np.testing.assert_allclose(net.res_load.q_mvar.loc[loads].values, q, rtol=0, atol=1e-10)
    # the island runs well below f_nom: the R-L shares draw more Q than the |V|^2 law says
    assert net.res_island.f_hz.iloc[0] < net.f_hz - 0.5


def test_differs_from_the_admittance_law_off_nominal(solved, _cigre_base):
    net_rl, loads = solved["newton"]
    net = copy.deepcopy(_cigre_base)
    rl_cigre(net)
    ppi.runpp_droop(net)  # default: pandapower's |V|^2 law at the f_nom powers
    vm = net.res_bus.vm_pu.loc[net.load.bus.loc[loads]].values
    ld = net.load.loc[loads]
    q0 = ld.q_mvar.values * ld.scaling.values
    ciq, czq = ld.const_i_q_percent.values / 100, ld.const_z_q_percent.values / 100
    np.testing.assert_allclose(
        net.res_load.q_mvar.loc[loads].values,
        q0 * (1 - ciq - czq + ciq * vm + czq * vm**2),
        atol=1e-10,
    )
    # the 100 % Z load (R > X) at f < f_nom: smaller X, so per |V|^2 more P and less Q
    # than at f_nom, where both models agree
    first = loads[0]
    p0, q0 = net.load.p_mw.at[first], net.load.q_mvar.at[first]

    def per_v2(n):
        v2 = n.res_bus.vm_pu.at[n.load.bus.at[first]] ** 2
        return n.res_load.p_mw.at[first] / v2, n.res_load.q_mvar.at[first] / v2

    assert per_v2(net) == pytest.approx((p0, q0), rel=1e-12)
    p_rl, q_rl = per_v2(net_rl)
    assert p_rl > p0 * (1 + 1e-4) and q_rl < q0 * (1 - 1e-3)
    assert abs(net_rl.res_island.f_hz.iloc[0] - net.res_island.f_hz.iloc[0]) > 1e-5


def test_newton_and_nested_agree(solved):
    a, _ = solved["newton"]
    b, _ = solved["nested"]
    np.testing.assert_allclose(b.res_island.f_hz, a.res_island.f_hz, rtol=0, atol=1e-6)
    np.testing.assert_allclose(b.res_bus.vm_pu, a.res_bus.vm_pu, rtol=0, atol=1e-6)
    np.testing.assert_allclose(b.res_droop.p_mw, a.res_droop.p_mw, rtol=0, atol=1e-6)
    np.testing.assert_allclose(b.res_droop.q_mvar, a.res_droop.q_mvar, rtol=0, atol=1e-6)
    np.testing.assert_allclose(b.res_load.q_mvar, a.res_load.q_mvar, rtol=0, atol=1e-6)


def test_newton_converges_quadratically(solved):
    net, _ = solved["newton"]
    assert len(net.res_droop_history) - 1 <= 4


def test_equals_admittance_law_at_nominal_frequency(_cigre_base):
    """An isochronous unit holding f_nom: the R-L shares draw exactly the |V|^2 law."""
    out = []
    for model in ("admittance", "series_rl"):
        net = copy.deepcopy(_cigre_base)
        rl_cigre(net)
        net.droop.loc[net.droop.index[-1], "mp_hz_per_mw"] = 0.0
        net.droop.loc[net.droop.index[-1], "f_ref_hz"] = net.f_hz
        ppi.runpp_droop(net, load_z_model=model, tolerance_mva=1e-11)
        out.append(net)
    assert out[1].res_island.f_hz.iloc[0] == out[1].f_hz
    np.testing.assert_allclose(out[1].res_bus.vm_pu, out[0].res_bus.vm_pu, atol=1e-10)
    np.testing.assert_allclose(out[1].res_load.q_mvar, out[0].res_load.q_mvar, atol=1e-10)


def test_frozen_pandapower_net_reproduces_the_series_rl_solution():
    """Mixed ZIP loads at MV and LV buses, a trafo, line charging: the solution frozen
    (tests/helpers.py: each R-L share at the test's own S(V, f)) and re-solved by
    pandapower gives the same state, the droop laws hold on the recovered injections."""
    net = meshed_mv_lv_net()
    ppi.runpp_droop(net, load_z_model="series_rl", tolerance_mva=SOLVE_TOL_MVA)
    assert_reference(net, "newton", load_z_model="series_rl")


def test_unknown_option_and_net_unchanged(_cigre_base):
    net = copy.deepcopy(_cigre_base)
    rl_cigre(net)
    before = input_tables_json(net)
    with pytest.raises(ppi.DroopInputError, match="load_z_model"):
        ppi.runpp_droop(net, load_z_model="rl")
    ppi.runpp_droop(net, load_z_model="series_rl", algorithm="nested")
    assert input_tables_json(net) == before
