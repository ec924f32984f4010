"""diagnostic(net): per island units, lossless frequency, limits, droop %, dead buses."""

import copy

import numpy as np
import pandapower as pp
import pytest
from helpers import empty_network

import pp_islanded as ppi

# CIGRE LV study units (reference page, section 1): f_ref 51 Hz, p_ref 0, mp [Hz/MW]
CIGRE_MP = np.array([50.0, 200.0 / 3, 50.0, 40.0, 40.0, 200.0 / 3])
CIGRE_LOAD_MW = 0.1938


def test_cigre_lossless_frequency_by_hand(capsys):
    net = ppi.networks.cigre_lv_residential_island()
    before = copy.deepcopy(net.droop)
    out = ppi.diagnostic(net)
    assert "lossless f = 49.385 Hz" in capsys.readouterr().out
    assert out["validation"] is None and out["deenergised_buses"] == []
    (isl,) = out["islands"]
    # sum_d (f_ref - f) / mp_d = load  ->  f = 51 - load / sum(1/mp)
    assert isl["lossless_f_hz"] == pytest.approx(51.0 - CIGRE_LOAD_MW / np.sum(1 / CIGRE_MP))
    assert isl["demand_mw"] == pytest.approx(CIGRE_LOAD_MW)
    assert [u["droop"] for u in isl["droop_units"]] == list(range(6))
    assert isl["problems"] == []
    # above the solved frequency: losses are load too
    ppi.runpp_droop(net)
    assert isl["lossless_f_hz"] > net.res_island.f_hz.iloc[0] > isl["lossless_f_hz"] - 0.1
    assert net.droop.equals(before)


def test_gains_x30_reported_before_solving():
    net = ppi.networks.cigre_lv_residential_island()
    net.droop["mp_hz_per_mw"] *= 30
    (isl,) = ppi.diagnostic(net, report=False)["islands"]
    assert isl["lossless_f_hz"] == pytest.approx(51.0 - CIGRE_LOAD_MW / np.sum(1 / (30 * CIGRE_MP)))
    assert any("lossless frequency" in p for p in isl["problems"])


def test_droop_percent_limits_and_sgens():
    net = empty_network()
    b = [pp.create_bus(net, 0.4) for _ in range(3)]
    for i in range(2):
        pp.create_line(net, b[i], b[i + 1], 0.1, "NAYY 4x150 SE")
    pp.create_load(net, b[2], p_mw=0.05)
    pp.create_sgen(net, b[1], p_mw=0.02, sn_mva=0.05)
    pp.create_sgen(net, b[0], p_mw=0.0, sn_mva=0.1)
    ppi.convert_to_droop(net, "sgen", index=[1], p_droop_percent=3.0, q_droop_percent=5.0)
    net.droop["p_max_mw"] = 0.02  # below the demand 0.05 - 0.02 = 0.03 MW
    (isl,) = ppi.diagnostic(net, report=False)["islands"]
    (u,) = isl["droop_units"]
    assert u["p_droop_percent"] == pytest.approx(3.0) and u["q_droop_percent"] == pytest.approx(5.0)
    assert isl["demand_mw"] == pytest.approx(0.03)
    assert isl["p_max_sum_mw"] == 0.02
    assert any("above the units' sum of p_max_mw" in p for p in isl["problems"])
    # lossless f: 50 - mp * (demand - p_ref), mp = 0.03 * 50 / 0.1 Hz/MW, p_ref = 0
    assert isl["lossless_f_hz"] == pytest.approx(50.0 - 0.03 * 50 / 0.1 * 0.03)


def test_refusal_and_deenergised_buses():
    net = ppi.networks.cigre_lv_residential_island()
    net.droop.loc[2, "mp_hz_per_mw"] = -0.4
    line = net.line.index[net.line.to_bus == 19][0]
    net.line.loc[line, "in_service"] = False  # bus 19 has no unit: cut off
    out = ppi.diagnostic(net, report=False)
    assert out["validation"] == (
        "net.droop row 2, column 'mp_hz_per_mw': droop gain must be >= 0 (0: the unit "
        "holds f_ref_hz / vm_ref_pu), got -0.4"
    )
    assert out["deenergised_buses"] == [19]
    assert len(out["islands"]) == 1


def test_three_isochronous_units_every_refusal_and_runpp_message():
    net = ppi.networks.cigre_lv_residential_island()
    net.droop.loc[[0, 1, 2], "mp_hz_per_mw"] = 0.0
    out = ppi.diagnostic(net, report=False)
    with pytest.raises(ppi.DroopInputError) as info:
        ppi.runpp_droop(copy.deepcopy(net))
    assert out["validation"] == str(info.value)  # before: "passes"
    assert len(out["refusals"]) == 2  # rows 1 and 2 are each a second isochronous unit
    assert out["refusals"][0] == str(info.value)
    assert "net.droop row 2, column 'mp_hz_per_mw': a second isochronous" in out["refusals"][1]
    assert net.droop.mp_hz_per_mw.tolist()[:3] == [0.0, 0.0, 0.0]


def test_two_independent_faults_both_reported(capsys):
    net = ppi.networks.cigre_lv_residential_island()
    net.load.loc[3, "bus"] = 999
    net.droop.loc[4, "nq_pu_per_mvar"] = -1.0
    out = ppi.diagnostic(net)
    assert out["refusals"] == [
        "net.load row 3, column 'bus': bus 999 does not exist in net.bus",
        "net.droop row 4, column 'nq_pu_per_mvar': droop gain must be >= 0 (0: the unit "
        "holds f_ref_hz / vm_ref_pu), got -1.0",
    ]
    text = capsys.readouterr().out
    assert "validation: refused (2)" in text and "bus 999 does not exist" in text


def test_voltage_collapsing_gains_flagged():
    net = ppi.networks.cigre_lv_residential_island()
    nq = net.droop.nq_pu_per_mvar.values.copy()
    (isl,) = ppi.diagnostic(net, report=False)["islands"]
    q_load = net.load.q_mvar.sum()
    # one voltage V at every unit: sum_d (1 - V) / nq_d = Q_load  ->  V = 1 - Q / sum(1/nq)
    assert isl["lossless_vm_pu"] == pytest.approx(1 - q_load / np.sum(1 / nq))
    assert isl["problems"] == []
    net.droop["nq_pu_per_mvar"] *= 30  # runpp_droop diverges at the nose
    (isl,) = ppi.diagnostic(net, report=False)["islands"]
    assert isl["lossless_vm_pu"] == pytest.approx(1 - q_load / np.sum(1 / (30 * nq)))
    assert isl["lossless_vm_pu"] < 0
    assert any("voltage collapse" in p and "[0.9, 1.1] pu" in p for p in isl["problems"])


def test_negative_q_max_reported_against_reactive_demand():
    net = ppi.networks.cigre_lv_residential_island()
    net.droop["q_max_mvar"] = -0.01  # every unit must absorb: -0.06 MVAr for 0.0637 demand
    (isl,) = ppi.diagnostic(net, report=False)["islands"]
    assert any("above the units' sum of q_max_mvar -0.06" in p for p in isl["problems"])


def test_droop_percent_problem_names_expected_range():
    net = empty_network()
    b = [pp.create_bus(net, 0.4) for _ in range(2)]
    pp.create_line(net, b[0], b[1], 0.1, "NAYY 4x150 SE")
    pp.create_load(net, b[1], p_mw=0.05, q_mvar=0.01)
    pp.create_sgen(net, b[0], p_mw=0.0, sn_mva=0.1)
    ppi.convert_to_droop(net, "sgen", p_droop_percent=0.2, q_droop_percent=5.0)
    (isl,) = ppi.diagnostic(net, report=False)["islands"]
    assert any("P-f droop 0.2 % of its rating, expected 0.5..20 %" in p for p in isl["problems"])
