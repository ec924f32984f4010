"""The published PSIM steady state of the 18-bus CIGRE LV island (data folder
``data/cigre_lv_psim``: the table, its source and its tolerance), both algorithms and both
starts, and the droop laws on the frozen pandapower re-solve of the same solution."""

import json
from pathlib import Path

import pytest
from helpers import assert_reference, solve

import pp_islanded as ppi

CASE = json.loads((Path(__file__).parent / "data" / "cigre_lv_psim" / "expected.json").read_text())


@pytest.mark.parametrize("init", ["auto", "flat"])
def test_cigre_matches_the_published_table(algorithm, init):
    net = ppi.networks.cigre_lv_residential_island()
    solve(net, algorithm=algorithm, init=init)
    tol = CASE["tolerance"]
    assert abs(net.res_island.f_hz.iloc[0] - CASE["f_hz"]) <= tol["f_hz"]
    names = net.bus.name.loc[net.droop.bus].tolist()
    assert names == [u["bus_name"] for u in CASE["units"]]
    for idx, unit in zip(net.droop.index, CASE["units"], strict=True):
        assert abs(net.res_droop.p_mw.at[idx] * 1e3 - unit["p_kw"]) <= tol["p_kw"], unit
        assert abs(net.res_droop.q_mvar.at[idx] * 1e3 - unit["q_kvar"]) <= tol["q_kvar"], unit
    assert_reference(net, algorithm)
