"""A droop solution, frozen and re-solved by plain pandapower, gives the same voltages.

The frequency scaling is written out here, element by element and independently of the
package's model: x and c of lines scale with f/f_nom, the transformer leakage reactance with
f/f_nom and its magnetising susceptance with f_nom/f, a capacitor bank with f/f_nom and a
reactor with f_nom/f. The droop units become sgens with their solved P and Q, and an
ext_grid at the island's reference bus holds the solved voltage.
"""

import copy

import numpy as np
import pandapower as pp
import pytest
from conftest import meshed_mv_lv_net

import pp_islanded as ppi


def frozen_pandapower_net(net):
    f = float(net.res_island.f_hz.iloc[0])
    k = f / net.f_hz
    work = copy.deepcopy(net)
    work.line["x_ohm_per_km"] *= k
    work.line["c_nf_per_km"] *= k
    t = work.trafo
    x = np.sqrt(t.vk_percent**2 - t.vkr_percent**2) * k
    t["vk_percent"] = np.sqrt(t.vkr_percent**2 + x**2)
    pfe_mw = t.pfe_kw / 1e3
    b_mva = np.sqrt((t.i0_percent / 100 * t.sn_mva) ** 2 - pfe_mw**2) / k
    t["i0_percent"] = 100 * np.sqrt(b_mva**2 + pfe_mw**2) / t.sn_mva
    q = work.shunt.q_mvar
    work.shunt["q_mvar"] = q * np.where(q < 0, k, 1 / k)
    for idx in net.droop.index:
        pp.create_sgen(
            work,
            net.droop.bus.at[idx],
            p_mw=net.res_droop.p_mw.at[idx],
            q_mvar=net.res_droop.q_mvar.at[idx],
        )
    ref = int(net.res_island.ref_bus.iloc[0])
    pp.create_ext_grid(work, ref, vm_pu=net.res_bus.vm_pu.at[ref], va_degree=0.0)
    del work["droop"]
    return work


@pytest.mark.parametrize("case", ["cigre", "meshed"])
def test_pandapower_reproduces_the_frozen_droop_solution(case):
    if case == "cigre":
        net = ppi.networks.cigre_lv_residential_island()
    else:
        net = meshed_mv_lv_net()
        # pandapower applies a bus's (averaged) ZIP fractions to everything in the bus'
        # PD/QD, sgens included: for plain pandapower to be right, keep one load per ZIP bus
        # and no unit (sgen in the frozen net) at a ZIP bus
        plain = net.load.index[
            (net.load.bus == 3)
            & (net.load.const_z_p_percent == 0)
            & (net.load.const_i_q_percent == 0)
        ]
        net.load = net.load.drop(plain)
        zip_buses = set(
            net.load.bus[
                (
                    net.load[
                        [
                            "const_z_p_percent",
                            "const_i_p_percent",
                            "const_z_q_percent",
                            "const_i_q_percent",
                        ]
                    ]
                    > 0
                ).any(axis=1)
            ]
        )
        net.droop.loc[net.droop.bus.isin(zip_buses), "bus"] = 7  # LV2: constant load
        assert not set(net.droop.bus) & zip_buses
    ppi.runpp_droop(net, tolerance_mva=1e-11)
    work = frozen_pandapower_net(net)
    pp.runpp(work, tolerance_mva=1e-11, max_iteration=30)
    np.testing.assert_allclose(work.res_bus.vm_pu, net.res_bus.vm_pu, rtol=0, atol=1e-8)
    np.testing.assert_allclose(work.res_bus.va_degree, net.res_bus.va_degree, rtol=0, atol=1e-6)
    # the units carry all the power: the ext_grid supplies nothing
    assert abs(work.res_ext_grid.p_mw.iloc[0]) < 1e-8
    assert abs(work.res_ext_grid.q_mvar.iloc[0]) < 1e-8
    np.testing.assert_allclose(work.res_line.pl_mw, net.res_line.pl_mw, atol=1e-9)
    np.testing.assert_allclose(work.res_line.i_ka, net.res_line.i_ka, atol=1e-9)
    if len(net.trafo):
        np.testing.assert_allclose(work.res_trafo.pl_mw, net.res_trafo.pl_mw, atol=1e-9)
        np.testing.assert_allclose(work.res_trafo.q_hv_mvar, net.res_trafo.q_hv_mvar, atol=1e-9)
