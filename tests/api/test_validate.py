"""Every bad input gets a DroopInputError naming the table, row and column."""

import copy

import numpy as np
import pandapower as pp
import pandas as pd
import pytest
from conftest import input_tables_json

import pp_islanded as ppi


def check(net, match, **kwargs):
    before = input_tables_json(net)
    with pytest.raises(ppi.DroopInputError, match=match):
        ppi.runpp_droop(net, **kwargs)
    assert not net.converged
    assert input_tables_json(net) == before


def test_droop_on_missing_or_out_of_service_bus(cigre):
    cigre.droop.loc[2, "bus"] = 999
    check(cigre, r"net\.droop row 2, column 'bus': bus 999 does not exist")
    cigre.droop.loc[2, "bus"] = 8
    cigre.bus.loc[8, "in_service"] = False
    check(cigre, r"net\.droop row 2, column 'bus': bus 8 is out of service")


def test_non_integer_bus_reference(cigre):
    cigre.droop["bus"] = cigre.droop.bus.astype(object)
    cigre.droop.loc[1, "bus"] = 6.5
    check(cigre, r"net\.droop row 1, column 'bus': must be an integer")


@pytest.mark.parametrize(
    "column", ["mp_hz_per_mw", "nq_pu_per_mvar", "p_ref_mw", "q_ref_mvar", "f_ref_hz", "vm_ref_pu"]
)
@pytest.mark.parametrize("value", [np.nan, np.inf, "fast"])
def test_nan_inf_non_numeric_values(cigre, column, value):
    if isinstance(value, str):
        cigre.droop[column] = cigre.droop[column].astype(object)
    cigre.droop.loc[4, column] = value
    check(cigre, rf"net\.droop row 4, column '{column}': must be a finite number")


@pytest.mark.parametrize("column", ["mp_hz_per_mw", "nq_pu_per_mvar"])
def test_negative_gains_refused_zero_accepted(cigre, column):
    cigre.droop.loc[0, column] = -1.0
    check(cigre, rf"net\.droop row 0, column '{column}': droop gain must be >= 0")
    cigre.droop.loc[0, column] = 0.0  # isochronous / voltage-holding unit
    ppi.runpp_droop(cigre)
    assert cigre.converged


def test_implausible_set_points(cigre):
    cigre.droop.loc[3, "f_ref_hz"] = 314.16  # rad/s typed as Hz
    check(cigre, r"net\.droop row 3, column 'f_ref_hz': .*outside the plausible band")
    cigre.droop.loc[3, "f_ref_hz"] = 51.0
    cigre.droop.loc[5, "vm_ref_pu"] = 0.4  # kV typed as pu
    check(cigre, r"net\.droop row 5, column 'vm_ref_pu': .*outside the plausible band")


def test_out_of_service_rows_are_not_checked(cigre):
    cigre.droop.loc[5, ["mp_hz_per_mw", "in_service"]] = np.nan, False
    ppi.runpp_droop(cigre)
    assert cigre.converged and cigre.res_droop.p_mw.at[5] == 0


def test_no_droop_table_or_unit(cigre):
    del cigre["droop"]
    check(cigre, r"net\.droop: the net has no droop table")
    cigre["droop"] = ppi.networks.cigre_lv_residential_island().droop
    cigre.droop["in_service"] = False
    check(cigre, r"net\.droop, column 'in_service': no in-service droop unit")


def test_missing_column_from_an_older_file(cigre):
    cigre.droop = cigre.droop.drop(columns="vm_ref_pu")
    check(cigre, r"net\.droop, column 'vm_ref_pu': required column is missing")


def test_bus_with_non_positive_vn_kv(cigre):
    cigre.bus.loc[10, "vn_kv"] = 0.0
    check(cigre, r"net\.bus row 10, column 'vn_kv': must be > 0 kV")


@pytest.mark.parametrize(
    "option, value, match",
    [
        ("algorithm", "fbsw", "option 'algorithm': unknown algorithm"),
        ("init", "dc", "option 'init': unknown init"),
        ("trafo_model", "x", "option 'trafo_model'"),
        ("max_iteration", 0, "option 'max_iteration': must be a positive integer"),
        ("tolerance_mva", -1.0, "option 'tolerance_mva': must be a finite number > 0"),
        ("k", 0.5, "option 'k': the damping factor must be"),
    ],
)
def test_bad_options(cigre, option, value, match):
    check(cigre, match, **{option: value})


def test_gen_with_bad_set_point(cigre):
    """(A gen was refused before grid-connected operation; now its inputs are checked.)"""
    pp.create_gen(cigre, 5, p_mw=0.01, vm_pu=np.nan)
    check(cigre, r"net\.gen row 0, column 'vm_pu': must be a finite number > 0")


def test_shunt_table_not_modified_by_pandapower_conversion(cigre):
    pp.create_shunt(cigre, 10, q_mvar=-0.001, vn_kv=np.nan)
    before = input_tables_json(cigre)
    ppi.runpp_droop(cigre)
    assert input_tables_json(cigre) == before


def test_xward_is_refused(cigre):
    pp.create_xward(
        cigre, 10, ps_mw=0.0, qs_mvar=0.0, pz_mw=0.0, qz_mvar=0.0, r_ohm=0.1, x_ohm=0.1, vm_pu=1.0
    )
    check(cigre, r"net\.xward row 0, column 'in_service': extended wards")


# ---------------------------------------------------------------- limits
LIMITS = ["p_min_mw", "p_max_mw", "q_min_mvar", "q_max_mvar", "sn_mva"]


def test_nan_limits_mean_no_limit(cigre):
    assert cigre.droop[LIMITS].isna().all().all()  # the create functions' default
    ppi.runpp_droop(cigre)
    assert cigre.converged and not cigre.res_droop.at_p_max.any()


def test_net_without_limit_columns_is_accepted(cigre):
    cigre.droop = cigre.droop.drop(columns=LIMITS)  # a file saved before limits existed
    before = input_tables_json(cigre)
    ppi.runpp_droop(cigre)
    assert cigre.converged and input_tables_json(cigre) == before
    assert list(cigre.droop.columns).count("p_max_mw") == 0


@pytest.mark.parametrize("column", LIMITS)
@pytest.mark.parametrize("value", [np.inf, -np.inf])
def test_infinite_limit_is_refused(cigre, column, value):
    cigre.droop.loc[2, column] = value
    check(
        cigre,
        rf"net\.droop row 2, column '{column}': must be a finite number or NaN "
        r"\(no limit\)",
    )


@pytest.mark.parametrize("column", LIMITS)
@pytest.mark.parametrize("value", ["big", True])
def test_non_numeric_limit_is_refused(cigre, column, value):
    cigre.droop[column] = cigre.droop[column].astype(object)
    cigre.droop.loc[1, column] = value
    check(cigre, rf"net\.droop row 1, column '{column}': must be a finite number or NaN")


def test_p_min_above_p_max_is_refused(cigre):
    cigre.droop.loc[4, ["p_min_mw", "p_max_mw"]] = 0.03, 0.02
    check(
        cigre,
        r"net\.droop row 4, column 'p_min_mw': p_min_mw = 0\.03 MW is greater than "
        r"p_max_mw = 0\.02 MW",
    )


def test_q_min_above_q_max_is_refused(cigre):
    cigre.droop.loc[0, ["q_min_mvar", "q_max_mvar"]] = 0.01, -0.01
    check(
        cigre,
        r"net\.droop row 0, column 'q_min_mvar': q_min_mvar = 0\.01 MVAr is greater "
        r"than q_max_mvar = -0\.01 MVAr",
    )


@pytest.mark.parametrize("value", [-0.05, 0.0])
def test_non_positive_sn_mva_is_refused(cigre, value):
    cigre.droop.loc[5, "sn_mva"] = value
    check(cigre, r"net\.droop row 5, column 'sn_mva': the apparent power rating must be > 0")


def test_rating_below_the_q_limits_is_refused(cigre):
    cigre.droop.loc[3, ["q_min_mvar", "sn_mva"]] = 0.02, 0.01  # |Q| >= 20 kVAr > 10 kVA
    check(cigre, r"net\.droop row 3, column 'sn_mva': 0\.01 MVA is below the \|Q\| = 0\.02")


def test_rating_leaving_no_active_power_is_refused(cigre):
    cigre.droop.loc[3, ["p_min_mw", "sn_mva"]] = 0.05, 0.04
    check(cigre, r"net\.droop row 3, column 'sn_mva': 0\.04 MVA leaves no active power")


def test_out_of_service_rows_limits_are_not_checked(cigre):
    """An out-of-service unit with contradictory limits is ignored: the result is the one
    of the same net without that row."""
    without = copy.deepcopy(cigre)
    without.droop = without.droop.drop(index=5)
    ppi.runpp_droop(without)
    cigre.droop.loc[5, ["p_min_mw", "p_max_mw", "in_service"]] = 1.0, 0.0, False
    ppi.runpp_droop(cigre)
    assert cigre.converged
    assert cigre.res_island.f_hz.iloc[0] == pytest.approx(
        without.res_island.f_hz.iloc[0], abs=1e-12
    )
    np.testing.assert_allclose(cigre.res_bus.vm_pu, without.res_bus.vm_pu, rtol=0, atol=1e-12)


def test_duplicate_droop_index(cigre):
    cigre.droop = pd.concat([cigre.droop, cigre.droop.loc[[3]]])
    check(cigre, r"net\.droop row 3: duplicate row index")


def test_load_dependency_on_missing_load(cigre):
    ppi.create_load_dependency(cigre, cigre.load.index[0], vm_exponent_p=1.0)
    ppi.create_load_dependency(cigre, cigre.load.index[1], vm_exponent_p=1.0, index=7)
    cigre.load_dependency.loc[7, "load"] = 999  # create_load_dependency refuses it itself
    check(
        cigre,
        r"net\.load_dependency row 7, column 'load': load 999 does not exist in "
        r"net\.load",
    )


def test_load_dependency_duplicate_load(cigre):
    load = int(cigre.load.index[0])
    ppi.create_load_dependencies(cigre, cigre.load.index[:2], kpf=[1.0, 2.0], index=[3, 5])
    cigre.load_dependency.loc[5, "load"] = load  # create_load_dependencies refuses it itself
    check(
        cigre,
        rf"net\.load_dependency row 5, column 'load': load {load} already has a "
        r"dependency \(row 3\)",
    )


@pytest.mark.parametrize("column", ["vm_exponent_p", "vm_exponent_q", "kpf", "kqf"])
@pytest.mark.parametrize("value", [np.nan, np.inf, "steep"])
def test_load_dependency_nan_inf_non_numeric(cigre, column, value):
    ppi.create_load_dependencies(cigre, cigre.load.index[:2], index=[0, 1])
    if isinstance(value, str):
        cigre.load_dependency[column] = cigre.load_dependency[column].astype(object)
    cigre.load_dependency.loc[1, column] = value
    check(cigre, rf"net\.load_dependency row 1, column '{column}': must be a finite number")


def test_load_dependency_non_integer_load(cigre):
    ppi.create_load_dependency(cigre, cigre.load.index[0])
    cigre.load_dependency["load"] = cigre.load_dependency["load"].astype(object)
    cigre.load_dependency.loc[0, "load"] = "first"
    check(cigre, r"net\.load_dependency row 0, column 'load': must be an integer load")


@pytest.mark.parametrize("algorithm", ["newton", "nested"])
def test_gains_with_a_lossless_frequency_below_zero_are_refused_before_iterating(cigre, algorithm):
    """Droop gains 100 times too large put the island's lossless frequency below 0 Hz: the
    call is refused before any iteration, naming a row of the island and the frequency."""
    cigre.droop["mp_hz_per_mw"] *= 100
    d = cigre.droop
    # the lossless balance by hand: sum_d (p_ref_d + (f_ref_d - f)/mp_d) = sum of the loads
    demand = float((cigre.load.p_mw * cigre.load.scaling).sum())
    inv = 1.0 / d.mp_hz_per_mw
    f = float(((d.p_ref_mw + d.f_ref_hz * inv).sum() - demand) / inv.sum())
    assert f < 0
    before = input_tables_json(cigre)
    with pytest.raises(ppi.DroopInputError) as err:
        ppi.runpp_droop(cigre, algorithm=algorithm)
    e = err.value
    assert (e.table, e.row, e.column) == ("droop", d.index[0], "mp_hz_per_mw")
    assert f"{f:.6g} Hz" in str(e)
    assert len(cigre.res_droop_history) == 0  # no iteration ran
    assert not cigre.converged
    assert input_tables_json(cigre) == before
