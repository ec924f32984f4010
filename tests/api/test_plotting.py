"""Figures of pp_islanded.plotting: right artists, labels and units, headless (Agg)."""

from __future__ import annotations

import importlib
import sys

import matplotlib
import numpy as np
import pandas as pd
import pytest

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

import pp_islanded as ppi  # noqa: E402
from pp_islanded import plotting  # noqa: E402

N_UNITS = 6  # droop units of the CIGRE case


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


@pytest.fixture(scope="module")
def cigre_newton():
    net = ppi.networks.cigre_lv_residential_island()
    ppi.runpp_droop(net)
    return net


@pytest.fixture(scope="module")
def cigre_nested():
    net = ppi.networks.cigre_lv_residential_island()
    try:
        ppi.runpp_droop(net, algorithm="nested")
    except (ImportError, NotImplementedError) as err:
        pytest.skip(f"nested algorithm not available: {err}")
    return net


def _lines(ax: Axes) -> int:
    return len(ax.get_lines())


def _labels(ax: Axes) -> list[str]:
    return [line.get_label() for line in ax.get_lines()]


def test_plot_frequency_newton(cigre_newton):
    history = ppi.convergence_history(cigre_newton)
    ax = plotting.plot_frequency(history)
    assert isinstance(ax, Axes)
    assert _lines(ax) == 1
    assert _labels(ax) == ["island 0"]
    assert ax.get_xlabel() == "iteration"
    assert ax.get_ylabel() == "frequency f [Hz]"
    x, y = ax.get_lines()[0].get_data()
    np.testing.assert_array_equal(x, history.index.values)
    np.testing.assert_allclose(y, history["f_hz_0"].values)


def test_plot_active_power_newton_kw_and_mw(cigre_newton):
    history = cigre_newton.res_droop_history
    ax = plotting.plot_active_power(history)
    assert _lines(ax) == N_UNITS
    assert ax.get_ylabel() == "active power P [kW]"
    assert ax.get_xlabel() == "iteration"
    assert _labels(ax) == [f"unit {d}" for d in range(N_UNITS)]
    np.testing.assert_allclose(ax.get_lines()[3].get_ydata(), history["p_mw_3"].values * 1e3)
    ax = plotting.plot_active_power(history, power_unit="MW", labels=cigre_newton.droop.name)
    assert ax.get_ylabel() == "active power P [MW]"
    assert _labels(ax) == list(cigre_newton.droop.name)
    np.testing.assert_allclose(ax.get_lines()[3].get_ydata(), history["p_mw_3"].values)


def test_plot_reactive_power_newton(cigre_newton):
    history = cigre_newton.res_droop_history
    _, ax_in = plt.subplots()
    ax = plotting.plot_reactive_power(history, ax=ax_in)
    assert ax is ax_in
    assert _lines(ax) == N_UNITS
    assert ax.get_ylabel() == "reactive power Q [kVAr]"
    assert ax.get_xlabel() == "iteration"
    np.testing.assert_allclose(ax.get_lines()[0].get_ydata(), history["q_mvar_0"].values * 1e3)
    # the final iterate is the written result
    assert ax.get_lines()[0].get_ydata()[-1] == pytest.approx(
        cigre_newton.res_droop.q_mvar.iloc[0] * 1e3, abs=1e-6
    )
    assert (
        plotting.plot_reactive_power(history, power_unit="MW").get_ylabel()
        == "reactive power Q [MVAr]"
    )


def test_plot_voltage_newton_has_no_voltage_lines(cigre_newton):
    ax = plotting.plot_voltage(cigre_newton.res_droop_history)
    assert isinstance(ax, Axes)
    assert _lines(ax) == 0
    assert ax.get_ylabel() == "voltage magnitude |V| [pu]"
    assert ax.get_xlabel() == "iteration"
    assert any("not recorded" in t.get_text() for t in ax.texts)


def test_plot_voltage_from_bus_voltage_frame(cigre_newton):
    history = cigre_newton.res_droop_history
    vm = pd.DataFrame(
        {
            b: np.linspace(1.0, v, len(history))
            for b, v in cigre_newton.res_bus.vm_pu.iloc[:4].items()
        },
        index=history.index,
    )
    ax = plotting.plot_voltage(history, vm=vm)
    assert _lines(ax) == 4
    assert _labels(ax) == [f"bus {b}" for b in vm.columns]
    np.testing.assert_allclose(ax.get_lines()[2].get_ydata(), vm.iloc[:, 2].values)


def test_plot_voltage_uses_slack_column():
    history = pd.DataFrame(
        {
            "f_hz_0": [50.0, 49.9, 49.9],
            "p_mw_0": [0.0, 0.1, 0.1],
            "q_mvar_0": [0.0, 0.02, 0.02],
            "max_mismatch_mva": [1, 0.1, 0.0],
            "loop": ["p", "p", "q"],
            "vm_slack_pu": [1.05, 1.05, 1.0],
            "p_slack_mw": [0.1, 0.0, 0.0],
            "q_slack_mvar": [0.02, 0.02, 0.0],
        },
        index=pd.Index([0, 1, 2], name="iteration"),
    )
    ax = plotting.plot_voltage(history)
    assert _lines(ax) == 1
    assert _labels(ax) == ["slack bus"]
    np.testing.assert_allclose(ax.get_lines()[0].get_ydata(), [1.05, 1.05, 1.0])
    # p_slack_mw / q_slack_mvar are not mistaken for units
    assert _lines(plotting.plot_active_power(history)) == 1
    assert _lines(plotting.plot_reactive_power(history)) == 1


def test_plot_history_newton_from_net_and_frame(cigre_newton):
    fig = plotting.plot_history(cigre_newton)
    assert isinstance(fig, Figure)
    axes = fig.axes
    assert len(axes) == 4
    assert [_lines(a) for a in axes] == [1, N_UNITS, N_UNITS, N_UNITS]  # law voltages
    assert [a.get_ylabel() for a in axes] == [
        "frequency f [Hz]",
        "active power P [kW]",
        "reactive power Q [kVAr]",
        "voltage magnitude |V| [pu]",
    ]
    assert axes[2].get_xlabel() == "iteration" and axes[3].get_xlabel() == "iteration"
    assert _labels(axes[1]) == list(cigre_newton.droop.name)
    assert "Newton" in fig.get_suptitle()
    fig2 = plotting.plot_history(cigre_newton.res_droop_history, power_unit="MW")
    assert _labels(fig2.axes[1]) == [f"unit {d}" for d in range(N_UNITS)]
    assert fig2.axes[1].get_ylabel() == "active power P [MW]"


def test_plot_history_renders_png(cigre_newton, tmp_path):
    out = tmp_path / "history.png"
    plotting.plot_history(cigre_newton).savefig(out, dpi=60)
    assert out.stat().st_size > 10_000


def test_plot_history_rejects_non_history():
    with pytest.raises(TypeError, match="res_droop_history"):
        plotting.plot_history(42)


def test_bad_power_unit(cigre_newton):
    with pytest.raises(ValueError, match="power_unit"):
        plotting.plot_active_power(cigre_newton.res_droop_history, power_unit="GW")


def test_plot_island_cigre(cigre_newton):
    net = cigre_newton
    fig = plotting.plot_island(net)
    assert isinstance(fig, Figure)
    ax_v, ax_s = fig.axes
    assert ax_v.get_xlabel() == "distance from the reference bus [km]"
    assert ax_v.get_ylabel() == "voltage magnitude |V| [pu]"
    assert _labels(ax_v) == ["lines", "buses", "droop units", "reference bus"]
    buses = ax_v.get_lines()[1]
    assert len(buses.get_xdata()) == len(net.bus)
    np.testing.assert_allclose(np.sort(buses.get_ydata()), np.sort(net.res_bus.vm_pu.values))
    ref = ax_v.get_lines()[3]
    assert ref.get_xdata()[0] == 0.0
    assert ref.get_ydata()[0] == pytest.approx(net.res_bus.vm_pu[net.res_island.ref_bus.iloc[0]])
    # 17 line segments, each a pair of points and a NaN break
    assert np.isnan(ax_v.get_lines()[0].get_xdata()).sum() == len(net.line)
    assert len(ax_s.patches) == 2 * N_UNITS
    heights = [p.get_height() for p in ax_s.patches]
    np.testing.assert_allclose(heights[:N_UNITS], net.res_droop.p_mw.values * 1e3)
    np.testing.assert_allclose(heights[N_UNITS:], net.res_droop.q_mvar.values * 1e3)
    assert ax_s.get_ylabel() == "P [kW], Q [kVAr]"
    assert [t.get_text() for t in ax_s.get_xticklabels()] == list(net.droop.name)


def test_feeder_distance_cigre(cigre_newton):
    net = cigre_newton
    ref = int(net.res_island.ref_bus.iloc[0])
    dist = plotting.feeder_distance(net, ref)
    assert dist[ref] == 0.0
    assert len(dist) == len(net.bus)
    # the far end of the main feeder, R18, from R2 along 8 lines of 35 m and one of 30 m
    r18 = net.bus.index[net.bus.name == "Bus R18"][0]
    assert dist[r18] == pytest.approx(8 * 0.035 + 0.030)


def test_plot_island_two_islands_and_given_axes(two_islands):
    net = two_islands
    ppi.runpp_droop(net)
    fig = plotting.plot_island(net)
    ax_v, ax_s = fig.axes
    n_isl = len(net.res_island)
    assert n_isl == 2
    # lines, buses, reference bus per island, droop-unit marks per island with units
    assert _lines(ax_v) == 4 * n_isl
    assert len(ax_s.patches) == 2 * len(net.droop)
    _, axes = plt.subplots(1, 2)
    fig2 = plotting.plot_island(net, ax=axes, island=1, power_unit="MW")
    assert fig2 is axes[0].figure
    assert len(axes[1].patches) == 2 * int((net.res_droop.island == 1).sum())
    assert axes[1].get_ylabel() == "P [MW], Q [MVAr]"


def test_plot_island_needs_result(cigre):
    with pytest.raises(ValueError, match="runpp_droop"):
        plotting.plot_island(cigre)


def test_module_imports_without_matplotlib(monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    monkeypatch.setitem(sys.modules, "matplotlib.pyplot", None)
    module = importlib.reload(plotting)
    with pytest.raises(ImportError, match="needs matplotlib"):
        module.plot_frequency(pd.DataFrame({"f_hz_0": [50.0]}))


# --- nested algorithm (skipped until pp_islanded.nested exists) ---------------------------


def test_plot_history_nested(cigre_nested):
    history = ppi.convergence_history(cigre_nested)
    assert {"loop", "vm_slack_pu"} <= set(history.columns)
    fig = plotting.plot_history(cigre_nested)
    axes = fig.axes
    assert [_lines(a) for a in axes] == [1, N_UNITS, N_UNITS, 1]
    assert _labels(axes[3]) == ["slack bus"]
    np.testing.assert_allclose(axes[3].get_lines()[0].get_ydata(), history["vm_slack_pu"].values)
    assert "nested" in fig.get_suptitle()


def test_plot_island_nested(cigre_nested):
    fig = plotting.plot_island(cigre_nested)
    assert len(fig.axes[1].patches) == 2 * N_UNITS


# --- the single-panel functions take a solved net too (issue 21) ---------------------------


def _line_data(ax: Axes) -> dict[str, np.ndarray]:
    return {line.get_label(): line.get_ydata() for line in ax.get_lines()}


def test_plot_frequency_takes_a_net(cigre_newton):
    ax = plotting.plot_frequency(cigre_newton)
    (line,) = ax.get_lines()
    history = cigre_newton.res_droop_history
    np.testing.assert_array_equal(line.get_xdata(), np.arange(len(history)))
    np.testing.assert_array_equal(line.get_ydata(), history["f_hz_0"].to_numpy())


@pytest.mark.parametrize(
    ("plot", "prefix"),
    [(plotting.plot_active_power, "p_mw_"), (plotting.plot_reactive_power, "q_mvar_")],
)
def test_plot_powers_take_a_net(cigre_newton, plot, prefix):
    net = cigre_newton
    ax = plot(net, power_unit="MW")
    data = _line_data(ax)
    # one line per unit, named by net.droop.name, the history's column in MW / MVAr
    assert list(data) == list(net.droop.name)
    for d, name in net.droop.name.items():
        np.testing.assert_array_equal(data[name], net.res_droop_history[f"{prefix}{d}"])
    ax_kw = plot(net)
    np.testing.assert_allclose(
        ax_kw.get_lines()[2].get_ydata(), net.res_droop_history[f"{prefix}2"] * 1e3
    )


def test_plot_voltage_takes_a_net(cigre_newton):
    net = cigre_newton
    ax = plotting.plot_voltage(net)
    data = _line_data(ax)
    assert list(data) == list(net.droop.name)
    # the law voltage |V| = vm_ref - nq (Q - q_ref) of each unit at each iterate
    for d, row in net.droop.iterrows():
        q = net.res_droop_history[f"q_mvar_{d}"].to_numpy()
        expected = row.vm_ref_pu - row.nq_pu_per_mvar * (q - row.q_ref_mvar)
        np.testing.assert_allclose(data[row["name"]], expected, rtol=0, atol=1e-14)
    # the frame alone draws no voltages (the history holds none)
    assert _lines(plotting.plot_voltage(net.res_droop_history)) == 0


def test_single_panels_reject_an_unsolved_net(cigre):
    for plot in (
        plotting.plot_frequency,
        plotting.plot_active_power,
        plotting.plot_reactive_power,
        plotting.plot_voltage,
    ):
        with pytest.raises(TypeError, match="res_droop_history"):
            plot(cigre)
