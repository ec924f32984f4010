"""net.droop and its create_* functions."""

import copy

import numpy as np
import pandapower as pp
import pytest
from helpers import empty_network

import pp_islanded as ppi
from pp_islanded.create import DROOP_COLUMNS


@pytest.fixture
def net():
    net = empty_network(f_hz=60.0)
    for _ in range(3):
        pp.create_bus(net, 0.4)
    return net


def test_create_droop_returns_index_and_stores_values(net):
    idx = ppi.create_droop(
        net,
        1,
        mp_hz_per_mw=50.0,
        nq_pu_per_mvar=4.0,
        p_ref_mw=0.01,
        q_ref_mvar=-0.002,
        vm_ref_pu=1.02,
        name="DG",
        color="red",
    )
    assert idx == 0 and isinstance(idx, int)
    row = net.droop.loc[idx]
    assert row.bus == 1 and row.mp_hz_per_mw == 50.0 and row.nq_pu_per_mvar == 4.0
    assert row.p_ref_mw == 0.01 and row.q_ref_mvar == -0.002 and row.vm_ref_pu == 1.02
    assert row.f_ref_hz == 60.0  # None means net.f_hz
    assert row["name"] == "DG" and row.color == "red" and bool(row.in_service)
    assert ppi.create_droop(net, 2, 10.0, 1.0, f_ref_hz=61.0, index=7) == 7
    assert ppi.create_droop(net, 0, 10.0, 1.0) == 8
    assert {c: str(t) for c, t in net.droop.dtypes.items() if c in DROOP_COLUMNS} == DROOP_COLUMNS


def test_create_droops_vectorised(net):
    idx = ppi.create_droops(
        net,
        [0, 1, 2],
        mp_hz_per_mw=[1.0, 2.0, 3.0],
        nq_pu_per_mvar=0.5,
        in_service=[True, False, True],
    )
    np.testing.assert_array_equal(idx, [0, 1, 2])
    np.testing.assert_array_equal(net.droop.mp_hz_per_mw, [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(net.droop.nq_pu_per_mvar, [0.5, 0.5, 0.5])
    assert net.droop.in_service.tolist() == [True, False, True]
    more = ppi.create_droops(net, [1], 4.0, 0.1, index=[10])
    assert more.tolist() == [10] and len(net.droop) == 4


def test_create_droop_errors_name_table_and_column(net):
    with pytest.raises(ppi.DroopInputError, match=r"net\.droop.*'bus'.*does not exist"):
        ppi.create_droop(net, 99, 1.0, 1.0)
    ppi.create_droop(net, 0, 1.0, 1.0, index=3)
    with pytest.raises(ppi.DroopInputError, match="already exists"):
        ppi.create_droop(net, 1, 1.0, 1.0, index=3)


def assert_droop_survives_json_and_deepcopy(net) -> None:
    """net.droop, values and dtypes, after a JSON round trip and after a deepcopy."""
    for loaded in (pp.from_json_string(pp.to_json(net)), copy.deepcopy(net)):
        assert loaded.droop.equals(net.droop)
        assert (loaded.droop.dtypes == net.droop.dtypes).all()


def test_create_droop_from_limits_uses_the_study_definition(net):
    idx = ppi.create_droop_from_limits(
        net,
        0,
        p_max_mw=0.04,
        q_max_mvar=0.02,
        f_max_hz=61.0,
        f_min_hz=59.0,
        vm_max_pu=1.05,
        vm_min_pu=0.95,
    )
    row = net.droop.loc[idx]
    assert row.mp_hz_per_mw == pytest.approx(2.0 / 0.04)
    assert row.nq_pu_per_mvar == pytest.approx(0.1 / 0.02)
    assert row.f_ref_hz == 61.0 and row.p_ref_mw == 0.0 and row.vm_ref_pu == 1.0
    with pytest.raises(ValueError):
        ppi.create_droop_from_limits(net, 0, 0.04, 0.02, 59.0, 61.0, 1.05, 0.95)


def test_droop_table_round_trips_json_and_deepcopy(net, tmp_path):
    ppi.create_droops(net, [0, 2], [50.0, 40.0], [4.0, 3.0], name=["a", "b"])
    assert_droop_survives_json_and_deepcopy(net)
    path = tmp_path / "net.json"
    pp.to_json(net, str(path))
    loaded = pp.from_json(str(path))
    assert loaded.droop.equals(net.droop)
    assert (loaded.droop.dtypes == net.droop.dtypes).all()


def test_create_droop_stores_limits_nan_means_none(net):
    idx = ppi.create_droop(net, 0, 50.0, 4.0, p_max_mw=0.03, q_min_mvar=-0.01, sn_mva=0.04)
    row = net.droop.loc[idx]
    assert row.p_max_mw == 0.03 and row.q_min_mvar == -0.01 and row.sn_mva == 0.04
    assert np.isnan(row.p_min_mw) and np.isnan(row.q_max_mvar)
    more = ppi.create_droops(net, [1, 2], 50.0, 4.0, p_min_mw=[0.0, np.nan], q_max_mvar=0.02)
    np.testing.assert_array_equal(net.droop.loc[more, "p_min_mw"], [0.0, np.nan])
    np.testing.assert_array_equal(net.droop.loc[more, "q_max_mvar"], [0.02, 0.02])
    assert {c: str(t) for c, t in net.droop.dtypes.items() if c in DROOP_COLUMNS} == DROOP_COLUMNS
    assert_droop_survives_json_and_deepcopy(net)


def test_create_droop_from_limits_stores_its_ratings_as_limits(net):
    idx = ppi.create_droop_from_limits(
        net,
        0,
        p_max_mw=0.04,
        q_max_mvar=0.02,
        f_max_hz=61.0,
        f_min_hz=59.0,
        vm_max_pu=1.05,
        vm_min_pu=0.95,
        sn_mva=0.045,
    )
    row = net.droop.loc[idx]
    assert row.p_max_mw == 0.04 and row.q_max_mvar == 0.02 and row.sn_mva == 0.045
    assert np.isnan(row.p_min_mw) and np.isnan(row.q_min_mvar)
    idx = ppi.create_droop_from_limits(
        net, 1, 0.04, 0.02, 61.0, 59.0, 1.05, 0.95, enforce_limits=False
    )
    assert net.droop.loc[idx, ["p_max_mw", "q_max_mvar"]].isna().all()
    assert net.droop.at[idx, "mp_hz_per_mw"] == pytest.approx(2.0 / 0.04)


def test_older_table_without_limit_columns_gains_them_on_create(net):
    ppi.create_droop(net, 0, 50.0, 4.0)
    net.droop = net.droop.drop(columns=["p_min_mw", "sn_mva"])
    ppi.create_droop(net, 1, 50.0, 4.0, sn_mva=0.1)
    assert list(net.droop.columns) == list(DROOP_COLUMNS)
    np.testing.assert_array_equal(net.droop.sn_mva, [np.nan, 0.1])
