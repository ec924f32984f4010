"""The recycle path's result writer (pp_islanded.results.writer): after a recycled solve
every res_* table is exactly what a cold solve of a deepcopy writes (values, index, columns,
dtypes), a failed recycled solve leaves what a cold failure leaves, and a time series with
ConstControls on loads and droop set-points equals cold single solves step by step."""

from __future__ import annotations

import copy
import warnings

import numpy as np
import pandapower as pp
import pandas as pd
import pytest
from conftest import meshed_mv_lv_net
from pandapower.control import ConstControl
from pandapower.timeseries import DFData, OutputWriter, run_timeseries

import pp_islanded as ppi
from pp_islanded.engine import Engine
from pp_islanded.exceptions import DroopInputError, IslandedNotConverged


def rich_net() -> pp.pandapowerNet:
    """Lines, a 2- and a 3-winding trafo, line / trafo / bus-bus / impedance / open
    switches, sgens, a storage, a PV gen, an impedance, shunts, ZIP loads, three islands
    (two droop-only, one grid-connected) and a dead bus."""
    net = meshed_mv_lv_net()
    mv, lv = list(net.bus.index[:5]), list(net.bus.index[5:9])
    b10 = pp.create_bus(net, 10.0, name="T3 MV")
    b04 = pp.create_bus(net, 0.4, name="T3 LV")
    pp.create_transformer3w_from_parameters(
        net,
        mv[1],
        b10,
        b04,
        vn_hv_kv=20.0,
        vn_mv_kv=10.0,
        vn_lv_kv=0.4,
        sn_hv_mva=1.0,
        sn_mv_mva=0.6,
        sn_lv_mva=0.4,
        vk_hv_percent=6.0,
        vk_mv_percent=5.0,
        vk_lv_percent=4.0,
        vkr_hv_percent=0.5,
        vkr_mv_percent=0.4,
        vkr_lv_percent=0.3,
        pfe_kw=1.0,
        i0_percent=0.2,
    )
    pp.create_load(net, b10, p_mw=0.15, q_mvar=0.05)
    pp.create_load(net, b04, p_mw=0.05, q_mvar=0.01)
    pp.create_switch(net, mv[0], 0, et="l", closed=True)
    pp.create_switch(net, mv[2], 0, et="t", closed=True)
    bb = pp.create_bus(net, 20.0, name="BB")
    pp.create_switch(net, mv[4], bb, et="b", closed=True)
    pp.create_load(net, bb, p_mw=0.05, q_mvar=0.01)
    bz = pp.create_bus(net, 20.0, name="BZ")
    pp.create_switch(net, mv[3], bz, et="b", closed=True, z_ohm=0.5)
    pp.create_load(net, bz, p_mw=0.04, q_mvar=0.01)
    dead = pp.create_bus(net, 20.0, name="dead")
    pp.create_switch(net, mv[4], dead, et="b", closed=False)
    pp.create_load(net, dead, p_mw=0.02, q_mvar=0.0)
    bi = pp.create_bus(net, 20.0, name="BI")
    pp.create_impedance(net, mv[3], bi, rft_pu=0.01, xft_pu=0.02, sn_mva=1.0)
    pp.create_load(net, bi, p_mw=0.03, q_mvar=0.01)
    pp.create_sgen(net, lv[2], p_mw=0.03, q_mvar=0.01)
    pp.create_storage(net, lv[1], p_mw=0.02, max_e_mwh=0.1, q_mvar=0.005)
    pp.create_gen(net, b10, p_mw=0.05, vm_pu=1.0)
    f = [pp.create_bus(net, 0.4, name=f"F{i}") for i in range(3)]
    for a, b in ((0, 1), (1, 2)):
        pp.create_line_from_parameters(net, f[a], f[b], 0.1, 0.2, 0.08, 0.0, 0.3)
    pp.create_load(net, f[1], p_mw=0.02, q_mvar=0.005)
    pp.create_load(net, f[2], p_mw=0.03, q_mvar=0.01)
    ppi.create_droop(net, f[0], mp_hz_per_mw=20.0, nq_pu_per_mvar=2.0, f_ref_hz=50.4)
    g = [pp.create_bus(net, 0.4, name=f"G{i}") for i in range(2)]
    pp.create_line_from_parameters(net, g[0], g[1], 0.1, 0.2, 0.08, 0.0, 0.3)
    pp.create_ext_grid(net, g[0])
    pp.create_load(net, g[1], p_mw=0.02, q_mvar=0.01)
    ppi.create_droop(net, g[1], mp_hz_per_mw=20.0, nq_pu_per_mvar=2.0, f_ref_hz=50.0)
    return net


def solve(net, **kwargs) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # the dead bus
        ppi.runpp_droop(net, **kwargs)


def result_tables(net) -> dict[str, pd.DataFrame]:
    """Every res_* DataFrame (the iteration history aside) and net.island."""
    out = {k: v for k, v in net.items() if k.startswith("res_") and isinstance(v, pd.DataFrame)}
    out.pop("res_droop_history", None)
    out["island"] = net["island"]
    return out


def tolerance(column: str) -> float:
    """1e-9 [pu, Hz, MW, MVAr, kA, degree]; percent columns 1e-7 (1e-9 of 100 %): both
    solves stop within the Newton tolerance, not at the same bits."""
    return 1e-7 if column.endswith("_percent") else 1e-9


def assert_tables_equal(got: dict, want: dict) -> None:
    assert sorted(got) == sorted(want)
    for name, a in got.items():
        b = want[name]
        assert list(a.columns) == list(b.columns), name
        pd.testing.assert_index_equal(a.index, b.index, exact=True, obj=name)
        pd.testing.assert_series_equal(a.dtypes, b.dtypes, obj=name)
        for column in a.columns:
            x, y = a[column].to_numpy(), b[column].to_numpy()
            if x.dtype.kind == "f":
                np.testing.assert_allclose(
                    x, y, rtol=0, atol=tolerance(column), err_msg=f"{name}.{column}"
                )
            else:
                np.testing.assert_array_equal(x, y, err_msg=f"{name}.{column}")


def assert_cold_tables(net) -> None:
    cold = copy.deepcopy(net)
    solve(cold)
    assert not Engine.of(cold).last_hit
    assert_tables_equal(result_tables(net), result_tables(cold))


def vary(net, rng) -> None:
    for table in ("load", "sgen", "storage"):
        k = 0.8 + 0.4 * rng.random(len(net[table]))
        net[table]["p_mw"] = net[table].p_mw.values * k
        net[table]["q_mvar"] = net[table].q_mvar.values * k
    net.droop.loc[net.droop.index[1], "p_ref_mw"] += 0.01
    net.droop.loc[net.droop.index[2], "vm_ref_pu"] += 0.001


@pytest.mark.parametrize("trafo_model", ["t", "pi"])
def test_recycled_tables_equal_cold(trafo_model):
    net = rich_net()
    solve(net, trafo_model=trafo_model)
    cache = Engine.of(net)
    assert cache.entry.writer is not None, "no recycle writer for this net"
    rng = np.random.default_rng(5)
    for _ in range(3):
        vary(net, rng)
        solve(net, trafo_model=trafo_model)
        assert cache.last_hit and cache.last_fast_write
        cold = copy.deepcopy(net)
        solve(cold, trafo_model=trafo_model)
        assert_tables_equal(result_tables(net), result_tables(cold))
    assert cache.builds == 1 and cache.fast_writes == 3


def test_recycled_tables_equal_cold_cigre(cigre):
    ppi.runpp_droop(cigre)
    rng = np.random.default_rng(6)
    for _ in range(2):
        vary(cigre, rng)
        ppi.runpp_droop(cigre)
        assert Engine.of(cigre).last_fast_write
        assert_cold_tables(cigre)


def test_uncovered_element_keeps_cold_writer(meshed):
    """A ward has no recycle writer: the recycle path still solves, writing cold."""
    pp.create_ward(meshed, meshed.bus.index[1], ps_mw=0.01, qs_mvar=0.0, pz_mw=0.0, qz_mvar=0.0)
    ppi.runpp_droop(meshed)
    assert not Engine.of(meshed).entry.writer
    meshed.load["p_mw"] *= 1.1
    ppi.runpp_droop(meshed)
    assert Engine.of(meshed).last_hit and not Engine.of(meshed).last_fast_write
    assert_cold_tables(meshed)


def test_writer_failure_falls_back_to_the_cold_writer(meshed, monkeypatch):
    ppi.runpp_droop(meshed)
    assert Engine.of(meshed).entry.writer

    def broken(*args, **kwargs):
        raise RuntimeError("broken writer")

    monkeypatch.setattr("pp_islanded.results.writer.FastWriter.values", broken)
    meshed.load["p_mw"] *= 1.1
    ppi.runpp_droop(meshed)
    cache = Engine.of(meshed)
    assert cache.last_hit and not cache.last_fast_write and cache.entry.writer is False
    monkeypatch.undo()
    assert_cold_tables(meshed)


def test_object_columns_with_arrays_never_hide_a_change(meshed):
    """A column of arrays (no == per element) counts as changed where it is touched."""
    meshed.line["extra"] = [np.zeros(2) for _ in range(len(meshed.line))]
    ppi.runpp_droop(meshed)
    meshed.load["p_mw"] *= 1.1
    ppi.runpp_droop(meshed)
    assert Engine.of(meshed).last_hit  # the same array objects: unchanged
    meshed.line["extra"] = [np.ones(2) for _ in range(len(meshed.line))]
    ppi.runpp_droop(meshed)
    assert not Engine.of(meshed).last_hit
    assert_cold_tables(meshed)


def failed_tables(net, **kwargs) -> dict:
    with pytest.raises(IslandedNotConverged):
        solve(net, **kwargs)
    assert not net.converged
    return result_tables(net)


def test_failed_recycled_solve_leaves_what_a_cold_failure_leaves():
    net = rich_net()
    solve(net)
    net.load["p_mw"] = net.load.p_mw.values * 1.8
    cold = copy.deepcopy(net)
    got = failed_tables(net, max_iteration=1)
    assert Engine.of(net).entry is None
    want = failed_tables(cold, max_iteration=1)
    assert_tables_equal(got, want)
    assert len(net.res_island) == 0 and net.res_bus.vm_pu.isna().all()


def test_bad_input_on_recycle_path_clears_results(meshed):
    ppi.runpp_droop(meshed)
    meshed.load["p_mw"] *= 1.1
    ppi.runpp_droop(meshed)
    assert Engine.of(meshed).last_fast_write
    meshed.droop.loc[meshed.droop.index[0], "vm_ref_pu"] = np.nan
    with pytest.raises(DroopInputError, match="vm_ref_pu"):
        ppi.runpp_droop(meshed)
    assert not meshed.converged and len(meshed.res_island) == 0
    assert meshed.res_bus.vm_pu.isna().all() and meshed.res_line.p_from_mw.isna().all()


def test_interrupt_on_recycle_path_clears_results(meshed, monkeypatch):
    ppi.runpp_droop(meshed)
    meshed.load["p_mw"] *= 1.1

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr("pp_islanded.engine.engine.solve_newton", interrupted)
    with pytest.raises(KeyboardInterrupt):
        ppi.runpp_droop(meshed)
    assert not meshed.converged and len(meshed.res_island) == 0
    assert meshed.res_bus.vm_pu.isna().all()
    assert Engine.of(meshed).entry is None


def test_kept_column_views_are_not_overwritten(meshed):
    """A caller's array of one step's results keeps that step's values."""
    ppi.runpp_droop(meshed)
    meshed.load["p_mw"] *= 1.1
    ppi.runpp_droop(meshed)
    kept = meshed.res_bus.vm_pu.to_numpy()
    before = kept.copy()
    meshed.load["p_mw"] *= 1.2
    ppi.runpp_droop(meshed)
    assert Engine.of(meshed).last_fast_write
    np.testing.assert_array_equal(kept, before)
    assert not np.allclose(meshed.res_bus.vm_pu.to_numpy(), before)


def test_run_timeseries_equals_cold_single_solves():
    net = rich_net()
    steps = 5
    rng = np.random.default_rng(7)
    loads = net.load.index
    p = pd.DataFrame(net.load.p_mw.values * (0.8 + 0.4 * rng.random((steps, len(loads)))))
    q = pd.DataFrame(net.load.q_mvar.values * (0.8 + 0.4 * rng.random((steps, len(loads)))))
    p_ref = pd.DataFrame({"u": 0.1 + 0.05 * np.arange(steps)})
    vm_ref = pd.DataFrame({"u": 1.0 + 0.002 * np.arange(steps)})
    for column, df in (("p_mw", p), ("q_mvar", q)):
        ConstControl(
            net,
            "load",
            column,
            element_index=loads,
            profile_name=df.columns,
            data_source=DFData(df),
        )
    ConstControl(
        net, "droop", "p_ref_mw", element_index=[1], profile_name=["u"], data_source=DFData(p_ref)
    )
    ConstControl(
        net, "droop", "vm_ref_pu", element_index=[0], profile_name=["u"], data_source=DFData(vm_ref)
    )
    logged = [
        ("res_bus", "vm_pu"),
        ("res_bus", "p_mw"),
        ("res_line", "loading_percent"),
        ("res_trafo3w", "p_hv_mw"),
        ("res_droop", "p_mw"),
        ("res_droop", "q_mvar"),
        ("res_island", "f_hz"),
    ]
    ow = OutputWriter(net, range(steps), output_path=None, log_variables=logged)
    base = copy.deepcopy(net)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        run_timeseries(net, time_steps=range(steps), run=ppi.runpp_droop, verbose=False)
    cache = Engine.of(net)
    assert cache.builds == 1 and cache.fast_writes == steps - 1
    for step in range(steps):
        cold = copy.deepcopy(base)
        cold.controller = cold.controller.iloc[0:0]
        cold.load["p_mw"] = p.loc[step].values
        cold.load["q_mvar"] = q.loc[step].values
        cold.droop.loc[1, "p_ref_mw"] = p_ref.u[step]
        cold.droop.loc[0, "vm_ref_pu"] = vm_ref.u[step]
        solve(cold)
        for table, column in logged:
            got = ow.output[f"{table}.{column}"].loc[step].values
            want = cold[table][column].values
            np.testing.assert_allclose(
                got, want, rtol=0, atol=tolerance(column), err_msg=f"{table}.{column}"
            )
