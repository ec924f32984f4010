"""Tests of :mod:`pp_islanded.toolbox` (pandapower toolbox operations that keep net.droop).

For every operation: the wrapper's result solves with ``runpp_droop`` and gives the same
frequencies and unit powers where the physics is unchanged (or the expected droop rows), and
the plain pandapower operation leaves a stale ``net.droop.bus`` reference, which
``runpp_droop`` refuses with a DroopInputError naming net.droop, the row and column 'bus'
(or, where the stale reference points at an existing bus, which no validation can tell from
an intended one, the silently different result is shown).
"""

from __future__ import annotations

import copy
import warnings

import numpy as np
import pandapower as pp
import pandapower.toolbox as pp_toolbox
import pandas as pd
import pytest
from conftest import input_tables_json, meshed_mv_lv_net, two_island_net
from helpers import empty_network

import pp_islanded as ppi
import pp_islanded.toolbox as ptb
from pp_islanded.create import DROOP_COLUMNS
from pp_islanded.validate import validation_refusals

ATOL = 1e-9


def solved(net):
    """``net`` after ``runpp_droop`` (the same object)."""
    ppi.runpp_droop(net)
    assert net.converged
    return net


def assert_same_solution(net, ref, bus_map=None, droop_map=None):
    """Same island frequencies, unit P/Q/vm and bus voltages (mapped indices)."""
    bus_map = bus_map or {}
    droop_map = droop_map or {}
    np.testing.assert_allclose(
        np.sort(net.res_island.f_hz.values), np.sort(ref.res_island.f_hz.values), rtol=0, atol=ATOL
    )
    d_new = [droop_map.get(d, d) for d in ref.res_droop.index]
    for col in ("p_mw", "q_mvar", "vm_pu"):
        np.testing.assert_allclose(
            net.res_droop.loc[d_new, col].values, ref.res_droop[col].values, rtol=0, atol=ATOL
        )
    b_new = [bus_map.get(b, b) for b in ref.res_bus.index]
    np.testing.assert_allclose(
        net.res_bus.loc[b_new, "vm_pu"].values, ref.res_bus.vm_pu.values, rtol=0, atol=ATOL
    )


def assert_stale_bus_error(net, row):
    with pytest.raises(ppi.DroopInputError, match=rf"net\.droop row {row}, column 'bus'") as err:
        ppi.runpp_droop(net)
    assert (err.value.table, err.value.row, err.value.column) == ("droop", row, "bus")


def assert_droop_dtypes(net):
    for column, dtype in DROOP_COLUMNS.items():
        assert net.droop[column].dtype == pd.api.types.pandas_dtype(dtype), column


# ---------------------------------------------------------------------- reindex_buses
def test_reindex_buses_keeps_the_solution():
    ref = solved(meshed_mv_lv_net())
    net = copy.deepcopy(ref)
    lookup = {b: 100 + 3 * b for b in net.bus.index}
    out = ptb.reindex_buses(net, dict(lookup))
    assert out == lookup
    assert net.droop.bus.tolist() == [lookup[b] for b in ref.droop.bus]
    assert net.res_island.ref_bus.tolist() == [lookup[b] for b in ref.res_island.ref_bus]
    assert_droop_dtypes(net)
    assert_same_solution(solved(net), ref, bus_map=lookup)


def test_reindex_buses_partial_lookup_keeps_other_buses():
    ref = solved(meshed_mv_lv_net())
    net = copy.deepcopy(ref)
    ptb.reindex_buses(net, {8: 50})  # only the LV bus of unit G2
    assert net.droop.bus.tolist() == [0, 2, 50]
    assert_same_solution(solved(net), ref, bus_map={8: 50})


def test_plain_reindex_buses_leaves_stale_droop_bus():
    net = meshed_mv_lv_net()
    pp_toolbox.reindex_buses(net, {b: 100 + 3 * b for b in net.bus.index})
    assert net.droop.bus.tolist() == [0, 2, 8]  # not renumbered
    assert_stale_bus_error(net, 0)


def test_wrappers_refuse_an_already_stale_reference_and_change_nothing():
    net = meshed_mv_lv_net()
    net.droop.loc[1, "bus"] = 77
    before = input_tables_json(net)
    for call in (
        lambda: ptb.reindex_buses(net, {0: 10}),
        lambda: ptb.create_continuous_bus_index(net, start=3),
        lambda: ptb.drop_buses(net, [0]),
        lambda: ptb.select_subnet(net, [0, 1]),
        lambda: ptb.merge_nets(net, two_island_net()),
    ):
        with pytest.raises(ppi.DroopInputError, match=r"net\.droop row 1, column 'bus'"):
            call()
        assert input_tables_json(net) == before


# ---------------------------------------------------------------------- continuous index
def test_create_continuous_bus_index_keeps_the_solution():
    ref = solved(meshed_mv_lv_net())
    net = copy.deepcopy(ref)
    gaps = {b: 100 + 3 * b for b in net.bus.index}
    ptb.reindex_buses(net, dict(gaps))  # non-continuous, unsorted-free bus index
    lookup = ptb.create_continuous_bus_index(net, start=5, store_old_index=True)
    assert net.bus.index.tolist() == list(range(5, 5 + len(ref.bus)))
    assert net.bus.old_index.tolist() == sorted(gaps.values())
    full = {b: lookup[gaps[b]] for b in ref.bus.index}
    assert net.droop.bus.tolist() == [full[b] for b in ref.droop.bus]
    assert_droop_dtypes(net)
    assert_same_solution(solved(net), ref, bus_map=full)


def test_plain_create_continuous_bus_index_stale_reference_to_missing_bus_is_caught():
    net = meshed_mv_lv_net()
    ptb.reindex_buses(net, {8: 30})  # bus of unit G2 (row 2) -> 30
    pp_toolbox.create_continuous_bus_index(net)  # 30 -> 8, droop row 2 still says 30
    assert net.droop.bus.tolist() == [0, 2, 30]
    assert_stale_bus_error(net, 2)


def test_plain_create_continuous_bus_index_can_point_at_a_wrong_existing_bus():
    """The case validation cannot catch: the stale number is an existing (wrong) bus."""
    ref = solved(two_island_net())  # units at buses 0, 2, 6
    correct = copy.deepcopy(ref)
    ptb.reindex_buses(correct, {1: 20})
    plain = copy.deepcopy(correct)
    ptb.create_continuous_bus_index(correct)
    pp_toolbox.create_continuous_bus_index(plain)
    # buses 0, 2, 3, ..., 7, 20 -> 0..7: the units' buses 2 and 6 became 1 and 5
    assert correct.droop.bus.tolist() == [0, 1, 5]
    assert plain.droop.bus.tolist() == [0, 2, 6]  # existing buses, the wrong ones
    assert_same_solution(
        solved(correct), ref, bus_map={0: 0, 1: 7, 2: 1, 3: 2, 4: 3, 5: 4, 6: 5, 7: 6}
    )
    solved(plain)  # no error: the net is valid, only not the intended one
    moved = np.abs(plain.res_droop.p_mw.values - ref.res_droop.p_mw.values).max()
    assert moved > 1e-6


# ---------------------------------------------------------------------- drop_buses
def test_drop_buses_drops_the_droop_units_there():
    ref = solved(two_island_net())
    net = copy.deepcopy(ref)
    ptb.drop_buses(net, [4, 5, 6, 7])
    pd.testing.assert_frame_equal(net.droop, ref.droop.loc[[0, 1]])
    assert net.res_droop.index.tolist() == [0, 1]
    solved(net)
    assert len(net.res_island) == 1
    np.testing.assert_allclose(
        net.res_island.f_hz.values, ref.res_island.f_hz.values[:1], rtol=0, atol=ATOL
    )
    np.testing.assert_allclose(
        net.res_droop.p_mw.values, ref.res_droop.p_mw.values[:2], rtol=0, atol=ATOL
    )
    np.testing.assert_allclose(
        net.res_bus.vm_pu.values, ref.res_bus.vm_pu.values[:4], rtol=0, atol=ATOL
    )


def test_drop_buses_without_elements_keeps_units_like_pandapower():
    net = two_island_net()
    ptb.drop_buses(net, [6], drop_elements=False)
    assert net.droop.index.tolist() == [0, 1, 2]
    # like pandapower, the lines at bus 6 stay too: the solve refuses the first stale
    # reference, and the unit's is among all of them
    with pytest.raises(ppi.DroopInputError, match=r"bus 6 does not exist in net\.bus"):
        ppi.runpp_droop(net)
    where = {(e.table, e.row, e.column) for e in validation_refusals(net)}
    assert ("droop", 2, "bus") in where and any(t == "line" for t, _, _ in where)


# pandapower's detach_from_groups assigns through a chained .iat (a pandas FutureWarning)
@pytest.mark.filterwarnings("ignore:ChainedAssignmentError:FutureWarning")
def test_drop_buses_detaches_dropped_units_from_groups():
    net = two_island_net()
    pp.create_group(net, ["droop"], [[0, 2]], name="units")
    ptb.drop_buses(net, [6])
    assert net.group.element_index.iat[0] == [0]


def test_plain_drop_buses_leaves_stale_droop_bus():
    net = two_island_net()
    pp_toolbox.drop_buses(net, [4, 5, 6, 7])
    assert net.droop.index.tolist() == [0, 1, 2]
    assert_stale_bus_error(net, 2)


# ---------------------------------------------------------------------- select_subnet
@pytest.mark.parametrize("keep_everything_else", [False, True])
def test_select_subnet_keeps_the_droop_units_of_its_buses(keep_everything_else):
    ref = solved(two_island_net())
    before = input_tables_json(ref)
    for buses, units, island in (([0, 1, 2, 3], [0, 1], 0), ([4, 5, 6, 7], [2], 1)):
        sub = ptb.select_subnet(
            ref, buses, include_results=True, keep_everything_else=keep_everything_else
        )
        pd.testing.assert_frame_equal(sub.droop, ref.droop.loc[units])
        pd.testing.assert_frame_equal(sub.res_droop, ref.res_droop.loc[units])
        solved(sub)
        np.testing.assert_allclose(
            sub.res_island.f_hz.values, [ref.res_island.f_hz[island]], rtol=0, atol=ATOL
        )
        np.testing.assert_allclose(
            sub.res_droop.p_mw.values, ref.res_droop.p_mw[units].values, rtol=0, atol=ATOL
        )
        np.testing.assert_allclose(
            sub.res_bus.vm_pu.values, ref.res_bus.vm_pu[buses].values, rtol=0, atol=ATOL
        )
    assert input_tables_json(ref) == before


def test_select_subnet_without_units_has_an_empty_droop_table():
    sub = ptb.select_subnet(two_island_net(), [1, 3])
    assert len(sub.droop) == 0
    assert_droop_dtypes(sub)


def test_plain_select_subnet_loses_or_keeps_stale_droop_rows():
    net = two_island_net()
    sub = pp_toolbox.select_subnet(net, [0, 1, 2, 3])
    assert "droop" not in sub  # the units are lost
    with pytest.raises(ppi.DroopInputError, match=r"net\.droop: the net has no droop table"):
        ppi.runpp_droop(sub)
    sub = pp_toolbox.select_subnet(net, [0, 1, 2, 3], keep_everything_else=True)
    assert sub.droop.index.tolist() == [0, 1, 2]  # unit 2 at the missing bus 6
    assert_stale_bus_error(sub, 2)
    with pytest.raises(KeyError, match="droop"):  # res_droop has no droop table to follow
        pp_toolbox.select_subnet(solved(net), [0, 1, 2, 3], include_results=True)


# ---------------------------------------------------------------------- merge_nets
def test_merge_nets_maps_net2_buses_and_renumbers_droop_rows():
    net1, net2 = solved(meshed_mv_lv_net()), solved(two_island_net())
    before = input_tables_json(net1), input_tables_json(net2)
    merged, lookups = ptb.merge_nets(net1, net2, return_net2_reindex_lookup=True)
    assert (input_tables_json(net1), input_tables_json(net2)) == before
    bus2 = lookups["bus"]
    assert bus2 == {b: b + 9 for b in range(8)}
    assert lookups["droop"] == {0: 3, 1: 4, 2: 5}
    assert merged.droop.index.tolist() == [0, 1, 2, 3, 4, 5]
    assert merged.droop.bus.tolist() == [0, 2, 8, 9, 11, 15]
    cols = [c for c in DROOP_COLUMNS if c != "bus"]
    pd.testing.assert_frame_equal(merged.droop.loc[[0, 1, 2], cols], net1.droop[cols])
    pd.testing.assert_frame_equal(
        merged.droop.loc[[3, 4, 5], cols].reset_index(drop=True),
        net2.droop[cols].reset_index(drop=True),
    )
    assert_droop_dtypes(merged)
    assert "res_droop" not in merged and "res_island" not in merged
    solved(merged)
    assert len(merged.res_island) == 3
    for column in ("p_mw", "q_mvar", "vm_pu"):
        np.testing.assert_allclose(
            merged.res_droop.loc[[0, 1, 2], column].values,
            net1.res_droop[column].values,
            rtol=0,
            atol=ATOL,
        )
    np.testing.assert_allclose(
        merged.res_bus.vm_pu[net1.bus.index].values, net1.res_bus.vm_pu.values, rtol=0, atol=ATOL
    )
    f_all = np.concatenate([net1.res_island.f_hz.values, net2.res_island.f_hz.values])
    np.testing.assert_allclose(
        np.sort(merged.res_island.f_hz.values), np.sort(f_all), rtol=0, atol=ATOL
    )
    for d_old, d_new in lookups["droop"].items():
        assert merged.res_droop.p_mw[d_new] == pytest.approx(net2.res_droop.p_mw[d_old], abs=ATOL)
    np.testing.assert_allclose(
        merged.res_bus.vm_pu[[bus2[b] for b in net2.bus.index]].values,
        net2.res_bus.vm_pu.values,
        rtol=0,
        atol=ATOL,
    )


def test_merge_nets_renumbers_only_clashing_droop_indices():
    net1, net2 = meshed_mv_lv_net(), two_island_net()  # net1 droop index 0, 1, 2
    net2.droop.index = pd.Index([1, 7, 8])
    merged, lookups = ptb.merge_nets(net1, net2, return_net2_reindex_lookup=True)
    assert lookups["droop"] == {1: 9}
    assert merged.droop.index.tolist() == [0, 1, 2, 9, 7, 8]
    assert not merged.droop.index.has_duplicates
    assert merged.droop.bus.tolist() == [0, 2, 8, 9, 11, 15]


def test_merge_nets_validate_runs_the_islanded_power_flow():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no pandapower FutureWarning, no de-energised island
        merged = ptb.merge_nets(meshed_mv_lv_net(), two_island_net(), validate=True)
    assert len(merged.droop) == 6
    # the merged net's islands are the two nets' islands, each solved alone
    ppi.runpp_droop(merged)
    alone = [meshed_mv_lv_net(), two_island_net()]
    for net in alone:
        ppi.runpp_droop(net)
    expected = np.concatenate([net.res_island.f_hz.values for net in alone])
    np.testing.assert_allclose(np.sort(merged.res_island.f_hz.values), np.sort(expected),
                               rtol=0, atol=1e-9)  # fmt: skip


def test_plain_merge_nets_puts_net2_units_on_net1_buses():
    """Not caught by validation: the stale numbers are net1's (existing) buses; only the
    warning about net2's de-energised islands shows it."""
    merged = pp_toolbox.merge_nets(
        meshed_mv_lv_net(),
        two_island_net(),
        validate=False,
        return_net2_reindex_lookup=False,
        net2_reindex_log_level=None,
    )
    assert merged.droop.bus.tolist() == [0, 2, 8, 0, 2, 6]  # net2's units at net1's buses
    with pytest.warns(UserWarning, match="de-energised"):
        ppi.runpp_droop(merged)
    assert len(merged.res_island) == 1  # net2's two islands have lost their units


def test_merge_nets_with_a_net_without_droop_table():
    net1 = empty_network(sn_mva=1.0, f_hz=50.0)
    pp.create_buses(net1, 3, 0.4)
    merged, lookups = ptb.merge_nets(net1, two_island_net(), return_net2_reindex_lookup=True)
    # pandapower renumbers only net2's clashing buses 0, 1, 2 (to 8, 9, 10)
    assert {b: lookups["bus"][b] for b in (0, 1, 2, 6)} == {0: 8, 1: 9, 2: 10, 6: 6}
    assert merged.droop.bus.tolist() == [8, 10, 6]
    with pytest.warns(UserWarning, match="de-energised"):  # net1's buses: no droop unit
        solved(merged)
    assert_droop_dtypes(merged)
    merged = ptb.merge_nets(two_island_net(), net1)
    assert merged.droop.bus.tolist() == [0, 2, 6]
