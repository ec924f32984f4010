"""Grid-connected islands: an island with an in-service ext_grid (or slack gen) runs at
net.f_hz with the ext_grid as slack, its droop units inject their laws at that frequency and
their voltages; pandapower gens are PV buses (optionally with Q limits) in islands too.

Strong references: on plain pandapower nets (no droop unit) runpp_droop equals pp.runpp; a
grid-connected droop solution frozen into sgens and re-solved by pp.runpp gives the same
voltages; newton and nested agree.
"""

from __future__ import annotations

import copy
import functools
import warnings

import numpy as np
import pandapower as pp
import pandapower.networks as pn
import pandas as pd
import pytest
from conftest import input_tables_json, two_island_net
from helpers import assert_reference, fresh

import pp_islanded as ppi

ALGORITHMS = ["newton", "nested"]


def solve(net, algorithm="newton", **kwargs):
    out = copy.deepcopy(net)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        ppi.runpp_droop(out, algorithm=algorithm, **kwargs)
    return out


def assert_same_as_pandapower(ref, got, atol=1e-8):
    np.testing.assert_allclose(got.res_bus.vm_pu, ref.res_bus.vm_pu, atol=atol, rtol=0)
    np.testing.assert_allclose(
        got.res_bus.va_degree, ref.res_bus.va_degree, atol=1e3 * atol, rtol=0
    )
    np.testing.assert_allclose(
        got.res_bus[["p_mw", "q_mvar"]], ref.res_bus[["p_mw", "q_mvar"]], atol=1e3 * atol, rtol=0
    )
    for table in ("res_ext_grid", "res_gen"):
        if len(ref[table]):
            np.testing.assert_allclose(
                got[table][["p_mw", "q_mvar"]],
                ref[table][["p_mw", "q_mvar"]],
                atol=1e3 * atol,
                rtol=0,
            )
    if len(ref.res_gen):
        np.testing.assert_allclose(
            got.res_gen[["vm_pu", "va_degree"]],
            ref.res_gen[["vm_pu", "va_degree"]],
            atol=1e3 * atol,
            rtol=0,
        )
    if len(ref.res_line):
        np.testing.assert_allclose(
            got.res_line[["p_from_mw", "q_to_mvar", "i_ka"]],
            ref.res_line[["p_from_mw", "q_to_mvar", "i_ka"]],
            atol=1e3 * atol,
            rtol=0,
        )


def q_limited_case30():
    net = fresh(pn.case30)
    net.gen["max_q_mvar"] = np.minimum(net.gen.max_q_mvar, 10.0)  # binds at every gen
    return net


def zip_case9():
    """ZIP loads at a gen bus and at the ext_grid bus (the gens' Q must count them at their
    real voltage, as pandapower does)."""
    net = fresh(pn.case9)
    pp.create_load(
        net, net.gen.bus.iloc[0], p_mw=20, q_mvar=10, const_z_p_percent=50, const_z_q_percent=50
    )
    pp.create_load(
        net,
        net.ext_grid.bus.iloc[0],
        p_mw=20,
        q_mvar=10,
        const_i_p_percent=50,
        const_i_q_percent=50,
    )
    return net


PLAIN_NETS = {
    "example_simple": functools.partial(fresh, pn.example_simple),
    "case9": functools.partial(fresh, pn.case9),
    "case14": functools.partial(fresh, pn.case14),
    "case30_q_limited": q_limited_case30,
    "mv_oberrhein": functools.partial(fresh, pn.mv_oberrhein),
    "case9_zip": zip_case9,
}


# ---------------------------------------------------------------- plain pandapower nets
@pytest.mark.parametrize("algorithm", ALGORITHMS)
@pytest.mark.parametrize("enforce_q_lims", [False, True])
@pytest.mark.parametrize(
    "name",
    # mv_oberrhein: the same check on a larger net (179 buses), in the full suite
    [pytest.param(n, marks=pytest.mark.slow) if n == "mv_oberrhein" else n for n in PLAIN_NETS],
)
def test_plain_pandapower_net_equals_runpp(name, enforce_q_lims, algorithm):
    """No droop table at all: the net is grid-connected and runpp_droop is pp.runpp."""
    net = PLAIN_NETS[name]()
    ref = copy.deepcopy(net)
    pp.runpp(ref, enforce_q_lims=enforce_q_lims, tolerance_mva=1e-10)
    got = solve(net, algorithm, enforce_q_lims=enforce_q_lims, tolerance_mva=1e-10)
    assert got.converged
    assert_same_as_pandapower(ref, got)
    assert got.res_island.grid_connected.all()
    assert (got.res_island.f_hz == net.f_hz).all()
    np.testing.assert_allclose(
        got.res_island.p_grid_mw.sum(),
        ref.res_ext_grid.p_mw.sum() + ref.res_gen.p_mw[ref.gen.slack].sum(),
        atol=1e-6,
    )


def test_q_limits_bind_in_the_reference_case():
    """The q_limited case really exercises the limits (else the test above is weak)."""
    net = q_limited_case30()
    got = solve(net, enforce_q_lims=True)
    np.testing.assert_allclose(got.res_gen.q_mvar, 10.0, atol=1e-9)
    assert got.res_droop_history.limit_pass.max() > 1
    free = solve(net)  # enforce_q_lims=False, pandapower's default: limits ignored
    assert (free.res_gen.q_mvar > 10.0 + 1e-3).any()


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_slack_gen_and_two_ext_grids_in_one_island(algorithm):
    net = fresh(pn.case9)  # its ext_grid -> a slack gen
    eg = net.ext_grid.iloc[0]
    net.ext_grid.in_service = False
    pp.create_gen(net, eg.bus, p_mw=0.0, vm_pu=eg.vm_pu, slack=True)
    pp.create_ext_grid(net, 4, vm_pu=1.01, va_degree=-2.0)  # a second slack in the island
    ref = copy.deepcopy(net)
    pp.runpp(ref, tolerance_mva=1e-10)
    got = solve(net, algorithm, tolerance_mva=1e-10)
    assert_same_as_pandapower(ref, got)
    assert len(got.res_island) == 1 and got.res_island.grid_connected.iloc[0]


def test_no_droop_unit_and_no_slack_is_still_refused():
    net = fresh(pn.example_simple)
    net.ext_grid.in_service = False
    with pytest.raises(ppi.DroopInputError, match=r"net\.droop: the net has no droop table"):
        ppi.runpp_droop(net)


# ---------------------------------------------------------------- droop units + grid
@pytest.fixture
def grid_cigre():
    return ppi.networks.cigre_lv_residential_grid_connected()


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_units_follow_their_laws_at_grid_frequency(grid_cigre, algorithm):
    net = solve(grid_cigre, algorithm)
    isl = net.res_island.iloc[0]
    assert isl.grid_connected and isl.f_hz == grid_cigre.f_hz
    # the laws at 50 Hz on the injections the frozen pandapower re-solve recovers
    assert_reference(net, algorithm)
    # the ext_grid supplies the rest: load + losses - units
    # the ext_grid supplies the rest, from the element tables: load + line losses - units
    p_eg = net.res_ext_grid.p_mw.iloc[0]
    loss = net.res_line.pl_mw.sum() + net.res_trafo.pl_mw.sum()
    p_units = net.res_droop.p_mw.sum()
    np.testing.assert_allclose(p_eg, net.res_load.p_mw.sum() + loss - p_units, atol=1e-8)
    np.testing.assert_allclose(isl.p_grid_mw, p_eg, atol=1e-12)
    assert p_eg > 0.05  # the units give (51 - 50)/mp each, less than the load


def test_newton_and_nested_agree_grid_connected(grid_cigre):
    a, b = solve(grid_cigre, "newton"), solve(grid_cigre, "nested")
    np.testing.assert_allclose(a.res_bus.vm_pu, b.res_bus.vm_pu, atol=1e-8)
    np.testing.assert_allclose(a.res_bus.va_degree, b.res_bus.va_degree, atol=1e-6)
    np.testing.assert_allclose(
        a.res_droop[["p_mw", "q_mvar"]], b.res_droop[["p_mw", "q_mvar"]], atol=1e-8
    )
    np.testing.assert_allclose(
        a.res_ext_grid[["p_mw", "q_mvar"]], b.res_ext_grid[["p_mw", "q_mvar"]], atol=1e-8
    )
    assert len(a.res_droop_history) - 1 <= 4  # Newton: quadratic, few steps


def test_frozen_units_as_sgens_give_the_same_voltages(grid_cigre):
    net = solve(grid_cigre)
    frozen = copy.deepcopy(grid_cigre)
    pp.create_sgens(
        frozen,
        grid_cigre.droop.bus.values,
        p_mw=net.res_droop.p_mw.values,
        q_mvar=net.res_droop.q_mvar.values,
    )
    del frozen["droop"]
    pp.runpp(frozen, tolerance_mva=1e-11)
    np.testing.assert_allclose(frozen.res_bus.vm_pu, net.res_bus.vm_pu, atol=1e-9)
    np.testing.assert_allclose(frozen.res_bus.va_degree, net.res_bus.va_degree, atol=1e-7)
    np.testing.assert_allclose(frozen.res_ext_grid.p_mw, net.res_ext_grid.p_mw, atol=1e-9)
    np.testing.assert_allclose(frozen.res_ext_grid.q_mvar, net.res_ext_grid.q_mvar, atol=1e-9)


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_pcc_transition(grid_cigre, algorithm):
    """Connected: f = net.f_hz, units on their laws at it; PCC open: the droop island of
    the study (the same as the net without the PCC), the PCC bus its own grid island."""
    connected = solve(grid_cigre, algorithm)
    opened = copy.deepcopy(grid_cigre)
    opened.switch.loc[opened.switch.name == "PCC", "closed"] = False
    islanded = solve(opened, algorithm)
    study = solve(ppi.networks.cigre_lv_residential_island(), algorithm)

    assert connected.res_island.f_hz.iloc[0] == 50.0
    assert list(islanded.res_island.grid_connected) == [False, True]
    f_island = islanded.res_island.f_hz.iloc[0]
    np.testing.assert_allclose(f_island, study.res_island.f_hz.iloc[0], atol=1e-9)
    assert f_island < 50.0 - 0.5  # the units now carry the whole load: f drops
    np.testing.assert_allclose(islanded.res_droop.p_mw, study.res_droop.p_mw, atol=1e-8)
    np.testing.assert_allclose(
        islanded.res_droop.p_mw.sum(),
        study.res_island.p_load_mw.iloc[0] + study.res_island.p_loss_mw.iloc[0],
        atol=2e-7,
    )  # tol_p_mw
    assert (islanded.res_droop.p_mw > connected.res_droop.p_mw + 1e-3).all()
    np.testing.assert_allclose(islanded.res_ext_grid.p_mw, 0.0, atol=1e-9)  # unloaded
    assert islanded.res_island.p_grid_mw.iloc[0] == 0.0


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_mixed_net_one_grid_island_one_droop_island(algorithm):
    net = two_island_net()
    pp.create_ext_grid(net, 5, vm_pu=1.0)  # the second feeder is grid-connected
    a = solve(net, algorithm)
    res = a.res_island
    assert list(res.grid_connected) == [False, True]
    assert res.f_hz.iloc[1] == 50.0 and res.f_hz.iloc[0] != 50.0
    # the droop island is unaffected by the other one being grid-connected
    alone = solve(two_island_net(), algorithm)
    np.testing.assert_allclose(res.f_hz.iloc[0], alone.res_island.f_hz.iloc[0], atol=1e-9)
    if algorithm == "nested":
        b = solve(net, "newton")
        # (the nested tolerances deliver |V| to about 1e-7 pu; issue 10: agree to 1e-6)
        np.testing.assert_allclose(a.res_bus.vm_pu, b.res_bus.vm_pu, atol=1e-6)
        np.testing.assert_allclose(a.res_droop.p_mw, b.res_droop.p_mw, atol=1e-7)  # tol_p_mw
        np.testing.assert_allclose(a.res_island.f_hz, b.res_island.f_hz, atol=1e-6)


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_isochronous_unit_runs_on_base_load_when_grid_connected(grid_cigre, algorithm):
    grid_cigre.droop.loc[3, ["mp_hz_per_mw", "p_ref_mw"]] = 0.0, 0.012
    grid_cigre.droop.loc[3, "f_ref_hz"] = 50.0
    grid_cigre.droop.loc[4, ["mp_hz_per_mw", "p_ref_mw", "p_max_mw"]] = 0.0, 0.03, 0.02
    net = solve(grid_cigre, algorithm)
    assert net.res_droop.p_mw.at[3] == pytest.approx(0.012, abs=1e-12)
    assert net.res_droop.p_mw.at[4] == pytest.approx(0.02, abs=1e-12)  # p_ref above p_max
    assert net.res_droop.at_p_max.at[4]
    assert net.res_island.f_hz.iloc[0] == 50.0


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_droop_limits_hold_when_grid_connected(grid_cigre, algorithm):
    grid_cigre.droop["p_max_mw"] = 0.015  # the laws ask for up to 0.025 MW at 50 Hz
    grid_cigre.droop["q_max_mvar"] = 0.004
    net = solve(grid_cigre, algorithm)
    r = net.res_droop
    assert (r.p_mw <= 0.015 + 1e-12).all() and r.at_p_max.sum() >= 3
    assert (r.q_mvar <= 0.004 + 1e-9).all() and r.at_q_max.any()


# ---------------------------------------------------------------- gens in droop islands
@pytest.fixture
def cigre_with_gen(cigre):
    net = copy.deepcopy(cigre)
    bus = int(net.bus.index[net.bus.name == "Bus R11"][0])
    pp.create_gen(net, bus, p_mw=0.02, vm_pu=1.0, min_q_mvar=-0.03, max_q_mvar=0.03)
    return net


def test_pv_gen_in_a_droop_island_newton_and_nested_agree(cigre_with_gen, cigre):
    a, b = solve(cigre_with_gen, "newton"), solve(cigre_with_gen, "nested")
    for net in (a, b):
        assert net.res_gen.p_mw.iloc[0] == pytest.approx(0.02, abs=1e-9)
        assert net.res_gen.vm_pu.iloc[0] == pytest.approx(1.0, abs=1e-12)
        assert not net.res_island.grid_connected.iloc[0]
    np.testing.assert_allclose(a.res_bus.vm_pu, b.res_bus.vm_pu, atol=1e-8)
    np.testing.assert_allclose(a.res_gen.q_mvar, b.res_gen.q_mvar, atol=1e-7)
    np.testing.assert_allclose(a.res_island.f_hz, b.res_island.f_hz, atol=1e-6)
    # the gen's fixed P relieves the droop units: f higher than without it
    assert a.res_island.f_hz.iloc[0] > solve(cigre).res_island.f_hz.iloc[0] + 0.1
    # the bus balance: droop units + gen = load + losses
    isl = a.res_island.iloc[0]
    np.testing.assert_allclose(
        isl.p_droop_mw + a.res_gen.p_mw.sum(), isl.p_load_mw + isl.p_loss_mw, atol=1e-9
    )


@pytest.mark.parametrize("second_gen", [False, True])
def test_pv_gen_q_limit_in_a_droop_island(cigre_with_gen, second_gen):
    """The gen that carries the nested method's temporary slack hits its limit: nested
    pins it and moves the slack (to the second gen, or to the droop bus with bisection)."""
    cigre_with_gen.gen["max_q_mvar"] = 0.01  # it wants ~0.05 MVAr at 1.0 pu
    if second_gen:
        bus = int(cigre_with_gen.bus.index[cigre_with_gen.bus.name == "Bus R15"][0])
        pp.create_gen(cigre_with_gen, bus, p_mw=0.01, vm_pu=0.99, min_q_mvar=-0.03, max_q_mvar=0.03)
    a = solve(cigre_with_gen, enforce_q_lims=True)
    b = solve(cigre_with_gen, "nested", enforce_q_lims=True)
    for net in (a, b):
        assert net.res_gen.q_mvar.iloc[0] == pytest.approx(0.01, abs=1e-9)
        assert net.res_gen.vm_pu.iloc[0] < 1.0 - 1e-3  # at its limit it no longer holds 1 pu
    np.testing.assert_allclose(a.res_bus.vm_pu, b.res_bus.vm_pu, atol=1e-7)
    np.testing.assert_allclose(a.res_gen.q_mvar, b.res_gen.q_mvar, atol=1e-7)
    np.testing.assert_allclose(a.res_island.f_hz, b.res_island.f_hz, atol=1e-6)
    unlimited = solve(cigre_with_gen)  # pandapower's default: limits not enforced
    assert unlimited.res_gen.q_mvar.iloc[0] > 0.02


def test_island_with_only_a_pv_gen_is_unsupplied_like_pandapower(two_islands):
    """A gen is no slack: an island with gens but neither droop unit nor ext_grid stays
    de-energised (pandapower sets such islands out of service too)."""
    two_islands.droop.loc[2, "in_service"] = False
    pp.create_gen(two_islands, 6, p_mw=0.01, vm_pu=1.0)
    with pytest.warns(UserWarning, match="de-energised"):
        ppi.runpp_droop(two_islands)
    assert two_islands.res_bus.vm_pu.loc[4:7].isna().all()
    assert len(two_islands.res_island) == 1


# ---------------------------------------------------------------- bad input, no side effects
def check_refused(net, match, **kwargs):
    before = input_tables_json(net)
    with pytest.raises(ppi.DroopInputError, match=match):
        ppi.runpp_droop(net, **kwargs)
    assert not net.converged
    assert len(net.res_island) == 0 and len(net.res_droop) == 0
    assert input_tables_json(net) == before


def test_bad_grid_element_inputs(grid_cigre):
    ppi.runpp_droop(grid_cigre)  # results to go stale
    assert grid_cigre.converged
    net = copy.deepcopy(grid_cigre)
    net.ext_grid.loc[0, "vm_pu"] = np.nan
    check_refused(net, r"net\.ext_grid row 0, column 'vm_pu': must be a finite number > 0")
    net = copy.deepcopy(grid_cigre)
    net.ext_grid.loc[0, "va_degree"] = np.inf
    check_refused(net, r"net\.ext_grid row 0, column 'va_degree': must be a finite number")
    net = copy.deepcopy(grid_cigre)
    pp.create_gen(net, 5, p_mw=0.01, vm_pu=1.0, min_q_mvar=0.02, max_q_mvar=0.01)
    check_refused(net, r"net\.gen row 0, column 'min_q_mvar': .* greater than max_q_mvar")
    net.gen.loc[0, ["min_q_mvar", "p_mw"]] = -0.01, np.nan
    check_refused(net, r"net\.gen row 0, column 'p_mw': must be a finite number")
    net = copy.deepcopy(grid_cigre)
    pp.create_gen(net, int(net.ext_grid.bus.iloc[0]), p_mw=0.01, vm_pu=1.02)
    check_refused(net, r"net\.gen, column 'vm_pu': .*different setpoints")


@pytest.mark.parametrize("k", [1.0, 2.0])
def test_voltage_holding_units_in_a_grid_connected_island(grid_cigre, k):
    """nq = 0 units hold their bus voltage next to the ext_grid (nested: as pandapower gens
    on the working copy, whose Q goes to the unit); several per island."""
    grid_cigre.droop.loc[0, "nq_pu_per_mvar"] = 0.0
    grid_cigre.droop.loc[3, ["nq_pu_per_mvar", "vm_ref_pu"]] = 0.0, 0.99
    a, b = solve(grid_cigre), solve(grid_cigre, "nested", k=k)
    for net in (a, b):
        np.testing.assert_allclose(net.res_droop.vm_pu.loc[[0, 3]], [1.0, 0.99], atol=1e-12)
    np.testing.assert_allclose(a.res_bus.vm_pu, b.res_bus.vm_pu, atol=1e-8)
    np.testing.assert_allclose(a.res_droop.q_mvar, b.res_droop.q_mvar, atol=1e-7)
    np.testing.assert_allclose(a.res_ext_grid.q_mvar, b.res_ext_grid.q_mvar, atol=1e-7)


def test_voltage_holding_unit_at_the_ext_grid_bus_is_refused(grid_cigre):
    r1 = int(grid_cigre.bus.index[grid_cigre.bus.name == "Bus R1"][0])
    ppi.create_droop(grid_cigre, r1, mp_hz_per_mw=50.0, nq_pu_per_mvar=0.0)  # fused with PCC
    check_refused(grid_cigre, r"net\.droop row 6, column 'nq_pu_per_mvar': .*ext_grid or gen")


def test_elements_at_out_of_service_buses_are_ignored_like_pandapower(cigre):
    plain = copy.deepcopy(cigre)
    ppi.runpp_droop(plain)
    dead = pp.create_bus(cigre, 0.4, in_service=False)
    pp.create_ext_grid(cigre, dead, vm_pu=np.nan)
    pp.create_gen(cigre, dead, p_mw=np.nan, vm_pu=1.0)
    ppi.runpp_droop(cigre)
    assert cigre.converged and not cigre.res_island.grid_connected.any()
    # the island is the one without those elements; their results are NaN, as pandapower's
    assert cigre.res_island.f_hz.iloc[0] == pytest.approx(plain.res_island.f_hz.iloc[0], abs=1e-12)
    np.testing.assert_allclose(
        cigre.res_bus.vm_pu.loc[plain.bus.index], plain.res_bus.vm_pu, rtol=0, atol=1e-12
    )
    assert np.isnan(cigre.res_bus.vm_pu.at[dead])


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_repeated_calls_and_init_results(grid_cigre, algorithm):
    before = input_tables_json(grid_cigre)
    first = solve(grid_cigre, algorithm)
    again = copy.deepcopy(first)
    ppi.runpp_droop(again, algorithm=algorithm, init="results")
    np.testing.assert_allclose(again.res_bus.vm_pu, first.res_bus.vm_pu, atol=1e-9)
    assert input_tables_json(grid_cigre) == before


def test_time_series_with_the_pcc_opening_half_way(grid_cigre):
    """run_timeseries(run=runpp_droop) through the transition: the PCC switch follows a
    profile (closed, then open); f is net.f_hz while connected, the droop f after."""
    from pandapower.control import ConstControl
    from pandapower.timeseries import DFData, OutputWriter, run_timeseries

    steps = 6
    pcc = grid_cigre.switch.index[grid_cigre.switch.name == "PCC"][0]
    closed = pd.DataFrame({"closed": [True] * 3 + [False] * 3})
    ConstControl(
        grid_cigre,
        "switch",
        "closed",
        element_index=[pcc],
        data_source=DFData(closed),
        profile_name=["closed"],
    )
    ow = OutputWriter(grid_cigre, time_steps=range(steps), log_variables=[])
    ow.log_variable("res_island", "f_hz", index=[0])
    ow.log_variable("res_ext_grid", "p_mw")
    run_timeseries(grid_cigre, time_steps=range(steps), run=ppi.runpp_droop, verbose=False)
    f = ow.output["res_island.f_hz"][0].values
    np.testing.assert_array_equal(f[:3], 50.0)
    np.testing.assert_allclose(f[3:], 49.36875, atol=1e-4)  # the study's island
    p_grid = ow.output["res_ext_grid.p_mw"][0].values
    assert (p_grid[:3] > 0.07).all() and np.allclose(p_grid[3:], 0.0, atol=1e-9)
