"""create_* refuse a bad row where it is made, with the solve's message, net unchanged."""

import copy

import numpy as np
import pandapower as pp
import pytest
from helpers import empty_network

import pp_islanded as ppi

GOOD = {"mp_hz_per_mw": 1.0, "nq_pu_per_mvar": 0.1}
BAD = [
    ({"mp_hz_per_mw": np.float64(-0.4)}, "mp_hz_per_mw", "droop gain must be >= 0", "-0.4"),
    ({"nq_pu_per_mvar": -1.0}, "nq_pu_per_mvar", "droop gain must be >= 0", "-1.0"),
    ({"p_ref_mw": np.nan}, "p_ref_mw", "must be a finite number", "nan"),
    ({"f_ref_hz": np.float64(80.0)}, "f_ref_hz", "outside the plausible band", "80.0"),
    ({"vm_ref_pu": 400.0}, "vm_ref_pu", "a value in kV", "400.0"),
    ({"p_min_mw": 1.0, "p_max_mw": 0.5}, "p_min_mw", "greater than p_max_mw", "0.5"),
    ({"q_min_mvar": 1.0, "q_max_mvar": -1.0}, "q_min_mvar", "greater than q_max_mvar", "-1"),
    ({"sn_mva": np.float64(-2.0)}, "sn_mva", "must be > 0 MVA", "-2"),
    ({"r_virtual_ohm": -0.1}, "r_virtual_ohm", "negative virtual resistance", "-0.1"),
    ({"participation": -1.0}, "participation", "takes no part", "-1.0"),
]


def _solve_time_message(kwargs) -> str:
    """The message runpp_droop gives for the same values in the table (written directly)."""
    net = ppi.networks.cigre_lv_residential_island()
    row = 6
    ppi.create_droop(net, 9, index=row, **GOOD)
    for key, value in kwargs.items():
        net.droop.loc[row, key] = value
    with pytest.raises(ppi.DroopInputError) as err:
        ppi.runpp_droop(net)
    return str(err.value)


@pytest.mark.parametrize("kwargs, column, text, shown", BAD)
def test_create_droop_refuses_with_the_solve_message(kwargs, column, text, shown):
    net = ppi.networks.cigre_lv_residential_island()
    before = copy.deepcopy(net.droop)
    with pytest.raises(ppi.DroopInputError) as err:
        ppi.create_droop(net, 9, index=6, **{**GOOD, **kwargs})
    message = str(err.value)
    assert message.startswith(f"net.droop row 6, column '{column}': ")
    assert text in message and shown in message
    assert "np." not in message
    assert (err.value.table, err.value.row, err.value.column) == ("droop", 6, column)
    assert message == _solve_time_message(kwargs)
    pd_equal = net.droop.equals(before)
    assert pd_equal  # nothing added


def test_create_droops_names_the_bad_row_and_adds_none():
    net = ppi.networks.cigre_lv_residential_island()
    before = copy.deepcopy(net.droop)
    with pytest.raises(ppi.DroopInputError, match=r"row 7, column 'mp_hz_per_mw'.*got -0\.4$"):
        ppi.create_droops(net, [9, 10], mp_hz_per_mw=np.array([1.0, -0.4]), nq_pu_per_mvar=0.1)
    with pytest.raises(ppi.DroopInputError, match=r"row 7, column 'bus': bus 999 does not"):
        ppi.create_droops(net, [9, 999], 1.0, 0.1)
    with pytest.raises(ppi.DroopInputError, match=r"^net\.droop row \[2, 3\]: a droop unit"):
        ppi.create_droops(net, [9, 10], 1.0, 0.1, index=np.array([2, 3], dtype=np.int64))
    assert net.droop.equals(before)


def test_first_create_on_a_net_without_droop_table_leaves_none():
    net = empty_network()
    pp.create_bus(net, 0.4)
    with pytest.raises(ppi.DroopInputError):
        ppi.create_droop(net, 0, mp_hz_per_mw=-1.0, nq_pu_per_mvar=0.1)
    assert "droop" not in net
    assert ppi.create_droop(net, 0, 1.0, 0.1) == 0


def test_create_droop_from_limits_checks_its_row():
    net = ppi.networks.cigre_lv_residential_island()
    n = len(net.droop)
    with pytest.raises(ppi.DroopInputError, match=r"column 'f_ref_hz': 80.0 Hz is outside"):
        ppi.create_droop_from_limits(net, 9, 0.03, 0.03, 80.0, 49.0, 1.05, 0.95)
    with pytest.raises(ppi.DroopInputError, match=r"column 'p_min_mw': p_min_mw = 0.05 MW"):
        ppi.create_droop_from_limits(net, 9, 0.03, 0.03, 51.0, 49.0, 1.05, 0.95, p_min_mw=0.05)
    assert len(net.droop) == n


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda n: ppi.create_load_dependency(n, 999), r"row 0, column 'load': load 999 does not"),
        (
            lambda n: ppi.create_load_dependencies(n, [n.load.index[0]] * 2, index=[3, 5]),
            r"row 5, column 'load': load \d+ already has a dependency \(row 3\)",
        ),
        (lambda n: ppi.create_load_dependency(n, n.load.index[0], kpf=np.inf), r"'kpf': must"),
        (lambda n: ppi.create_load_dependency(n, 1.5), r"'load': must be an integer load index"),
    ],
)
def test_load_dependency_refused_at_create(call, match):
    net = ppi.networks.cigre_lv_residential_island()
    with pytest.raises(ppi.DroopInputError, match=match) as err:
        call(net)
    assert "np." not in str(err.value)
    assert "load_dependency" not in net or len(net.load_dependency) == 0


def test_load_dependency_appends_after_a_valid_row():
    net = ppi.networks.cigre_lv_residential_island()
    ppi.create_load_dependency(net, net.load.index[0], vm_exponent_p=1.0)
    before = copy.deepcopy(net.load_dependency)
    with pytest.raises(ppi.DroopInputError, match="already has a dependency"):
        ppi.create_load_dependency(net, net.load.index[0])
    assert net.load_dependency.equals(before)


def test_messages_show_plain_numbers_and_lists():
    from pp_islanded.exceptions import input_error, plain

    err = input_error("droop", [np.int64(22), np.int64(23)], "p_mw", f"got {np.float64(-0.4)!r}")
    assert str(err) == "net.droop row [22, 23], column 'p_mw': got -0.4"
    assert err.row == [22, 23] and type(err.row[0]) is int
    assert plain({"a": np.array([np.float32(1.5)])}) == {"a": [1.5]}
    msg = str(ppi.DroopInputError(f"{[np.int64(1)]!r} {np.True_!r} {np.str_('x')!r}"))
    assert msg == "[1] True 'x'"
