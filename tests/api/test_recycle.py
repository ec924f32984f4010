"""runpp_droop reuses its model between calls only where injections and set-points alone
changed (net["_ppi_recycle"]); every recycled result equals a cold solve of a fresh copy."""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pandapower as pp
import pandas as pd
import pytest
from conftest import input_tables_json
from pandapower.control import ConstControl
from pandapower.timeseries import DFData, OutputWriter, run_timeseries

import pp_islanded as ppi
from pp_islanded.engine import KEY, Engine
from pp_islanded.exceptions import DroopInputError, IslandedNotConverged

#: columns compared with the cold solve (absolute tolerance; percent for loading)
COLUMNS = {
    ("res_bus", "vm_pu"): 1e-9,
    ("res_bus", "va_degree"): 1e-7,
    ("res_island", "f_hz"): 1e-9,
    ("res_droop", "p_mw"): 1e-9,
    ("res_droop", "q_mvar"): 1e-9,
    ("res_load", "p_mw"): 1e-9,
    ("res_line", "loading_percent"): 1e-7,
}


def assert_cold_equal(net) -> None:
    """``net``'s results equal a cold solve of a deepcopy (whose cache is empty)."""
    cold = copy.deepcopy(net)
    assert Engine.of(cold).entry is None
    ppi.runpp_droop(cold)
    assert not Engine.of(cold).last_hit
    for (table, column), atol in COLUMNS.items():
        np.testing.assert_allclose(
            net[table][column].values, cold[table][column].values, atol=atol, err_msg=column
        )


def vary(net, rng) -> None:
    net.load["p_mw"] = net.load.p_mw.values * (0.8 + 0.4 * rng.random(len(net.load)))
    net.load["q_mvar"] = net.load.q_mvar.values * (0.8 + 0.4 * rng.random(len(net.load)))
    net.droop.loc[net.droop.index[0], "p_ref_mw"] += 0.002


def test_fast_path_when_only_injections_change(meshed):
    rng = np.random.default_rng(0)
    ppi.runpp_droop(meshed)
    cache = Engine.of(meshed)
    assert cache.builds == 1 and not cache.last_hit
    for _ in range(3):
        vary(meshed, rng)
        meshed.sgen["p_mw"] = meshed.sgen.p_mw * 1.1
        meshed.droop.loc[meshed.droop.index[1], "vm_ref_pu"] += 0.002
        ppi.runpp_droop(meshed)
        assert cache.last_hit
        assert_cold_equal(meshed)
    assert cache.builds == 1 and cache.hits == 3


@pytest.mark.parametrize(
    "change",
    ["line_length", "switch", "droop_gain", "in_service", "f_hz", "ext_grid_free"],
)
def test_never_a_stale_model(two_islands, change):
    net = two_islands
    ppi.runpp_droop(net)
    if change == "line_length":
        net.line.loc[0, "length_km"] *= 3
    elif change == "switch":
        net.switch.loc[0, "closed"] = True
    elif change == "droop_gain":
        net.droop.loc[0, "mp_hz_per_mw"] *= 2
    elif change == "in_service":
        net.load.loc[0, "in_service"] = False
    elif change == "f_hz":
        net.f_hz = 60.0
        net.droop["f_ref_hz"] = 60.5
    else:  # a load p change alone: the fast path, still the cold answer
        net.load.loc[1, "p_mw"] *= 1.5
    ppi.runpp_droop(net)
    assert Engine.of(net).last_hit == (change == "ext_grid_free")
    assert_cold_equal(net)


def test_changes_between_steps_cigre(cigre):
    """Line length, switch and droop gain changed between steps, with load changes."""
    rng = np.random.default_rng(1)
    line = cigre.line.index[3]
    fb, tb = cigre.line.from_bus.at[line], cigre.line.to_bus.at[line]
    twin = pp.create_line_from_parameters(cigre, fb, tb, 0.1, 0.2, 0.08, 0.0, 0.3)
    switch = pp.create_switch(cigre, fb, twin, et="l", closed=False)
    ppi.runpp_droop(cigre)
    for change in ("load", "line", "load", "switch", "load", "gain", "load"):
        vary(cigre, rng)
        if change == "line":
            cigre.line.loc[line, "length_km"] *= 1.5
        elif change == "switch":
            cigre.switch.loc[switch, "closed"] = True
        elif change == "gain":
            cigre.droop.loc[cigre.droop.index[1], "nq_pu_per_mvar"] *= 1.3
        ppi.runpp_droop(cigre)
        assert Engine.of(cigre).last_hit == (change == "load")
        assert_cold_equal(cigre)


def test_bad_injection_refused_on_fast_path(meshed):
    ppi.runpp_droop(meshed)
    meshed.load.loc[meshed.load.index[0], "p_mw"] = np.nan
    with pytest.raises(DroopInputError, match="p_mw"):
        ppi.runpp_droop(meshed)
    assert not meshed.converged and len(meshed.res_island) == 0
    meshed.load.loc[meshed.load.index[0], "p_mw"] = 0.01
    meshed.droop.loc[meshed.droop.index[0], "f_ref_hz"] = 500.0
    with pytest.raises(DroopInputError, match="f_ref_hz"):
        ppi.runpp_droop(meshed)


def test_recycle_argument(meshed):
    ppi.runpp_droop(meshed)
    meshed.load["p_mw"] *= 1.1
    ppi.runpp_droop(meshed, recycle=False)
    assert not Engine.of(meshed).last_hit and Engine.of(meshed).entry is None
    ppi.runpp_droop(meshed)  # builds and keeps the model again
    meshed.load["p_mw"] *= 1.1
    ppi.runpp_droop(meshed, recycle={"trafo": False, "gen": False, "bus_pq": True})
    assert Engine.of(meshed).last_hit
    assert_cold_equal(meshed)
    ppi.runpp_droop(meshed, recycle={"trafo": True, "gen": False, "bus_pq": True})
    assert not Engine.of(meshed).last_hit
    # a recycle dict does not skip the check: a changed line still rebuilds
    meshed.line.loc[0, "length_km"] *= 2
    ppi.runpp_droop(meshed, recycle={"trafo": False, "gen": False, "bus_pq": True})
    assert not Engine.of(meshed).last_hit
    assert_cold_equal(meshed)


def test_option_change_rebuilds(meshed):
    ppi.runpp_droop(meshed)
    ppi.runpp_droop(meshed, trafo_model="pi")
    assert not Engine.of(meshed).last_hit


def test_failed_solve_leaves_no_cache(two_islands):
    net = two_islands
    ppi.runpp_droop(net)
    p0 = net.load.p_mw.copy()
    net.load["p_mw"] = p0 * 3
    with pytest.raises(IslandedNotConverged):
        ppi.runpp_droop(net, max_iteration=1, init="flat")
    assert Engine.of(net).entry is None and not net.converged
    net.load["p_mw"] = p0 * 1.2
    ppi.runpp_droop(net)
    assert not Engine.of(net).last_hit
    assert_cold_equal(net)


def test_cache_survives_copies_json_and_is_ignored(meshed):
    before = input_tables_json(meshed)
    ppi.runpp_droop(meshed)
    assert isinstance(meshed[KEY], Engine)
    assert input_tables_json(meshed) == before
    assert Engine.of(copy.deepcopy(meshed)).entry is None
    assert Engine.of(pickle.loads(pickle.dumps(meshed))).entry is None
    back = pp.from_json_string(pp.to_json(meshed))
    ppi.runpp_droop(back)
    np.testing.assert_allclose(back.res_bus.vm_pu, meshed.res_bus.vm_pu, atol=1e-9)


def test_const_control_on_droop_keeps_fast_path(meshed):
    steps = range(5)
    p_ref = pd.DataFrame({"p": 0.01 + 0.005 * np.arange(5)})
    ConstControl(
        meshed,
        "droop",
        "p_ref_mw",
        element_index=[0],
        profile_name=["p"],
        data_source=DFData(p_ref),
    )
    load = pd.DataFrame(
        {str(i): meshed.load.p_mw.values[i] * (1 + 0.05 * np.arange(5)) for i in range(2)}
    )
    ConstControl(
        meshed,
        "load",
        "p_mw",
        element_index=meshed.load.index[:2],
        profile_name=["0", "1"],
        data_source=DFData(load),
    )
    ow = OutputWriter(meshed, steps, output_path=None, log_variables=[("res_bus", "vm_pu")])
    run_timeseries(meshed, time_steps=steps, run=ppi.runpp_droop, verbose=False)
    cache = Engine.of(meshed)
    assert cache.builds == 1 and cache.hits >= 4
    # the last step equals a cold solve of the same inputs
    assert_cold_equal(meshed)
    vm = ow.output["res_bus.vm_pu"]
    assert vm.shape[0] == 5
    np.testing.assert_allclose(vm.iloc[-1].values, meshed.res_bus.vm_pu.values, atol=1e-12)


def test_batch_fast_path_equals_runpp_droop(cigre):
    """The StepSolver's fast path (no res_* writes) is taken and logs what runpp_droop
    writes for each step, solved cold on a fresh copy."""
    from pp_islanded.batch import StepSolver
    from pp_islanded.batch.profiles import validate_profiles
    from pp_islanded.batch.solver import parse_output, working_copy

    rng = np.random.default_rng(3)
    steps = pd.RangeIndex(4)
    scale = 0.7 + 0.6 * rng.random((4, len(cigre.load)))
    profiles = {
        "load.p_mw": pd.DataFrame(scale * cigre.load.p_mw.values, steps, cigre.load.index),
        "droop.p_ref_mw": pd.DataFrame(0.01 * rng.random((4, 2)), steps, cigre.droop.index[:2]),
    }
    index, targets = validate_profiles(cigre, profiles)
    outputs = parse_output(None)
    solver = StepSolver(working_copy(cigre), targets, outputs)
    for i, step in enumerate(index):
        got = solver.solve([t.values[i] for t in targets])
        if i > 0:
            assert solver._fast, "the fast path was not taken"
        cold = copy.deepcopy(cigre)
        for key, df in profiles.items():
            table, column = key.split(".")
            cold[table].loc[df.columns, column] = df.loc[step].values
        ppi.runpp_droop(cold)
        for spec, values in zip(outputs, got, strict=True):
            want = cold[spec.table][spec.column].reindex(solver.columns[spec.key])
            atol = 1e-7 if spec.column == "loading_percent" else 1e-9
            np.testing.assert_allclose(values, want.values, atol=atol, err_msg=spec.key)


@pytest.mark.parametrize(
    "change, hit",
    [
        ("replace_column", False),
        ("loc_parameter", False),
        ("object_column", False),
        ("dtype", False),
        ("new_row", False),
        ("name_only", True),
        ("replace_load_column", True),
        ("droop_set_point_loc", True),
    ],
)
def test_snapshot_change_detection(meshed, change, hit):
    """Every way of changing a parameter rebuilds (whatever pandas' block layout does);
    names and injections alone keep the recycle path."""
    ppi.runpp_droop(meshed)
    if change == "replace_column":
        meshed.line["length_km"] = meshed.line.length_km.values * 2
    elif change == "loc_parameter":
        meshed.line.loc[meshed.line.index[2], "r_ohm_per_km"] *= 2
    elif change == "object_column":
        meshed.trafo["tap_side"] = "lv"
        meshed.trafo["tap_pos"] = 1.0
        meshed.trafo["tap_neutral"] = 0.0
        meshed.trafo["tap_step_percent"] = 2.5
    elif change == "dtype":
        meshed.line["parallel"] = meshed.line.parallel.astype(float)
    elif change == "new_row":
        pp.create_load(meshed, meshed.bus.index[2], p_mw=0.01)
    elif change == "name_only":
        meshed.bus.loc[meshed.bus.index[0], "name"] = "renamed"
        meshed.load["p_mw"] *= 1.05
    elif change == "replace_load_column":
        meshed.load["q_mvar"] = meshed.load.q_mvar.values * 0.9
    else:
        meshed.droop.loc[meshed.droop.index[2], "q_ref_mvar"] = 0.01
    ppi.runpp_droop(meshed)
    assert Engine.of(meshed).last_hit == hit
    assert_cold_equal(meshed)


#: options refused on every call: (keyword, value, what the message starts with)
BAD_OPTIONS = [
    ("algorithm", "fbsw", "option 'algorithm': unknown algorithm"),
    ("init", "foo", "option 'init': unknown init"),
    ("trafo_model", "x", "option 'trafo_model'"),
    ("max_iteration", "auto", "option 'max_iteration': must be a positive integer"),
    ("max_iteration", 0, "option 'max_iteration': must be a positive integer"),
    ("tolerance_mva", -1.0, "option 'tolerance_mva': must be a finite number > 0"),
    ("tolerance_mva", float("nan"), "option 'tolerance_mva': must be a finite number > 0"),
    ("load_z_model", "rl", "option 'load_z_model': unknown load_z_model"),
    ("k", 0.5, "option 'k': the damping factor must be"),
    ("secondary", "voltage", "option 'secondary': unknown secondary control"),
    ("secondary_f_hz", 50.0, "option 'secondary_f_hz': a frequency target needs"),
]


@pytest.mark.parametrize("option, value, match", BAD_OPTIONS)
def test_a_bad_option_is_refused_alike_on_a_fresh_and_a_solved_net(cigre, option, value, match):
    """The recycled call (a net solved before, its model cached) validates the options as
    the first call does: the same DroopInputError naming the option, and no result of the
    earlier solve survives the refused call."""
    fresh = copy.deepcopy(cigre)
    with pytest.raises(DroopInputError, match=match) as cold_err:
        ppi.runpp_droop(fresh, **{option: value})
    ppi.runpp_droop(cigre)
    ppi.runpp_droop(cigre)  # the model is cached and reused now
    assert Engine.of(cigre).last_hit
    with pytest.raises(DroopInputError, match=match) as warm_err:
        ppi.runpp_droop(cigre, **{option: value})
    assert str(warm_err.value) == str(cold_err.value)
    assert warm_err.value.column == option
    assert not cigre.converged
    assert cigre.res_bus.vm_pu.isna().all() and cigre.res_island.empty
    ppi.runpp_droop(cigre)  # and the net solves again afterwards
    assert cigre.converged
