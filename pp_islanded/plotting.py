"""Figures of an islanded solve: convergence history and the solved island.

Everything here draws from what :func:`pp_islanded.runpp_droop` leaves in the net:

* the convergence history ``net.res_droop_history`` (:func:`pp_islanded.convergence_history`;
  one row per iteration, columns ``f_hz_<island>``, ``p_mw_<droop index>``,
  ``q_mvar_<droop index>``, ``max_mismatch_mva`` and, for ``algorithm="nested"``, ``loop``,
  ``vm_slack_pu``, ``p_slack_mw``, ``q_slack_mvar``):
  :func:`plot_frequency`, :func:`plot_active_power`, :func:`plot_reactive_power`,
  :func:`plot_voltage` and the 2x2 overview :func:`plot_history`;
* the solution ``net.res_bus``, ``net.res_droop``, ``net.res_island``: :func:`plot_island`
  (voltage profile along the feeder and the units' P/Q sharing).

matplotlib is imported only when a function is called, so :mod:`pp_islanded` works without
it (``pip install pp_islanded[plot]``). The functions use :mod:`matplotlib.pyplot` to create
figures when no Axes is given, and never call ``show``; they work with any backend,
including the headless ``Agg``.

Units: frequency in Hz, voltage in pu, powers in kW / kVAr by default (``power_unit="MW"``
for MW / MVAr), distance along the feeder in km.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

if TYPE_CHECKING:  # pragma: no cover - typing only
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

_POWER_SCALE = {"kW": (1e3, "kW", "kVAr"), "MW": (1.0, "MW", "MVAr")}
_MARKER_LIMIT = 60  # draw markers on history lines up to this many iterations


def _pyplot():
    try:
        import matplotlib.pyplot as plt
    except ImportError as err:
        raise ImportError(
            "pp_islanded.plotting needs matplotlib: pip install matplotlib (or pp_islanded[plot])"
        ) from err
    return plt


def _axes(ax: Axes | None) -> Axes:
    if ax is not None:
        return ax
    _, ax = _pyplot().subplots(figsize=(6.0, 4.0))
    return ax


def _history(net_or_history: Any) -> pd.DataFrame:
    """The history DataFrame of a net (``res_droop_history``) or the DataFrame itself."""
    if isinstance(net_or_history, pd.DataFrame):
        return net_or_history
    try:
        history = net_or_history["res_droop_history"]
    except (KeyError, TypeError, AttributeError) as err:
        raise TypeError(
            "expected a convergence history DataFrame or a net solved with "
            "pp_islanded.runpp_droop (net.res_droop_history)"
        ) from err
    if not isinstance(history, pd.DataFrame):
        raise TypeError("net.res_droop_history is not a DataFrame")
    return history


def _key(text: str) -> int | str:
    return int(text) if re.fullmatch(r"-?\d+", text) else text


def _columns(history: pd.DataFrame, prefix: str) -> list[tuple[str, int | str]]:
    """``[(column, index), ...]`` for the columns named ``<prefix><index>``, in order."""
    pattern = re.compile(rf"^{re.escape(prefix)}(.+)$")
    out = []
    for col in history.columns:
        m = pattern.match(str(col))
        if m:
            out.append((col, _key(m.group(1))))
    return out


def _power(power_unit: str) -> tuple[float, str, str]:
    try:
        return _POWER_SCALE[power_unit]
    except KeyError:
        raise ValueError(f"power_unit must be 'kW' or 'MW', not {power_unit!r}") from None


def _style(n_rows: int) -> dict:
    return {"marker": "o", "markersize": 3} if n_rows <= _MARKER_LIMIT else {}


def _x(history: pd.DataFrame) -> np.ndarray:
    return np.asarray(history.index, dtype=float)


def _finish(ax: Axes, ylabel: str, title: str, n_lines: int) -> Axes:
    ax.set_xlabel("iteration")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.xaxis.get_major_locator().set_params(integer=True)
    if n_lines:
        ax.legend(fontsize="small", ncol=2 if n_lines > 4 else 1)
    return ax


def _unit_label(index: int | str, labels: Mapping | None) -> str:
    if labels is not None and index in labels:
        return str(labels[index])
    return f"unit {index}"


def plot_frequency(history: pd.DataFrame, ax: Axes | None = None) -> Axes:
    """Island frequency [Hz] against iteration, one line per island (``f_hz_<island>``).

    Args:
        history: the convergence history (``net.res_droop_history``).
        ax: Axes to draw into; a new figure when None.

    Returns:
        The Axes.
    """
    ax = _axes(ax)
    cols = _columns(history, "f_hz_")
    for col, island in cols:
        ax.plot(
            _x(history),
            history[col].to_numpy(float),
            label=f"island {island}",
            **_style(len(history)),
        )
    return _finish(ax, "frequency f [Hz]", "Frequency", len(cols))


def _plot_units(
    history: pd.DataFrame,
    ax: Axes | None,
    prefix: str,
    scale: float,
    ylabel: str,
    title: str,
    labels: Mapping | None,
) -> Axes:
    ax = _axes(ax)
    cols = _columns(history, prefix)
    for col, index in cols:
        ax.plot(
            _x(history),
            history[col].to_numpy(float) * scale,
            label=_unit_label(index, labels),
            **_style(len(history)),
        )
    return _finish(ax, ylabel, title, len(cols))


def plot_active_power(
    history: pd.DataFrame,
    ax: Axes | None = None,
    power_unit: str = "kW",
    labels: Mapping[Any, str] | None = None,
) -> Axes:
    """Active power P of each droop unit against iteration (``p_mw_<droop index>``).

    One line per unit, generator sign (injection), in kW (``power_unit="kW"``, default) or
    MW (``power_unit="MW"``).

    Args:
        history: the convergence history (``net.res_droop_history``).
        ax: Axes to draw into; a new figure when None.
        power_unit: ``"kW"`` or ``"MW"``.
        labels: legend label per droop index (e.g. ``net.droop.name``); default
            ``"unit <index>"``.

    Returns:
        The Axes.
    """
    scale, p_unit, _ = _power(power_unit)
    return _plot_units(
        history,
        ax,
        "p_mw_",
        scale,
        f"active power P [{p_unit}]",
        "Active power of the droop units",
        labels,
    )


def plot_reactive_power(
    history: pd.DataFrame,
    ax: Axes | None = None,
    power_unit: str = "kW",
    labels: Mapping[Any, str] | None = None,
) -> Axes:
    """Reactive power Q of each droop unit against iteration (``q_mvar_<droop index>``).

    One line per unit, generator sign (injection), in kVAr (``power_unit="kW"``, default) or
    MVAr (``power_unit="MW"``).

    Args:
        history: the convergence history (``net.res_droop_history``).
        ax: Axes to draw into; a new figure when None.
        power_unit: ``"kW"`` (kVAr) or ``"MW"`` (MVAr).
        labels: legend label per droop index (e.g. ``net.droop.name``); default
            ``"unit <index>"``.

    Returns:
        The Axes.
    """
    scale, _, q_unit = _power(power_unit)
    return _plot_units(
        history,
        ax,
        "q_mvar_",
        scale,
        f"reactive power Q [{q_unit}]",
        "Reactive power of the droop units",
        labels,
    )


def plot_voltage(
    history: pd.DataFrame, ax: Axes | None = None, vm: pd.DataFrame | None = None
) -> Axes:
    """Bus voltage magnitude [pu] against iteration.

    What is drawn (the history holds no bus voltages yet):

    * ``vm`` given: one line per column of ``vm`` (index = iteration, columns = buses,
      values in pu; the column name is the legend label, ``"bus <name>"``);
    * else, if the history has ``vm_slack_pu`` (``algorithm="nested"``): the voltage of the
      temporary slack bus, i.e. the set-point V_sb moved by the bisection, one line;
    * else (``algorithm="newton"``): nothing but a note on the Axes that the history
      records no bus voltages (no lines).

    Args:
        history: the convergence history (``net.res_droop_history``).
        ax: Axes to draw into; a new figure when None.
        vm: optional bus voltages per iteration [pu].

    Returns:
        The Axes.
    """
    ax = _axes(ax)
    n_lines = 0
    title = "Bus voltage"
    if vm is not None:
        for col in vm.columns:
            ax.plot(
                np.asarray(vm.index, dtype=float),
                vm[col].to_numpy(float),
                label=f"bus {col}",
                **_style(len(vm)),
            )
            n_lines += 1
    elif "vm_slack_pu" in history.columns:
        ax.plot(
            _x(history),
            history["vm_slack_pu"].to_numpy(float),
            label="slack bus",
            color="C3",
            **_style(len(history)),
        )
        n_lines = 1
        title = "Voltage of the temporary slack bus"
    else:
        ax.text(
            0.5,
            0.5,
            "bus voltages are not recorded\nin this history",
            ha="center",
            va="center",
            transform=ax.transAxes,
            color="0.4",
        )
    return _finish(ax, "voltage magnitude |V| [pu]", title, n_lines)


def plot_history(
    net_or_history: Any,
    vm: pd.DataFrame | None = None,
    power_unit: str = "kW",
    title: str | None = None,
) -> Figure:
    """2x2 figure of the convergence history: f, P, Q and voltage against iteration.

    Args:
        net_or_history: a net solved with :func:`pp_islanded.runpp_droop` (the legend then
            uses ``net.droop.name``) or its history DataFrame.
        vm: optional bus voltages per iteration [pu], see :func:`plot_voltage`.
        power_unit: ``"kW"`` (kW / kVAr, default) or ``"MW"`` (MW / MVAr).
        title: figure title; by default the number of iterations.

    Returns:
        The Figure; its axes in the order frequency, active power, reactive power, voltage.
    """
    history = _history(net_or_history)
    labels = None
    if not isinstance(net_or_history, pd.DataFrame) and "droop" in net_or_history:
        names = net_or_history["droop"]["name"]
        labels = {k: v for k, v in names.items() if isinstance(v, str) and v}
    fig, axes = _pyplot().subplots(2, 2, figsize=(11.0, 7.5), sharex=True)
    plot_frequency(history, ax=axes[0, 0])
    plot_active_power(history, ax=axes[0, 1], power_unit=power_unit, labels=labels)
    plot_reactive_power(history, ax=axes[1, 0], power_unit=power_unit, labels=labels)
    plot_voltage(history, ax=axes[1, 1], vm=vm)
    for ax in axes[0]:
        ax.set_xlabel("")
    algorithm = "nested" if "loop" in history.columns else "Newton"
    fig.suptitle(
        title
        if title is not None
        else f"Convergence history ({algorithm}, {len(history)} iterations)"
    )
    fig.tight_layout()
    return fig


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


def plot_island(
    net: Any, ax: Sequence[Axes] | None = None, island: int | None = None, power_unit: str = "kW"
) -> Figure:
    """The solved island: voltage profile along the feeder and the units' P/Q sharing.

    Left: ``net.res_bus.vm_pu`` [pu] against the distance [km] along the lines from the
    island's reference bus ``net.res_island.ref_bus`` (:func:`feeder_distance`); each
    in-service branch is a segment between its two buses, the droop units' buses are marked
    and named, the reference bus is a star. Right: bar chart of each unit's
    ``net.res_droop.p_mw`` and ``q_mvar`` (generator sign) in kW / kVAr (or MW / MVAr).

    Args:
        net: a net solved with :func:`pp_islanded.runpp_droop`.
        ax: two Axes (profile, sharing) to draw into; a new 1x2 figure when None.
        island: island to draw (``net.res_island`` index); all islands when None.
        power_unit: ``"kW"`` (default) or ``"MW"``.

    Returns:
        The Figure.

    Raises:
        ValueError: the net holds no islanded result (``net.res_island`` empty).
    """
    scale, p_unit, q_unit = _power(power_unit)
    res_island = net.get("res_island") if hasattr(net, "get") else None
    if res_island is None or len(res_island) == 0:
        raise ValueError("no islanded result in the net: run pp_islanded.runpp_droop first")
    islands = list(res_island.index) if island is None else [island]
    if ax is None:
        fig, (ax_v, ax_s) = _pyplot().subplots(
            1, 2, figsize=(12.0, 4.5), gridspec_kw={"width_ratios": [3, 2]}
        )
    else:
        ax_v, ax_s = ax
        fig = ax_v.figure

    graph = _graph(net)
    vm = net.res_bus.vm_pu
    droop = net.droop
    res_droop = net.res_droop
    for n, isl in enumerate(islands):
        ref = int(res_island.at[isl, "ref_bus"])
        dist = _distance(graph, ref)
        dist = dist[dist.index.isin(vm.index[vm.notna()])]
        buses = dist.index
        color = f"C{n % 10}"
        tag = f" (island {isl})" if len(islands) > 1 else ""
        xs, ys = [], []
        for u, v in graph.edges(buses):
            if u in dist.index and v in dist.index:
                xs += [dist[u], dist[v], np.nan]
                ys += [vm[u], vm[v], np.nan]
        ax_v.plot(xs, ys, color=color, lw=1.2, alpha=0.6, label=f"lines{tag}")
        ax_v.plot(dist.values, vm[buses].values, "o", color=color, ms=4, label=f"buses{tag}")
        units = droop.index[droop.bus.isin(buses) & droop.in_service.astype(bool)]
        if len(units):
            ub = droop.loc[units, "bus"].values
            ax_v.plot(
                dist[ub].values,
                vm[ub].values,
                "s",
                mfc="none",
                mec="k",
                ms=8,
                label=f"droop units{tag}",
            )
            for d, b in zip(units, ub, strict=True):
                name = droop.at[d, "name"]
                ax_v.annotate(
                    str(name) if isinstance(name, str) and name else f"unit {d}",
                    (dist[b], vm[b]),
                    textcoords="offset points",
                    xytext=(4, 5),
                    fontsize="x-small",
                )
        ax_v.plot([0.0], [vm[ref]], "*", color="k", ms=11, label=f"reference bus{tag}")
    ax_v.set_xlabel("distance from the reference bus [km]")
    ax_v.set_ylabel("voltage magnitude |V| [pu]")
    ax_v.set_title("Voltage profile along the feeder")
    ax_v.grid(True, alpha=0.3)
    ax_v.legend(fontsize="small")

    shown = res_droop.index[res_droop.island.isin(islands)]
    names = [
        str(droop.at[d, "name"])
        if isinstance(droop.at[d, "name"], str) and droop.at[d, "name"]
        else f"unit {d}"
        for d in shown
    ]
    x = np.arange(len(shown))
    width = 0.38
    ax_s.bar(
        x - width / 2,
        res_droop.loc[shown, "p_mw"].to_numpy(float) * scale,
        width,
        label=f"P [{p_unit}]",
        color="C0",
    )
    ax_s.bar(
        x + width / 2,
        res_droop.loc[shown, "q_mvar"].to_numpy(float) * scale,
        width,
        label=f"Q [{q_unit}]",
        color="C1",
    )
    ax_s.set_xticks(x, names, rotation=0 if len(shown) <= 8 else 45)
    ax_s.set_xlabel("droop unit")
    ax_s.set_ylabel(f"P [{p_unit}], Q [{q_unit}]")
    f_text = ", ".join(f"{res_island.at[i, 'f_hz']:.5f} Hz" for i in islands)
    ax_s.set_title(f"Power sharing (f = {f_text})")
    ax_s.axhline(0.0, color="k", lw=0.6)
    ax_s.grid(True, axis="y", alpha=0.3)
    ax_s.legend(fontsize="small")
    if ax is None:
        fig.tight_layout()
    return fig
