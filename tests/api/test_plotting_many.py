"""plot_island on a net with many units: pandapower's mv_oberrhein with its 153 sgens and
2 ext_grids converted to 155 droop units in 2 islands (as in
examples/convert_existing_nets.ipynb), drawn headless (Agg) at a low resolution."""

from __future__ import annotations

import itertools
import warnings

import matplotlib
import numpy as np
import pandapower as pp
import pandapower.networks as pn
import pytest
from helpers import fresh

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.colors import to_rgb  # noqa: E402

import pp_islanded as ppi  # noqa: E402
from pp_islanded import plotting  # noqa: E402

DPI = 80  # the resolution at which the two largest P bars used to vanish
ROWS = 24  # the sharing chart's rows: the 23 largest units by |S| and one "others" row


@pytest.fixture(scope="module")
def oberrhein():
    net = fresh(pn.mv_oberrhein)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pp.runpp(net)
    ppi.convert_to_droop(net, "ext_grid", sn_mva=2 * net.res_ext_grid.p_mw.abs().values)
    ppi.convert_to_droop(net, "sgen")
    ppi.runpp_droop(net)
    assert len(net.droop) == 155 and len(net.res_island) == 2
    return net


@pytest.fixture(scope="module")
def drawn(oberrhein):
    """The figure, drawn at DPI, and its RGB pixels (row 0 at the top); read only."""
    fig = plotting.plot_island(oberrhein)
    fig.set_dpi(DPI)
    fig.canvas.draw()
    yield fig, np.asarray(fig.canvas.buffer_rgba())[..., :3].astype(float)
    plt.close(fig)


def _expected_rows(net) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Names, P [kW], Q [kVAr] of the rows: the 23 largest by |S| in droop index order,
    then the sum of the other 132."""
    res = net.res_droop
    s = np.hypot(res.p_mw, res.q_mvar)
    top = res.index[np.argsort(-s.to_numpy(), kind="stable")[: ROWS - 1]].sort_values()
    rest = res.index.difference(top)
    names = list(net.droop.name[top]) + [f"{len(rest)} others (sum)"]
    p = np.append(res.p_mw[top].to_numpy(), res.p_mw[rest].sum()) * 1e3
    q = np.append(res.q_mvar[top].to_numpy(), res.q_mvar[rest].sum()) * 1e3
    return names, p, q


def test_sharing_rows_are_the_largest_units_and_the_rest_summed(drawn, oberrhein):
    fig, _ = drawn
    ax_s = fig.axes[1]
    names, p, q = _expected_rows(oberrhein)
    assert [t.get_text() for t in ax_s.get_yticklabels()] == names
    bars = ax_s.patches
    assert len(bars) == 2 * ROWS
    np.testing.assert_allclose([b.get_width() for b in bars[:ROWS]], p, rtol=1e-12)
    np.testing.assert_allclose([b.get_width() for b in bars[ROWS:]], q, rtol=1e-12)
    for bar in bars:  # each bar spans a non-empty band in data coordinates
        assert bar.get_height() > 0.3


def test_every_bar_is_at_least_two_pixels_thick(drawn):
    fig, _ = drawn
    for bar in fig.axes[1].patches:
        assert bar.get_window_extent().height >= 2.0


def test_the_largest_bars_render(drawn, oberrhein):
    """The pixels inside the two ext_grids' P bars (17 and 21 MW) carry the bar colour."""
    fig, pixels = drawn
    ax_s = fig.axes[1]
    height = pixels.shape[0]
    names, p, _ = _expected_rows(oberrhein)
    largest = np.argsort(-p)[:2]
    assert sorted(names[i] for i in largest) == ["External Grid 0", "External Grid 1"]
    color = np.array(to_rgb("C0")) * 255
    for i in largest:
        box = ax_s.patches[i].get_window_extent()
        rows = slice(int(np.ceil(height - box.y1)), int(np.floor(height - box.y0)))
        cols = slice(int(np.ceil(box.x0)), int(np.floor(box.x1)))
        inside = pixels[rows, cols]
        assert inside.size
        share = np.mean(np.abs(inside - color).sum(axis=-1) < 30)
        assert share > 0.9, (names[i], share)


def _boxes(artists):
    return [a.get_window_extent() for a in artists if a.get_visible() and a.get_text()]


def test_labels_do_not_overlap(drawn):
    fig, _ = drawn
    ax_v, ax_s = fig.axes
    names = _boxes(ax_v.texts)
    assert 1 <= len(names) <= 12
    # the two former ext_grids carry 38 of the 38.1 MW: both are named
    assert {"External Grid 0", "External Grid 1"} <= {t.get_text() for t in ax_v.texts}
    groups = {
        "unit names and the legend": names + [ax_v.get_legend().get_window_extent()],
        "sharing rows": _boxes(ax_s.get_yticklabels()),
        "sharing ticks": _boxes(ax_s.get_xticklabels()),
        "profile ticks": _boxes(ax_v.get_xticklabels()),
    }
    for group, boxes in groups.items():
        for a, b in itertools.combinations(boxes, 2):
            assert not a.overlaps(b), group
