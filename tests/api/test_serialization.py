"""A net with droop units and results round-trips through pandapower JSON and deepcopy."""

import copy

import pandapower as pp
import pandas as pd

import pp_islanded as ppi


def round_trips(net, tmp_path):
    """The solved ``net`` loaded back from a JSON file, a JSON string and a deepcopy."""
    ppi.runpp_droop(net)
    path = tmp_path / "net.json"
    pp.to_json(net, str(path))
    return [pp.from_json(str(path)), pp.from_json_string(pp.to_json(net)), copy.deepcopy(net)]


def test_solved_net_round_trips_and_resolves_identically(meshed, tmp_path):
    for loaded in round_trips(meshed, tmp_path):
        assert loaded.droop.equals(meshed.droop)
        assert (loaded.droop.dtypes == meshed.droop.dtypes).all()
        pd.testing.assert_frame_equal(loaded.res_droop, meshed.res_droop, check_dtype=False)
        pd.testing.assert_frame_equal(
            loaded.res_island, meshed.res_island, check_dtype=False, check_index_type=False
        )
        ppi.runpp_droop(loaded)
        pd.testing.assert_frame_equal(loaded.res_bus, meshed.res_bus, rtol=0, atol=1e-12)
        pd.testing.assert_frame_equal(loaded.res_droop, meshed.res_droop, rtol=0, atol=1e-12)
        assert loaded.res_island.f_hz.equals(meshed.res_island.f_hz)


def test_load_dependencies_round_trip_and_resolve_identically(meshed, tmp_path):
    ppi.create_load_dependencies(
        meshed,
        [0, 2, 4],
        vm_exponent_p=[1.5, 0.7, 2.0],
        vm_exponent_q=2.5,
        kpf=[1.0, 0.0, 2.0],
        kqf=-0.5,
    )
    for loaded in round_trips(meshed, tmp_path):
        pd.testing.assert_frame_equal(loaded.load_dependency, meshed.load_dependency)
        assert (loaded.load_dependency.dtypes == meshed.load_dependency.dtypes).all()
        pd.testing.assert_frame_equal(loaded.res_load, meshed.res_load, check_dtype=False)
        ppi.runpp_droop(loaded)
        pd.testing.assert_frame_equal(loaded.res_load, meshed.res_load, rtol=0, atol=1e-12)
        pd.testing.assert_frame_equal(loaded.res_bus, meshed.res_bus, rtol=0, atol=1e-12)
        assert loaded.res_island.f_hz.equals(meshed.res_island.f_hz)
