"""The grid element tables: each bad value a DroopInputError naming table, row and column
(before: a TypeError, IndexError, ValueError, ZeroDivisionError or a vague divergence)."""

import numpy as np
import pandapower as pp
import pandas as pd
import pytest
from conftest import input_tables_json

import pp_islanded as ppi


def check(net, match):
    before = input_tables_json(net)
    with pytest.raises(ppi.DroopInputError, match=match) as info:
        ppi.runpp_droop(net)
    assert not net.converged
    assert input_tables_json(net) == before
    return info.value


def test_text_in_load_p_mw(cigre):
    cigre.load["p_mw"] = cigre.load.p_mw.astype(object)
    cigre.load.loc[3, "p_mw"] = "0.1"  # a number as text: pandapower computes with the text
    err = check(cigre, r"net\.load row 3, column 'p_mw': must be a finite number, got '0\.1'")
    assert (err.table, err.row, err.column) == ("load", 3, "p_mw")


@pytest.mark.parametrize(
    ("table", "column", "value"),
    [
        ("load", "q_mvar", np.nan),
        ("load", "scaling", np.inf),
        ("line", "x_ohm_per_km", np.nan),
        ("line", "c_nf_per_km", np.nan),
    ],
)
def test_non_finite_values(cigre, table, column, value):
    cigre[table].loc[2, column] = value
    check(cigre, rf"net\.{table} row 2, column '{column}': must be a finite number")


def test_nan_line_resistance_names_the_line(cigre):
    cigre.line.loc[5, "r_ohm_per_km"] = np.nan  # before: "non-finite mismatch at bus 5"
    check(cigre, r"net\.line row 5, column 'r_ohm_per_km': must be a finite number >= 0, got nan")


def test_out_of_service_rows(cigre):
    pp.create_load(cigre, 5, p_mw=0.01, in_service=False)
    load = cigre.load.index[-1]
    cigre.load.loc[load, "p_mw"] = np.nan  # pandapower sums NaN * 0 = NaN at the bus too
    check(cigre, rf"net\.load row {load}, column 'p_mw': must be a finite number, got nan")
    cigre.load.loc[load, "p_mw"] = 0.01
    # out-of-service lines are not read (by pandapower either)
    pp.create_line_from_parameters(cigre, 4, 16, 0.1, np.nan, 0.1, 0.0, 0.2, in_service=False)
    ppi.runpp_droop(cigre)
    assert cigre.converged


def test_load_on_missing_bus(cigre):
    cigre.load.loc[3, "bus"] = 999
    check(cigre, r"net\.load row 3, column 'bus': bus 999 does not exist in net\.bus")


def test_line_to_missing_bus(cigre):
    cigre.line.loc[4, "to_bus"] = 77
    check(cigre, r"net\.line row 4, column 'to_bus': bus 77 does not exist in net\.bus")


def test_duplicate_bus_index(cigre):
    cigre.bus = pd.concat([cigre.bus, cigre.bus.loc[[7]]])
    check(cigre, r"net\.bus row 7: duplicate row index")


def test_duplicate_load_index(cigre):
    cigre.load = pd.concat([cigre.load, cigre.load.loc[[2]]])  # before: accepted silently
    check(cigre, r"net\.load row 2: duplicate row index")


@pytest.mark.parametrize("length", [-0.1, 0.0])
def test_line_length_not_positive(cigre, length):
    cigre.line.loc[3, "length_km"] = length  # before: a negative length was accepted
    check(cigre, rf"net\.line row 3, column 'length_km': must be a finite number > 0, got {length}")


def test_zero_impedance_line(cigre):
    cigre.line.loc[3, ["r_ohm_per_km", "x_ohm_per_km"]] = 0.0
    # pandapower cannot solve it either (a division by zero); the message names the line
    check(cigre, r"net\.line row 3, column 'x_ohm_per_km': r_ohm_per_km = x_ohm_per_km = 0.*switch")


def test_zero_impedance_closing_a_loop(cigre):
    pp.create_impedance(cigre, 4, 16, rft_pu=0.0, xft_pu=0.0, sn_mva=1.0)
    check(cigre, r"net\.impedance row 0, column 'xft_pu': rft_pu = xft_pu = 0")


def test_trafo_without_short_circuit_voltage(cigre):
    b = pp.create_bus(cigre, 20.0)
    pp.create_transformer(cigre, b, 2, "0.4 MVA 20/0.4 kV")
    t = cigre.trafo.index[-1]
    cigre.trafo.loc[t, "vk_percent"] = 0.0
    check(cigre, rf"net\.trafo row {t}, column 'vk_percent': must be a finite number > 0")


def test_refusals_collected(cigre):
    from pp_islanded.validate import validation_refusals

    cigre.load.loc[3, "bus"] = 999
    cigre.line.loc[5, "r_ohm_per_km"] = np.nan
    cigre.droop.loc[2, "nq_pu_per_mvar"] = -1.0
    found = [(e.table, e.row, e.column) for e in validation_refusals(cigre)]
    assert found == [
        ("load", 3, "bus"),
        ("line", 5, "r_ohm_per_km"),
        ("droop", 2, "nq_pu_per_mvar"),
    ]
    assert validation_refusals(ppi.networks.cigre_lv_residential_island()) == []
