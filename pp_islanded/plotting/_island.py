"""The solved island: voltage profile along the feeder and the units' P/Q sharing."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

if TYPE_CHECKING:  # pragma: no cover - typing only
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

from pp_islanded.plotting._common import (
    _ANNOTATE_UNITS,
    BAR_UNITS,
    VERTICAL_BAR_UNITS,
    _power,
    _pyplot,
    _top,
)


def feeder_distance(net: Any, ref_bus: int) -> pd.Series:
    """Distance [km] of every bus reachable from ``ref_bus`` along in-service branches.

    Shortest path over :func:`pandapower.topology.create_nxgraph` (lines weighted by
    ``length_km``; transformers, impedances and closed bus-bus switches count 0 km; open
    switches respected).

    Returns:
        Series indexed by bus, name ``distance_km``.
    """
    return _distance(_graph(net), ref_bus)


def _graph(net: Any):
    import pandapower.topology as top

    return top.create_nxgraph(net, respect_switches=True)


def _distance(graph, ref_bus: int) -> pd.Series:
    import networkx as nx

    dist = nx.single_source_dijkstra_path_length(graph, ref_bus, weight="weight")
    return pd.Series(dist, name="distance_km", dtype=float).sort_index()


def _unit_names(droop: pd.DataFrame, units: Sequence) -> list[str]:
    names = droop["name"] if "name" in droop else pd.Series(None, index=droop.index)
    return [
        str(names.at[d]) if isinstance(names.at[d], str) and names.at[d] else f"unit {d}"
        for d in units
    ]


def _empty_droop(net: Any) -> tuple[pd.DataFrame, pd.DataFrame]:
    """``net.droop`` and ``net.res_droop``, or empty tables for a net without units."""
    droop = net["droop"] if "droop" in net else None
    if droop is None:
        droop = pd.DataFrame({"bus": [], "name": [], "in_service": []}, dtype=object)
    res = net.get("res_droop")
    if res is None or "island" not in res:
        res = pd.DataFrame({"p_mw": [], "q_mvar": [], "island": []}, dtype=float)
    return droop, res


def _profile(ax_v, graph, net, droop, res_droop, isl, n, tag) -> list[tuple[float, Any]]:
    """One island's voltage profile along the feeder (lines, buses, units, reference).

    Returns:
        ``[(|S| [MVA], annotation), ...]``: the unit names drawn (up to the
        ``_ANNOTATE_UNITS`` largest of the island), for :func:`_declutter`.
    """
    vm = net.res_bus.vm_pu
    ref = int(net.res_island.at[isl, "ref_bus"])
    dist = _distance(graph, ref)
    dist = dist[dist.index.isin(vm.index[vm.notna()])]
    buses = dist.index
    color = f"C{n % 10}"
    xs, ys = [], []
    for u, v in graph.edges(buses):
        if u in dist.index and v in dist.index:
            xs += [dist[u], dist[v], np.nan]
            ys += [vm[u], vm[v], np.nan]
    ax_v.plot(xs, ys, color=color, lw=1.2, alpha=0.6, label=f"lines{tag}")
    ax_v.plot(dist.values, vm[buses].values, "o", color=color, ms=4, label=f"buses{tag}")
    units = droop.index[droop.bus.isin(buses) & droop.in_service.astype(bool)]
    names = []
    if len(units):
        ub = droop.loc[units, "bus"].values.astype(int)
        ax_v.plot(
            dist[ub].values,
            vm[ub].values,
            "s",
            mfc="none",
            mec="k",
            ms=8,
            label=f"droop units{tag}",
        )
        s = _apparent(res_droop, units)
        shown = _top(s, _ANNOTATE_UNITS)
        for b, name, show, s_d in zip(ub, _unit_names(droop, units), shown, s, strict=True):
            if show:
                text = ax_v.annotate(
                    name,
                    (dist[b], vm[b]),
                    textcoords="offset points",
                    xytext=(4, 5),
                    fontsize="x-small",
                )
                names.append((float(np.nan_to_num(s_d)), text))
    ax_v.plot([0.0], [vm[ref]], "*", color="k", ms=11, label=f"reference bus{tag}")
    return names


def _apparent(res_droop: pd.DataFrame, units: Sequence) -> np.ndarray:
    """|S| = hypot(P, Q) [MVA] of ``units`` (NaN for a unit without a result)."""
    p = res_droop.p_mw.reindex(units).to_numpy(float)
    q = res_droop.q_mvar.reindex(units).to_numpy(float)
    return np.hypot(p, q)


def _declutter(ax_v, names: list[tuple[float, Any]]) -> None:
    """Remove unit names that would overlap a larger unit's name or the legend.

    Largest |S| first, at most ``_ANNOTATE_UNITS`` kept; extents from the figure's current
    layout (call after ``tight_layout``).
    """
    legend = ax_v.get_legend()
    taken = [legend.get_window_extent()] if legend is not None else []
    kept = 0
    for _, text in sorted(names, key=lambda item: -item[0]):
        box = text.get_window_extent()
        if kept >= _ANNOTATE_UNITS or any(box.overlaps(other) for other in taken):
            text.remove()
            continue
        taken.append(box)
        kept += 1


def _bar_rows(droop, res_droop, shown, scale) -> tuple[list[str], np.ndarray, np.ndarray, int]:
    """Names, P and Q (scaled) of the bar chart's rows and the number of units summed.

    Up to ``BAR_UNITS`` units one row each (droop index order); more: the
    ``BAR_UNITS - 1`` largest by |S| and one row ``"<n> others (sum)"``.
    """
    p = res_droop.loc[shown, "p_mw"].to_numpy(float) * scale
    q = res_droop.loc[shown, "q_mvar"].to_numpy(float) * scale
    names = _unit_names(droop, shown)
    if len(shown) <= BAR_UNITS:
        return names, p, q, 0
    keep = _top(np.hypot(p, q), BAR_UNITS - 1)
    rest = int((~keep).sum())
    names = [name for name, k in zip(names, keep, strict=True) if k] + [f"{rest} others (sum)"]
    p = np.append(p[keep], np.nansum(p[~keep]))
    q = np.append(q[keep], np.nansum(q[~keep]))
    return names, p, q, rest


def _sharing(ax_s, droop, res_droop, islands, scale, p_unit, q_unit, f_text):
    """Bar chart of the units' P and Q (generator sign): columns for a few units, else rows."""
    shown = res_droop.index[res_droop.island.isin(islands)]
    names, p, q, rest = _bar_rows(droop, res_droop, shown, scale)
    x = np.arange(len(names))
    width = 0.38
    title = f"Power sharing (f = {f_text})" if len(shown) else f"No droop units (f = {f_text})"
    if len(shown) <= VERTICAL_BAR_UNITS:
        ax_s.bar(x - width / 2, p, width, label=f"P [{p_unit}]", color="C0")
        ax_s.bar(x + width / 2, q, width, label=f"Q [{q_unit}]", color="C1")
        ax_s.set_xticks(x, names)
        ax_s.set_xlabel("droop unit")
        ax_s.set_ylabel(f"P [{p_unit}], Q [{q_unit}]")
        ax_s.axhline(0.0, color="k", lw=0.6)
        ax_s.grid(True, axis="y", alpha=0.3)
        ax_s.legend(fontsize="small")
    else:  # one row per unit, names on the y axis (horizontal text does not collide)
        ax_s.barh(x - width / 2, p, width, label=f"P [{p_unit}]", color="C0")
        ax_s.barh(x + width / 2, q, width, label=f"Q [{q_unit}]", color="C1")
        ax_s.set_yticks(x, names, fontsize=_row_fontsize(ax_s, len(names)))
        ax_s.set_ylim(len(names) - 0.5, -0.5)  # the first row at the top
        ax_s.set_xlabel(f"P [{p_unit}], Q [{q_unit}]")
        ax_s.axvline(0.0, color="k", lw=0.6)
        ax_s.grid(True, axis="x", alpha=0.3)
        if rest:
            title += f"\nthe {len(names) - 1} largest of {len(shown)} units by |S|"
        # beside the rows: inside, it would hide the largest bars
        ax_s.legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax_s.set_title(title)


def _row_fontsize(ax, rows: int) -> float:
    """Tick label size [pt] that fits ``rows`` labels into the Axes' height."""
    height_pt = ax.get_position().height * ax.figure.get_figheight() * 72.0
    return float(np.clip(0.6 * height_pt / max(rows, 1), 4.0, 9.0))


def plot_island(
    net: Any, ax: Sequence[Axes] | None = None, island: int | None = None, power_unit: str = "kW"
) -> Figure:
    """The solved island: voltage profile along the feeder and the units' P/Q sharing.

    Left: ``net.res_bus.vm_pu`` [pu] against the distance [km] along the lines from the
    island's reference bus ``net.res_island.ref_bus`` (:func:`feeder_distance`); each
    in-service branch is a segment between its two buses, the droop units' buses are marked
    and the largest (by |S|, up to 12) named, leaving out a name that would overlap a
    larger unit's or the legend; the reference bus is a star. Right: bar chart of each
    unit's ``net.res_droop.p_mw`` and ``q_mvar`` (generator sign) in kW / kVAr (or
    MW / MVAr): one column pair per unit up to :data:`VERTICAL_BAR_UNITS` units, else one
    row per unit (names on the y axis; a new figure grows with the rows), and with more
    than :data:`BAR_UNITS` units the ``BAR_UNITS - 1`` largest by |S| and one row summing
    the others. A net without ``net.droop`` (grid-connected, solved by
    :func:`pp_islanded.runpp_droop`) draws the profile and an empty sharing chart.

    Args:
        net: a net solved with :func:`pp_islanded.runpp_droop`.
        ax: two Axes (profile, sharing) to draw into; a new 1x2 figure when None.
        island: island to draw (``net.res_island`` index); all islands when None.
        power_unit: ``"kW"`` (default) or ``"MW"``.

    Returns:
        The Figure.

    Raises:
        ValueError: the net holds no islanded result (``net.res_island`` empty), or
            ``island`` is not one of its islands (the message lists them).
    """
    scale, p_unit, q_unit = _power(power_unit)
    res_island = net.get("res_island") if hasattr(net, "get") else None
    if res_island is None or len(res_island) == 0:
        raise ValueError("no islanded result in the net: run pp_islanded.runpp_droop first")
    if island is not None and island not in res_island.index:
        raise ValueError(
            f"island {island!r} does not exist; the net's islands (net.res_island index) "
            f"are {[int(k) for k in res_island.index]}"
        )
    islands = list(res_island.index) if island is None else [island]
    droop, res_droop = _empty_droop(net)
    if ax is None:
        n_units = int(res_droop.island.isin(islands).sum())
        rows = min(n_units, BAR_UNITS) if n_units > VERTICAL_BAR_UNITS else 0
        fig, (ax_v, ax_s) = _pyplot().subplots(
            1, 2, figsize=(12.0, max(4.5, 1.8 + 0.25 * rows)), gridspec_kw={"width_ratios": [3, 2]}
        )
    else:
        ax_v, ax_s = ax
        fig = ax_v.figure

    graph = _graph(net)
    names = []
    for n, isl in enumerate(islands):
        tag = f" (island {isl})" if len(islands) > 1 else ""
        names += _profile(ax_v, graph, net, droop, res_droop, isl, n, tag)
    ax_v.set_xlabel("distance from the reference bus [km]")
    ax_v.set_ylabel("voltage magnitude |V| [pu]")
    ax_v.set_title("Voltage profile along the feeder")
    ax_v.grid(True, alpha=0.3)
    ax_v.legend(fontsize="small")
    f_text = ", ".join(f"{res_island.at[i, 'f_hz']:.5f} Hz" for i in islands)
    _sharing(ax_s, droop, res_droop, islands, scale, p_unit, q_unit, f_text)
    if ax is None:
        fig.tight_layout()
    _declutter(ax_v, names)
    return fig
