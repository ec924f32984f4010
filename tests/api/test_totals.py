"""res_island totals count every element pandapower counts, from pandapower's own res_*."""

import numpy as np
import pandapower as pp
import pytest

import pp_islanded as ppi

CONSUMERS = ("load", "asymmetric_load", "storage", "ward", "motor")
GENERATORS = ("sgen", "asymmetric_sgen")


@pytest.fixture(scope="module")
def solved():
    net = ppi.networks.cigre_lv_residential_island()
    b = net.bus.index[5:12]
    pp.create_asymmetric_load(
        net,
        b[0],
        p_a_mw=0.01,
        p_b_mw=0.012,
        p_c_mw=0.008,
        q_a_mvar=0.002,
        q_b_mvar=0.001,
        q_c_mvar=0.003,
    )
    pp.create_storage(net, b[1], p_mw=0.015, q_mvar=0.002, max_e_mwh=0.1)
    pp.create_ward(net, b[2], ps_mw=0.01, qs_mvar=0.003, pz_mw=0.004, qz_mvar=0.001)
    pp.create_motor(
        net, b[3], pn_mech_mw=0.02, cos_phi=0.9, efficiency_percent=95, loading_percent=80
    )
    pp.create_sgen(net, b[4], p_mw=0.02, q_mvar=0.001)
    pp.create_asymmetric_sgen(net, b[5], p_a_mw=0.003, p_b_mw=0.003, p_c_mw=0.004)
    pp.create_sgen(net, b[6], p_mw=0.5, in_service=False)  # out of service: not counted
    ppi.runpp_droop(net, tolerance_mva=1e-11)
    assert net.converged
    return net


def _sum(net, elements, column):
    return sum(float(np.nansum(net[f"res_{e}"][column].values)) for e in elements)


def test_load_totals_match_pandapowers_tables(solved):
    isl = solved.res_island.iloc[0]
    for e in CONSUMERS:
        assert np.abs(solved[f"res_{e}"].p_mw).sum() > 0, e  # each one really contributes
    assert isl.p_load_mw == pytest.approx(_sum(solved, CONSUMERS, "p_mw"), abs=1e-12)
    assert isl.q_load_mvar == pytest.approx(_sum(solved, CONSUMERS, "q_mvar"), abs=1e-12)
    assert isl.p_load_mw > solved.res_load.p_mw.sum() + 0.07  # not the loads alone


def test_generation_totals_match_pandapowers_tables(solved):
    isl = solved.res_island.iloc[0]
    assert isl.p_sgen_mw == pytest.approx(0.03, abs=1e-12)  # 0.02 + 0.01, the set-points
    assert isl.q_sgen_mvar == pytest.approx(0.001, abs=1e-12)
    assert isl.p_sgen_mw == pytest.approx(_sum(solved, GENERATORS, "p_mw"), abs=1e-12)


def test_the_island_balances(solved):
    """droop + sgens = consumers + branch losses (P and Q): nothing counted twice or lost."""
    isl = solved.res_island.iloc[0]
    assert isl.p_droop_mw + isl.p_sgen_mw - isl.p_load_mw - isl.p_loss_mw == pytest.approx(
        0.0, abs=1e-9
    )
    assert isl.q_droop_mvar + isl.q_sgen_mvar - isl.q_load_mvar - isl.q_loss_mvar == pytest.approx(
        0.0, abs=1e-9
    )
    # and agrees with res_bus, pandapower's own bus balance: sum of injections = -losses
    assert solved.res_bus.p_mw.sum() == pytest.approx(-isl.p_loss_mw, abs=1e-9)


def test_a_net_of_asymmetric_loads_only():
    net = ppi.networks.cigre_lv_residential_island()
    for i in net.load.index:
        p, q = net.load.p_mw.at[i] / 3, net.load.q_mvar.at[i] / 3
        pp.create_asymmetric_load(
            net,
            net.load.bus.at[i],
            p_a_mw=p,
            p_b_mw=p,
            p_c_mw=p,
            q_a_mvar=q,
            q_b_mvar=q,
            q_c_mvar=q,
        )
    total = net.load.p_mw.sum()
    net.load.in_service = False
    ppi.runpp_droop(net)
    assert net.res_island.p_load_mw.iloc[0] == pytest.approx(total, rel=1e-12)
