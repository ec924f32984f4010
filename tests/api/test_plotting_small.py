"""The small things of pp_islanded.plotting (issue 11 item 7), headless (Agg).

Iteration counts are checked against the solver's own count (``net._ppc["iterations"]``,
set from the solution, not from the history) and the published 3 Newton steps on CIGRE;
the law voltages against ``net.res_bus``.
"""

from __future__ import annotations

import matplotlib
import numpy as np
import pandapower.networks as pn
import pytest
from helpers import fresh

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402

import pp_islanded as ppi  # noqa: E402
from pp_islanded import plotting  # noqa: E402

N_MANY = 153


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


@pytest.fixture(scope="module")
def cigre():
    net = ppi.networks.cigre_lv_residential_island()
    ppi.runpp_droop(net)
    return net


@pytest.fixture(scope="module")
def many_units():
    """The CIGRE island with 147 more small units: 153 droop units."""
    net = ppi.networks.cigre_lv_residential_island()
    buses = np.resize(net.bus.index.values, N_MANY - len(net.droop))
    ppi.create_droops(net, buses, mp_hz_per_mw=2000.0, nq_pu_per_mvar=200.0, f_ref_hz=51.0)
    ppi.runpp_droop(net)
    assert len(net.droop) == N_MANY
    return net


def test_iteration_count_newton_is_the_solvers(cigre):
    assert plotting.iteration_count(cigre) == cigre._ppc["iterations"] == 3
    assert len(cigre.res_droop_history) == 4  # the start and three steps
    fig = plotting.plot_history(cigre)
    assert "3 iterations" in fig.get_suptitle()


@pytest.mark.slow
def test_iteration_count_nested_is_the_solvers():
    net = ppi.networks.cigre_lv_residential_island()
    ppi.runpp_droop(net, algorithm="nested")
    n = net._ppc["iterations"]
    assert plotting.iteration_count(net) == n
    assert f"{n} iterations" in plotting.plot_history(net).get_suptitle()


def test_voltage_panel_shows_unit_voltages_by_default(cigre):
    fig = plotting.plot_history(cigre)
    ax_v = fig.axes[3]
    lines = ax_v.get_lines()
    assert len(lines) == len(cigre.droop)
    assert [line.get_label() for line in lines] == list(cigre.droop.name)
    # the last iterate's law voltage is the solved bus voltage at each unit
    last = np.array([line.get_ydata()[-1] for line in lines])
    expected = cigre.res_bus.vm_pu.loc[cigre.droop.bus].to_numpy()
    np.testing.assert_allclose(last, expected, atol=1e-8)


def test_voltage_panel_leaves_out_q_limited_units():
    net = ppi.networks.cigre_lv_residential_island()
    d = net.droop.index[3]
    net.droop.loc[d, "q_max_mvar"] = 0.001
    ppi.runpp_droop(net)
    assert net.res_droop.at_q_max.at[d]
    ax = plotting.plot_voltage(net.res_droop_history, net=net)
    assert len(ax.get_lines()) == len(net.droop) - 1
    assert net.droop.name.at[d] not in [ln.get_label() for ln in ax.get_lines()]


def test_legends_with_153_units_name_the_top_and_others(many_units):
    net = many_units
    fig = plotting.plot_history(net)
    n = plotting.LEGEND_UNITS
    for ax in fig.axes[1:]:
        assert len(ax.get_lines()) == N_MANY
        texts = [t.get_text() for t in ax.get_legend().get_texts()]
        assert len(texts) == n + 1
        assert texts[-1] == f"{N_MANY - n} others"
    # the six CIGRE units carry far more than the 147 small ones: they are named
    ax_p = fig.axes[1]
    named = [ln.get_label() for ln in ax_p.get_lines() if not ln.get_label().startswith("_")]
    assert set(ppi.networks.cigre_lv_residential_island().droop.name) <= set(named[:n])
    small = net.res_droop.p_mw.iloc[6:].abs().max()
    assert net.res_droop.p_mw.iloc[:6].abs().min() > 10 * small


def test_plot_island_with_153_units_is_readable(many_units, tmp_path):
    fig = plotting.plot_island(many_units)
    ax_v, ax_s = fig.axes
    assert len(ax_v.texts) <= 12  # names only for the largest units
    # one row per unit for the 23 largest (the six CIGRE units among them), one summing
    # the other 130
    rows = [t.get_text() for t in ax_s.get_yticklabels()]
    assert len(rows) == plotting.BAR_UNITS == 24
    assert set(many_units.droop.name.iloc[:6]) <= set(rows)
    assert rows[-1] == f"{N_MANY - 23} others (sum)"
    assert len(ax_s.patches) == 2 * 24
    fig.savefig(tmp_path / "island.png", dpi=50)


def test_plot_island_unknown_island_names_the_existing(cigre):
    with pytest.raises(ValueError, match=r"island 1 does not exist.*\[0\]"):
        plotting.plot_island(cigre, island=1)


def test_plot_island_without_droop_table():
    net = fresh(pn.example_simple)
    assert "droop" not in net
    ppi.runpp_droop(net)
    fig = plotting.plot_island(net)
    ax_v, ax_s = fig.axes
    buses = ax_v.get_lines()[1]
    np.testing.assert_allclose(
        np.sort(buses.get_ydata()), np.sort(net.res_bus.vm_pu.dropna().to_numpy())
    )
    assert len(ax_s.patches) == 0
    assert "50.00000 Hz" in ax_s.get_title()


def test_x_axis_ends_at_the_iteration_count(cigre):
    ax = plotting.plot_frequency(cigre.res_droop_history)
    assert ax.get_lines()[0].get_xdata()[-1] == cigre._ppc["iterations"]
    nested = cigre.res_droop_history.assign(loop="p")  # a nested history: one row per flow
    ax = plotting.plot_frequency(nested)
    assert ax.get_lines()[0].get_xdata()[0] == 1.0
    assert ax.get_lines()[0].get_xdata()[-1] == plotting.iteration_count(nested) == len(nested)
