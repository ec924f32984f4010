"""Isochronous units (mp_hz_per_mw = 0) and voltage-holding units (nq_pu_per_mvar = 0).

An isochronous unit holds its island's frequency at f_ref_hz and carries whatever balances
the island; the other units droop around it. A unit with nq = 0 holds its bus voltage at
vm_ref_pu. Every case runs both algorithms; they must agree to 1e-6 pu, 1e-5 Hz and 1e-5 MW.
"""

from __future__ import annotations

import numpy as np
import pandapower as pp
import pytest
from conftest import meshed_mv_lv_net, two_island_net
from helpers import assert_algorithms_agree, assert_reference

import pp_islanded as ppi
from pp_islanded.engine import build_island_model, default_options
from pp_islanded.validate import validate_net

ALGORITHMS = ["newton", "nested"]
DG4 = 3  # net.droop index of DG4 (bus R10) in the CIGRE island


def cigre_iso(**dg4) -> pp.pandapowerNet:
    """The CIGRE island with DG4 isochronous at 50.0 Hz and ``{column: value}`` on DG4."""
    net = ppi.networks.cigre_lv_residential_island()
    net.droop.loc[DG4, "mp_hz_per_mw"] = 0.0
    net.droop.loc[DG4, "f_ref_hz"] = 50.0
    for column, value in dg4.items():
        net.droop.loc[DG4, column] = value
    return net


def solve_both(make) -> dict[str, pp.pandapowerNet]:
    """Solve a fresh ``make()`` with each algorithm and check that they agree."""
    nets = {}
    for algorithm in ALGORITHMS:
        net = make()
        ppi.runpp_droop(net, algorithm=algorithm)
        assert net.converged
        nets[algorithm] = net
    assert_algorithms_agree(nets["newton"], nets["nested"])
    for algorithm, net in nets.items():  # the laws on the recovered injections
        assert_reference(net, algorithm)
    return nets


def law_error_hz(net) -> np.ndarray:
    """|f_ref - mp (P - p_ref) - f| [Hz] of every unit (0 for an isochronous unit on f_ref)."""
    d, r = net.droop, net.res_droop
    f = net.res_island.f_hz.values[r.island.values]
    return np.abs(d.f_ref_hz - d.mp_hz_per_mw * (r.p_mw - d.p_ref_mw) - f).values


def q_law_error_pu(net) -> np.ndarray:
    d, r = net.droop, net.res_droop
    return np.abs(d.vm_ref_pu - d.nq_pu_per_mvar * (r.q_mvar - d.q_ref_mvar) - r.vm_pu).values


def test_cigre_dg4_isochronous_both_algorithms():
    nets = solve_both(cigre_iso)
    for algorithm, net in nets.items():
        assert net.res_island.f_hz.iloc[0] == 50.0, algorithm  # exactly f_ref
        assert law_error_hz(net).max() < 1e-9
        assert q_law_error_pu(net).max() < 1e-7
        others = net.droop.index != DG4
        d = net.droop[others]
        np.testing.assert_allclose(
            net.res_droop.p_mw[others],
            d.p_ref_mw + (d.f_ref_hz - 50.0) / d.mp_hz_per_mw,
            atol=1e-12,
        )
        # DG4 carries the rest: load plus losses minus the drooping units
        isl = net.res_island.iloc[0]
        rest = isl.p_load_mw + isl.p_loss_mw - net.res_droop.p_mw[others].sum()
        tol = 1e-8 if algorithm == "newton" else 2e-7  # nested: the slack's tol_p_mw = 1e-7
        assert net.res_droop.p_mw.at[DG4] == pytest.approx(rest, abs=tol)
        assert isl.p_droop_mw == pytest.approx(isl.p_load_mw + isl.p_loss_mw, abs=tol)
    # 51 Hz references: at 50 Hz the five drooping units give 95 kW, DG4 the rest
    assert nets["newton"].res_droop.p_mw.at[DG4] == pytest.approx(0.10097, abs=1e-5)
    assert len(nets["newton"].res_droop_history) - 1 <= 4  # Newton steps


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_two_isochronous_units_in_one_island_refused(algorithm):
    net = cigre_iso()
    net.droop.loc[1, "mp_hz_per_mw"] = 0.0
    with pytest.raises(
        ppi.DroopInputError, match=r"net\.droop row 3, column 'mp_hz_per_mw': a second isochronous"
    ):
        ppi.runpp_droop(net, algorithm=algorithm)
    assert not net.converged


def test_zero_gains_accepted_negative_refused():
    net = cigre_iso()
    net.droop.loc[0, "nq_pu_per_mvar"] = 0.0
    ppi.runpp_droop(net)
    assert net.converged
    net.droop.loc[0, "mp_hz_per_mw"] = -1e-3
    with pytest.raises(ppi.DroopInputError, match=r"row 0, column 'mp_hz_per_mw'.*>= 0"):
        ppi.runpp_droop(net)


def test_one_isochronous_unit_per_island_two_islands():
    def make():
        net = two_island_net()
        ppi.create_droop(net, 5, mp_hz_per_mw=0.0, nq_pu_per_mvar=3.0, f_ref_hz=50.1)
        net.droop.loc[0, "mp_hz_per_mw"] = 0.0  # island 0: unit at B0 isochronous
        return net

    for net in solve_both(make).values():
        assert list(net.res_island.f_hz) == [50.5, 50.1]
        assert law_error_hz(net).max() < 1e-9
        isl = net.res_island
        np.testing.assert_allclose(isl.p_droop_mw, isl.p_load_mw + isl.p_loss_mw, atol=2e-7)


def test_voltage_holding_unit_holds_its_bus_voltage():
    def make():
        net = ppi.networks.cigre_lv_residential_island()
        net.droop.loc[2, "nq_pu_per_mvar"] = 0.0
        net.droop.loc[2, "vm_ref_pu"] = 0.99
        return net

    for net in solve_both(make).values():
        bus = net.droop.bus.at[2]
        assert net.res_bus.vm_pu.at[bus] == pytest.approx(0.99, abs=1e-12)
        assert net.res_droop.vm_pu.at[2] == pytest.approx(0.99, abs=1e-12)
        others = net.droop.index != 2
        assert q_law_error_pu(net)[others].max() < 1e-7
        assert net.res_droop.q_mvar.at[2] > 0.04  # it supplies the feeder's reactive power


def test_isochronous_and_voltage_holding_unit_together():
    def make():
        return cigre_iso(nq_pu_per_mvar=0.0, vm_ref_pu=1.0)

    for net in solve_both(make).values():
        assert net.res_island.f_hz.iloc[0] == 50.0
        assert net.res_droop.vm_pu.at[DG4] == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_voltage_holding_units_same_bus_refused(algorithm):
    net = ppi.networks.cigre_lv_residential_island()
    net.droop.loc[2, "nq_pu_per_mvar"] = 0.0
    ppi.create_droop(
        net,
        net.droop.bus.at[2],
        mp_hz_per_mw=50.0,
        nq_pu_per_mvar=0.0,
        f_ref_hz=51.0,
        vm_ref_pu=1.01,
    )
    with pytest.raises(
        ppi.DroopInputError, match=r"row 6, column 'nq_pu_per_mvar': holds bus .* contradictory"
    ):
        ppi.runpp_droop(net, algorithm=algorithm)


def test_isochronous_unit_at_p_max_hands_the_frequency_back():
    nets = solve_both(lambda: cigre_iso(p_max_mw=0.06))
    for net in nets.values():
        r = net.res_droop
        assert r.at_p_max.at[DG4] and r.p_mw.at[DG4] == pytest.approx(0.06, abs=1e-12)
        f = net.res_island.f_hz.iloc[0]
        assert f < 50.0  # DG4 cannot hold 50 Hz: the drooping units set f
        others = net.droop.index != DG4
        assert law_error_hz(net)[others].max() < 1e-9


def test_isochronous_unit_reaches_p_max_during_the_iteration():
    """p_max between DG4's lossless share (98.8 kW) and its share with losses (~101 kW):
    the start holds 50 Hz, the losses push DG4 to its limit and f becomes free."""
    nets = solve_both(lambda: cigre_iso(p_max_mw=0.0995))
    for net in nets.values():
        assert net.res_droop.at_p_max.at[DG4]
        assert 49.9 < net.res_island.f_hz.iloc[0] < 50.0
    assert nets["newton"].res_droop_history.limit_pass.max() == 2


def test_isochronous_unit_leaves_p_min_to_hold_the_frequency():
    """Meshed net, G0 isochronous with p_min between its lossless share (2.495 MW) and its
    share with losses (2.529 MW): the start puts G0 at p_min (f free, above f_ref); the
    losses bring f below f_ref, G0 leaves p_min and holds 50.5 Hz again (Newton: 2 passes)."""

    def make():
        net = meshed_mv_lv_net()
        net.droop.loc[0, ["mp_hz_per_mw", "p_min_mw"]] = [0.0, 2.51]
        return net

    nets = solve_both(make)
    for net in nets.values():
        assert net.res_island.f_hz.iloc[0] == 50.5
        assert not net.res_droop.at_p_min.at[0]
        assert net.res_droop.p_mw.at[0] == pytest.approx(2.528961, abs=1e-5)
    assert nets["newton"].res_droop_history.limit_pass.max() == 2


def test_limit_rule_of_an_isochronous_unit():
    """The one rule (IslandModel.limit_droop): at a limit with f free, an isochronous unit
    stays while f lies on the side that asks beyond the limit and otherwise returns to
    holding f, never jumping to the opposite limit."""
    net = cigre_iso(p_min_mw=0.0, p_max_mw=0.06)
    model = build_island_model(net, validate_net(net), dict(default_options))
    vm = np.ones(model.n_bus)
    base = model.base_mva
    for f, state, expect in [(49.9, 1, 1), (50.1, 1, 0), (50.1, -1, -1), (49.9, -1, 0)]:
        p_state = np.zeros(6, dtype=np.int8)
        p_state[DG4] = state
        law = model.droop_pq(vm, np.array([f]))  # no p_fix: DG4 at a limit, f free
        new = model.limit_droop(*law, p_state, np.zeros(6, dtype=np.int8))
        assert new.p_state[DG4] == expect, (f, state)
    # holding f with P = p_fix: the usual rule against [p_min, p_max]
    p_fix = np.full(6, np.nan)
    for value, expect in [(0.07, 1), (0.03, 0), (-0.01, -1)]:
        p_fix[DG4] = value / base
        new = model.limit_droop(*model.droop_pq(vm, np.array([50.0]), p_fix))
        assert new.p_state[DG4] == expect, value


def test_voltage_holding_unit_at_q_max_releases_the_voltage_newton():
    net = ppi.networks.cigre_lv_residential_island()
    net.droop.loc[2, "nq_pu_per_mvar"] = 0.0
    net.droop.loc[2, "vm_ref_pu"] = 1.0
    net.droop.loc[2, "q_max_mvar"] = 0.02
    ppi.runpp_droop(net)
    r = net.res_droop
    assert r.at_q_max.at[2] and r.q_mvar.at[2] == pytest.approx(0.02, abs=1e-12)
    assert r.vm_pu.at[2] < 1.0  # it cannot hold 1 pu with 20 kVAr
    with pytest.raises(ppi.DroopInputError, match="does not support Q limits"):
        ppi.runpp_droop(net, algorithm="nested")


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_isochronous_island_infeasible(algorithm):
    net = cigre_iso()
    net.droop["p_max_mw"] = 0.030  # 180 kW for 193.8 kW of load
    with pytest.raises(ppi.IslandInfeasible, match=r"Island 0 .* by 0\.0138 MW") as info:
        ppi.runpp_droop(net, algorithm=algorithm)
    assert info.value.iterations == 0
    assert info.value.shortfall_mw == pytest.approx(0.0138, abs=1e-12)


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_isochronous_only_unit_infeasible(algorithm):
    net = ppi.networks.cigre_lv_residential_island()
    net.droop = net.droop.loc[[DG4]]
    net.droop.loc[DG4, "mp_hz_per_mw"] = 0.0
    net.droop.loc[DG4, "p_max_mw"] = 0.1
    with pytest.raises(ppi.IslandInfeasible, match=r"by 0\.0938 MW"):
        ppi.runpp_droop(net, algorithm=algorithm)


@pytest.mark.parametrize(
    "changes",
    [
        # isochronous DG4 holding 50 Hz with its Q on its rating's circle (dQ/dP_iso column)
        {(DG4, "mp_hz_per_mw"): 0.0, (DG4, "f_ref_hz"): 50.0, (DG4, "sn_mva"): 0.1012},
        # isochronous DG4 holding 50 Hz at q_max
        {(DG4, "mp_hz_per_mw"): 0.0, (DG4, "f_ref_hz"): 50.0, (DG4, "q_max_mvar"): 0.005},
        # a voltage-holding unit at p_max
        {(2, "nq_pu_per_mvar"): 0.0, (2, "p_max_mw"): 0.02},
        # isochronous DG4, voltage-holding DG1 and DG2 at p_max
        {
            (DG4, "mp_hz_per_mw"): 0.0,
            (DG4, "f_ref_hz"): 50.0,
            (0, "nq_pu_per_mvar"): 0.0,
            (0, "vm_ref_pu"): 1.01,
            (1, "p_max_mw"): 0.01,
        },
    ],
    ids=["iso-sn-circle", "iso-q-max", "vfix-p-max", "iso-vfix-p-max"],
)
def test_combinations_with_limits_agree(changes):
    def make():
        net = ppi.networks.cigre_lv_residential_island()
        for (row, column), value in changes.items():
            net.droop.loc[row, column] = value
        return net

    for net in solve_both(make).values():
        d, r = net.droop, net.res_droop
        free_p = ~(r.at_p_max | r.at_p_min).values
        assert law_error_hz(net)[free_p].max() < 1e-9
        hold = (d.nq_pu_per_mvar == 0).values & ~(r.at_q_max | r.at_q_min).values
        assert np.abs(r.vm_pu.values[hold] - d.vm_ref_pu.values[hold]).max(initial=0) < 1e-12
        if (d.mp_hz_per_mw == 0).any() and not r.at_p_max.at[DG4]:
            assert net.res_island.f_hz.iloc[0] == 50.0
