"""run_batch: every step equals a separate runpp_droop and pandapower's run_timeseries;
profiles are checked before anything runs; failed steps; the interrupt; the net unchanged."""

from __future__ import annotations

import copy
import re
import warnings

import numpy as np
import pandapower as pp
import pandas as pd
import pytest
from conftest import input_tables_json
from helpers import solve_step
from pandapower.control import ConstControl
from pandapower.timeseries import DFData, OutputWriter, run_timeseries

import pp_islanded as ppi
from pp_islanded.batch import DEFAULT_OUTPUT, StepSolver
from pp_islanded.engine import Engine

STEPS = 10
#: absolute tolerance per logged column (pu, degree, Hz, MW, MVAr; percent for loading)
ATOL = {"res_line.loading_percent": 1e-7}


def make_profiles(net, steps: int = STEPS, seed: int = 0) -> dict[str, pd.DataFrame]:
    """Load p and q, droop p_ref and vm_ref over ``steps`` steps (labels 100, 101, ...)."""
    rng = np.random.default_rng(seed)
    index = pd.RangeIndex(100, 100 + steps)
    scale = 0.6 + 0.4 * rng.random((steps, len(net.load)))
    return {
        "load.p_mw": pd.DataFrame(scale * net.load.p_mw.values, index, net.load.index),
        "load.q_mvar": pd.DataFrame(scale * net.load.q_mvar.values, index, net.load.index),
        "droop.p_ref_mw": pd.DataFrame(
            0.01 * rng.random((steps, 3)), index, net.droop.index[[0, 2, 4]]
        ),
        "droop.vm_ref_pu": pd.DataFrame(
            1.0 + 0.01 * rng.random((steps, 2)), index, net.droop.index[[1, 5]]
        ),
    }


def assert_step_equal(res: dict, net_step, step) -> None:
    for key in DEFAULT_OUTPUT:
        table, column = key.split(".")
        want = net_step[table][column]
        got = res[key].loc[step, want.index]
        np.testing.assert_allclose(got.values, want.values, atol=ATOL.get(key, 1e-9), err_msg=key)


@pytest.fixture
def profiles(cigre):
    return make_profiles(cigre)


def test_every_step_equals_a_separate_runpp_droop(cigre, profiles):
    res = ppi.run_batch(cigre, profiles, progress=False)
    steps = profiles["load.p_mw"].index
    assert set(res) == {*DEFAULT_OUTPUT, "converged"}
    assert res["converged"].all() and res["converged"].index.equals(steps)
    assert res["res_bus.vm_pu"].columns.equals(cigre.bus.index)
    assert res["res_droop.p_mw"].columns.equals(cigre.droop.index)
    for step in steps:
        assert_step_equal(res, solve_step(cigre, profiles, step), step)


def test_equals_run_timeseries_with_const_controls(cigre, profiles, tmp_path):
    ts = copy.deepcopy(cigre)
    for key, df in profiles.items():
        table, column = key.split(".")
        ConstControl(
            ts,
            table,
            column,
            element_index=df.columns,
            data_source=DFData(df),
            profile_name=df.columns,
        )
    steps = profiles["load.p_mw"].index
    ow = OutputWriter(ts, time_steps=steps, output_path=str(tmp_path), log_variables=[])
    for key in DEFAULT_OUTPUT:
        table, column = key.split(".")
        index = [0] if table == "res_island" else None
        ow.log_variable(table, column, index=index)
    run_timeseries(ts, time_steps=steps, run=ppi.runpp_droop, verbose=False)

    from_ctrl = ppi.profiles_from_controllers(ts)
    assert set(from_ctrl) == set(profiles)
    for key, df in profiles.items():
        pd.testing.assert_frame_equal(from_ctrl[key], df, check_names=False)
    res = ppi.run_batch(ts, from_ctrl, progress=False)
    for key in DEFAULT_OUTPUT:
        want = ow.output[key]
        got = res[key].loc[want.index, want.columns]
        np.testing.assert_allclose(got.values, want.values, atol=ATOL.get(key, 1e-9), err_msg=key)


def test_net_unchanged_inputs_and_results(cigre, profiles):
    ppi.runpp_droop(cigre)
    before = input_tables_json(cigre)
    results = {k: cigre[k].copy() for k in ("res_bus", "res_droop", "res_island", "res_line")}
    ppi.run_batch(cigre, profiles, progress=False)
    assert input_tables_json(cigre) == before
    for key, df in results.items():
        pd.testing.assert_frame_equal(cigre[key], df, check_exact=True, obj=key)


def test_time_steps_and_output_choose_rows_and_columns(cigre, profiles):
    steps = [105, 101, 103]
    res = ppi.run_batch(
        cigre,
        profiles,
        time_steps=steps,
        output=["res_bus.vm_pu", ("res_droop", "p_mw", [4, 0]), "res_load.p_mw"],
        progress=False,
    )
    assert list(res) == ["res_bus.vm_pu", "res_droop.p_mw", "res_load.p_mw", "converged"]
    assert res["res_droop.p_mw"].columns.tolist() == [4, 0]
    assert res["res_bus.vm_pu"].index.tolist() == steps
    for step in steps:
        one = solve_step(cigre, profiles, step)
        np.testing.assert_allclose(res["res_bus.vm_pu"].loc[step], one.res_bus.vm_pu, atol=1e-9)
        np.testing.assert_allclose(
            res["res_droop.p_mw"].loc[step], one.res_droop.p_mw.loc[[4, 0]], atol=1e-9
        )
        # the load follows the profile (constant-power loads)
        np.testing.assert_allclose(
            res["res_load.p_mw"].loc[step], profiles["load.p_mw"].loc[step], atol=1e-12
        )


def test_scaling_and_sgen_profiles(cigre):
    import pandapower as pp

    pp.create_sgen(cigre, int(cigre.load.bus.iloc[0]), p_mw=0.01)
    index = pd.RangeIndex(3)
    profiles = {
        "load.scaling": pd.DataFrame([[0.8], [1.0], [1.1]], index, [cigre.load.index[1]]),
        "sgen.p_mw": pd.DataFrame([[0.0], [0.02], [0.04]], index, cigre.sgen.index),
        "droop.f_ref_hz": pd.DataFrame([[51.0], [50.9], [51.1]], index, [3]),
    }
    res = ppi.run_batch(cigre, profiles, progress=False)
    for step in index:
        assert_step_equal(res, solve_step(cigre, profiles, step), step)


@pytest.fixture
def no_solve(monkeypatch):
    def fail(*args, **kwargs):
        raise AssertionError("solved before the input was checked")

    monkeypatch.setattr(StepSolver, "solve", fail)


@pytest.mark.parametrize(
    ("change", "table", "column", "match"),
    [
        (lambda p, n: p.update({"line.length_km": p["load.p_mw"]}), "line", "length_km", "unknown"),
        (lambda p, n: p.update({"load.in_service": p["load.p_mw"]}), "load", "in_service", "unk"),
        (lambda p, n: p.update({"loadp_mw": p["load.p_mw"]}), "loadp_mw", None, "unknown key"),
        (
            lambda p, n: p["load.p_mw"].rename(columns={n.load.index[0]: 999}, inplace=True),
            "load",
            "p_mw",
            "not in net.load",
        ),
        (
            lambda p, n: p.update({"sgen.p_mw": pd.DataFrame({0: [0.0] * STEPS})}),
            "sgen",
            "p_mw",
            "not in net.sgen",
        ),
        (
            lambda p, n: p.update({"droop.p_ref_mw": p["droop.p_ref_mw"].iloc[:-1]}),
            "droop",
            "p_ref_mw",
            "other time steps",
        ),
        (
            lambda p, n: p["load.q_mvar"].iloc.__setitem__((3, 1), np.nan),
            "load",
            "q_mvar",
            "time step 103",
        ),
        (
            lambda p, n: p["droop.vm_ref_pu"].iloc.__setitem__((0, 0), np.inf),
            "droop",
            "vm_ref_pu",
            "finite",
        ),
        (
            lambda p, n: p.update({"load.scaling": p["load.p_mw"].values}),
            "load",
            "scaling",
            "DataFrame",
        ),
    ],
    ids=[
        "other-column",
        "in-service",
        "no-dot",
        "element",
        "empty-table",
        "steps",
        "nan",
        "inf",
        "not-frame",
    ],
)
def test_invalid_profiles_raise_before_anything_runs(
    cigre, profiles, no_solve, change, table, column, match
):
    before = input_tables_json(cigre)
    change(profiles, cigre)
    with pytest.raises(ppi.DroopInputError, match=match) as info:
        ppi.run_batch(cigre, profiles, progress=False)
    assert info.value.table == table and info.value.column == column
    assert input_tables_json(cigre) == before


def test_invalid_time_steps_and_output(cigre, profiles, no_solve):
    with pytest.raises(ppi.DroopInputError, match=r"no rows for time steps \[7\]"):
        ppi.run_batch(cigre, profiles, time_steps=[100, 7], progress=False)
    with pytest.raises(ppi.DroopInputError, match="res_table.column"):
        ppi.run_batch(cigre, profiles, output=["bus.vm_pu"], progress=False)
    with pytest.raises(ppi.DroopInputError, match="nothing to run"):
        ppi.run_batch(cigre, {}, progress=False)
    with pytest.raises(ppi.DroopInputError, match="algorithm"):
        ppi.run_batch(cigre, profiles, algorithm="fast", progress=False)


@pytest.mark.parametrize(
    ("option", "value"),
    [("max_iteration", "auto"), ("tolerance_mva", -1.0), ("secondary", "voltage"), ("k", 0.5)],
)
def test_invalid_options_are_refused_before_any_step(cigre, profiles, no_solve, option, value):
    """The options every step solves with are checked once, up front, with the message of
    ``runpp_droop`` (naming the option), on the serial and the Dask path alike."""
    with pytest.raises(ppi.DroopInputError, match=f"option '{option}'"):
        ppi.run_batch(cigre, profiles, progress=False, **{option: value})


def faulty(cigre, profiles, bad_step: int = 104):
    """Unit limits that cover every step but ``bad_step``, whose load is doubled."""
    cigre.droop["p_max_mw"] = 0.05  # 300 kW of units for at most 194 kW of load
    faulty_profiles = {k: v.copy() for k, v in profiles.items()}
    faulty_profiles["load.p_mw"].loc[bad_step] *= 2.0
    return faulty_profiles


def test_a_failed_step_is_nan_and_the_others_as_without_it(cigre, profiles):
    bad = 104
    faulty_profiles = faulty(cigre, profiles, bad)
    with pytest.warns(UserWarning, match=r"1 of 10 time steps did not converge.*: 104\. ") as w:
        res = ppi.run_batch(cigre, faulty_profiles, progress=False)
    assert sum("did not converge" in str(x.message) for x in w) == 1
    assert res["converged"].tolist() == [s != bad for s in res["converged"].index]
    for key in DEFAULT_OUTPUT:
        assert res[key].loc[bad].isna().all(), key
    others = [s for s in profiles["load.p_mw"].index if s != bad]
    clean = ppi.run_batch(cigre, faulty_profiles, time_steps=others, progress=False)
    for key in DEFAULT_OUTPUT:
        np.testing.assert_allclose(
            res[key].loc[others].values, clean[key].values, atol=ATOL.get(key, 1e-9), err_msg=key
        )
    # and each of them equals a separate solve (the step after the fault starts cold)
    assert_step_equal(res, solve_step(cigre, faulty_profiles, bad + 1), bad + 1)


def test_raise_on_divergence_names_the_step(cigre, profiles):
    faulty_profiles = faulty(cigre, profiles, 106)
    before = input_tables_json(cigre)
    with pytest.raises(ppi.IslandInfeasible, match=r"time step 106") as info:
        ppi.run_batch(cigre, faulty_profiles, raise_on_divergence=True, progress=False)
    assert isinstance(info.value, ppi.IslandedNotConverged)
    assert info.value.time_step == 106
    assert input_tables_json(cigre) == before


def test_interrupt_leaves_the_net_as_it_was(cigre, profiles, monkeypatch):
    from pp_islanded.batch.block import BlockSolver

    ppi.runpp_droop(cigre)
    before = input_tables_json(cigre)
    res_bus = cigre.res_bus.copy()
    calls = []

    def interrupting(method):
        def wrapped(self, values):
            calls.append(1)
            if len(calls) == 3:  # the per-step solve, the block's check, the first chunk
                raise KeyboardInterrupt
            return method(self, values)

        return wrapped

    monkeypatch.setattr(StepSolver, "solve", interrupting(StepSolver.solve))
    monkeypatch.setattr(BlockSolver, "solve_chunk", interrupting(BlockSolver.solve_chunk))
    with pytest.raises(KeyboardInterrupt):
        ppi.run_batch(cigre, profiles, progress=False)
    assert len(calls) == 3
    assert input_tables_json(cigre) == before
    pd.testing.assert_frame_equal(cigre.res_bus, res_bus, check_exact=True)


def test_progress_bar_shows_steps_per_second(cigre, profiles, capsys):
    ppi.run_batch(cigre, profiles, time_steps=[100, 101], progress=True)
    err = capsys.readouterr().err
    assert "run_batch" in err and "2/2" in err and "step/s" in err
    ppi.run_batch(cigre, profiles, time_steps=[100, 101], progress=False)
    assert capsys.readouterr().err == ""


def test_profiles_from_controllers_rejects_what_the_batch_cannot_run(cigre):
    df = pd.DataFrame({0: [0.1, 0.2]})
    assert ppi.profiles_from_controllers(cigre) == {}
    ConstControl(
        cigre, "line", "length_km", element_index=[0], data_source=DFData(df), profile_name=[0]
    )
    with pytest.raises(ppi.DroopInputError, match="unknown key 'line.length_km'") as info:
        ppi.profiles_from_controllers(cigre)
    assert info.value.table == "controller"
    cigre.controller = cigre.controller.iloc[0:0]
    ConstControl(
        cigre,
        "load",
        "p_mw",
        element_index=[0],
        data_source=DFData(df),
        profile_name=[0],
        scale_factor=2.0,
    )
    ConstControl(cigre, "load", "p_mw", element_index=[1], data_source=DFData(df), profile_name=[0])
    prof = ppi.profiles_from_controllers(cigre)
    np.testing.assert_array_equal(prof["load.p_mw"].values, [[0.2, 0.1], [0.4, 0.2]])
    assert prof["load.p_mw"].columns.tolist() == [0, 1]
    ConstControl(cigre, "load", "p_mw", element_index=[1], data_source=DFData(df), profile_name=[0])
    with pytest.raises(ppi.DroopInputError, match="more than one ConstControl"):
        ppi.profiles_from_controllers(cigre)


def test_grid_connected_set_points():
    net = ppi.networks.cigre_lv_residential_grid_connected()
    index = pd.RangeIndex(3)
    profiles = {
        "ext_grid.vm_pu": pd.DataFrame([[1.0], [1.02], [0.99]], index, net.ext_grid.index),
        "load.p_mw": pd.DataFrame(
            np.outer([1.0, 0.7, 1.2], net.load.p_mw.values), index, net.load.index
        ),
    }
    res = ppi.run_batch(net, profiles, progress=False)
    for step in index:
        assert_step_equal(res, solve_step(net, profiles, step), step)


@pytest.mark.slow
def test_nested_algorithm(two_islands):
    """The nested loops (their own tolerances, 1e-7 MW) warm-started from the last step."""
    loads = two_islands.load.index
    profiles = {
        "load.p_mw": pd.DataFrame(
            np.outer([1.0, 1.1], two_islands.load.p_mw.values), [0, 1], loads
        ),
    }
    res = ppi.run_batch(two_islands, profiles, algorithm="nested", progress=False)
    assert res["res_island.f_hz"].shape == (2, 2)
    for step in (0, 1):
        one = solve_step(two_islands, profiles, step, algorithm="nested")
        for key in ("res_island.f_hz", "res_bus.vm_pu", "res_droop.p_mw"):
            table, column = key.split(".")
            np.testing.assert_allclose(
                res[key].loc[step, one[table].index], one[table][column], atol=1e-7, err_msg=key
            )


def slow_warnings(record) -> list[str]:
    return [str(w.message) for w in record if "solved one by one" in str(w.message)]


def test_paths_count_every_step_the_failed_ones_too(cigre, profiles):
    """10 steps, step 104 infeasible: the block solves 8, the first step and the failed
    one (handed back by the block) went through the per-step solver."""
    with pytest.warns(UserWarning, match="did not converge"):
        res = ppi.run_batch(cigre, faulty(cigre, profiles, 104), progress=False)
    assert res["converged"].sum() == STEPS - 1
    assert res["converged"].attrs["paths"] == {"block": STEPS - 2, "single": 2}


@pytest.mark.parametrize(
    "change, output, reason",
    [
        ("ward", ["res_bus.vm_pu", "res_load.p_mw"], r"\(no result writer covers the net\)"),
        ("q_lims", None, "because of: enforce_q_lims"),
        ("ext_grid", None, "profile 'ext_grid.vm_pu'"),
    ],
)
def test_one_warning_says_why_the_steps_go_one_by_one(cigre, profiles, change, output, reason):
    with warnings.catch_warnings(record=True) as record:  # the block path: no warning
        warnings.simplefilter("always")
        res = ppi.run_batch(cigre, profiles, progress=False)
    assert res["converged"].attrs["paths"] == {"block": STEPS - 1, "single": 1}
    assert slow_warnings(record) == []
    options = {"enforce_q_lims": True} if change == "q_lims" else {}
    if change == "ward":  # a table the result writer does not compute
        pp.create_ward(
            cigre, cigre.load.bus.iloc[1], ps_mw=0.005, qs_mvar=0.001, pz_mw=0.001, qz_mvar=0
        )
    elif change == "ext_grid":
        cigre = ppi.networks.cigre_lv_residential_grid_connected()
        index = profiles["load.p_mw"].index
        vm = 1.0 + 0.01 * np.linspace(-1, 1, STEPS)
        profiles = {"ext_grid.vm_pu": pd.DataFrame(vm[:, None], index, cigre.ext_grid.index)}
    with pytest.warns(UserWarning) as record:
        res = ppi.run_batch(cigre, profiles, output=output, progress=False, **options)
    assert res["converged"].all()
    assert res["converged"].attrs["paths"] == {"block": 0, "single": STEPS}
    said = slow_warnings(record)
    assert len(said) == 1
    assert re.search(rf"{STEPS} of {STEPS} time steps were solved one by one.*{reason}", said[0])


def test_the_block_covers_held_slots_and_virtual_impedances(cigre):
    from pp_islanded.batch.block_model import unsupported
    from pp_islanded.engine import Engine

    cigre.droop.loc[[1, 3], "nq_pu_per_mvar"] = 0.0
    cigre.droop.loc[2, "mp_hz_per_mw"] = 0.0
    cigre.droop.loc[4, ["r_virtual_ohm", "x_virtual_ohm"]] = [0.01, 0.05]
    ppi.runpp_droop(cigre)
    assert unsupported(Engine.of(cigre).entry.model, {}) is None


def test_secondary_control_every_step_equals_a_separate_runpp_droop(cigre, profiles):
    """run_batch with secondary frequency control (it raised KeyError 'secondary_signal' in
    the fast path): every step restored to net.f_hz and equal to its own solve."""
    res = ppi.run_batch(cigre, profiles, progress=False, secondary="frequency")
    assert res["converged"].all()
    np.testing.assert_allclose(res["res_island.f_hz"].values, cigre.f_hz, atol=1e-9)
    for step in profiles["load.p_mw"].index:
        assert_step_equal(res, solve_step(cigre, profiles, step, secondary="frequency"), step)


def _feature(net, name: str) -> dict:
    """Give the CIGRE island one model feature; returns the run_batch keywords it needs."""
    if name == "virtual":
        net.droop.loc[2, ["r_virtual_ohm", "x_virtual_ohm"]] = [0.01, 0.05]
    elif name == "isochronous":
        net.droop.loc[2, "mp_hz_per_mw"] = 0.0
    elif name == "voltage-holding":
        net.droop.loc[1, "nq_pu_per_mvar"] = 0.0
    elif name == "dependent":
        ppi.create_load_dependencies(net, net.load.index[:3], vm_exponent_p=1.2, kpf=1.0)
    elif name == "series_rl":
        net.load["const_z_p_percent"] = net.load["const_z_q_percent"] = 40.0
        return {"load_z_model": "series_rl"}
    elif name == "secondary":
        return {"secondary": "frequency"}
    elif name == "logged":
        return {"output": [*DEFAULT_OUTPUT, "res_load.p_mw", "res_bus.p_mw"]}
    return {}


FEATURES = ["virtual", "isochronous", "voltage-holding", "dependent", "series_rl", "secondary"]


@pytest.mark.parametrize("name", [*FEATURES, "logged"])
def test_every_feature_takes_the_fast_path_and_equals_runpp_droop(
    cigre, profiles, monkeypatch, name
):
    """With any model feature or further logged column the steps after the first are
    solved on the cached model (the pipeline runs once, for the first step), and every
    step equals a separate runpp_droop of it."""
    kwargs = _feature(cigre, name)
    calls = []
    real = Engine.run
    monkeypatch.setattr(Engine, "run", lambda *a, **k: calls.append(1) or real(*a, **k))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the per-step path's warning
        res = ppi.run_batch(cigre, profiles, progress=False, **kwargs)
    monkeypatch.undo()
    assert res["converged"].all() and len(calls) == 1
    if name in ("dependent", "series_rl", "virtual"):  # the block path
        assert res["converged"].attrs["paths"] == {"block": STEPS - 1, "single": 1}
    options = {k: v for k, v in kwargs.items() if k != "output"}
    for step in profiles["load.p_mw"].index:
        one = solve_step(cigre, profiles, step, **options)
        for key in res:
            if key == "converged":
                continue
            table, column = key.split(".")
            want = one[table][column]
            got = res[key].loc[step, want.index]
            np.testing.assert_allclose(got.values, want.values, atol=1e-8, err_msg=key)


def test_a_warm_step_through_runpp_droop_tightens_its_tolerance_once(monkeypatch):
    """Steps that go through runpp_droop (a motor: no fast result writer) are recycled
    solves that iterate to tolerance_mva x 1e-3 or the cold solve's floor, whichever is
    larger; the batch used to pass that tightened tolerance in and runpp_droop tightened it
    again (to 3.4e-11 here instead of 1e-9)."""
    import pp_islanded.engine.engine as run_mod
    from pp_islanded.engine.cache import WARM_TOLERANCE_FACTOR

    net = ppi.networks.cigre_lv_residential_island()
    pp.create_motor(net, net.load.bus.iloc[0], pn_mech_mw=0.005, cos_phi=0.9)
    index = pd.RangeIndex(6)
    scale = np.linspace(0.8, 1.2, len(index))[:, None]
    profiles = {"load.p_mw": pd.DataFrame(scale * net.load.p_mw.values, index, net.load.index)}
    tolerances = []
    real = run_mod.solve_newton
    monkeypatch.setattr(
        run_mod,
        "solve_newton",
        lambda model, **kw: tolerances.append(kw["tolerance_mva"]) or real(model, **kw),
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = ppi.run_batch(net, profiles, progress=False, tolerance_mva=1e-6)
    assert res["converged"].all()
    assert len(tolerances) == len(index)  # one solve per step: none failed and retried
    assert tolerances[0] == 1e-6  # the first step, cold
    np.testing.assert_allclose(tolerances[1:], 1e-6 * WARM_TOLERANCE_FACTOR, rtol=1e-12)
