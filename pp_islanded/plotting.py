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
LEGEND_UNITS = 8  # units named in a legend; the rest are drawn grey as "others"
_ANNOTATE_UNITS = 12  # name the units on the voltage profile up to this many (else the top)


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


def iteration_count(net_or_history: Any) -> int:
    """Iterations of a solve from its history: Newton steps or inner power flows.

    The one count that :mod:`pp_islanded.cli`, :func:`plot_history` and
    ``net._ppc["iterations"]`` agree on: a Newton history has one row for the start and one
    per step (so ``len - 1``), a nested history (column ``loop``) one row per inner power
    flow (``len``).

    Args:
        net_or_history: a solved net or its ``res_droop_history``.

    Returns:
        The number of iterations.
    """
    history = _history(net_or_history)
    if len(history) == 0:
        return 0
    return len(history) if "loop" in history.columns else len(history) - 1


def _top(values: np.ndarray, n: int) -> np.ndarray:
    """Boolean mask of the ``n`` entries of largest magnitude (NaN counts as 0)."""
    mask = np.zeros(len(values), dtype=bool)
    if len(values) <= n:
        mask[:] = True
        return mask
    order = np.argsort(-np.nan_to_num(np.abs(values), nan=0.0), kind="stable")
    mask[order[:n]] = True
    return mask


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
    legend_units: int = LEGEND_UNITS,
    center: float = 0.0,
) -> Axes:
    ax = _axes(ax)
    cols = _columns(history, prefix)
    x = _x(history)
    last = np.array([history[c].to_numpy(float)[-1] if len(history) else 0.0 for c, _ in cols])
    named = _top(last - center, legend_units)
    others = int((~named).sum())
    for (col, index), show in zip(cols, named, strict=True):
        if show:
            y = history[col].to_numpy(float) * scale
            ax.plot(x, y, label=_unit_label(index, labels), **_style(len(history)))
    grey = [col for (col, _), show in zip(cols, named, strict=True) if not show]
    for n, col in enumerate(grey):  # after the named ones: "others" last in the legend
        label = f"{others} others" if n == 0 else "_nolegend_"
        y = history[col].to_numpy(float) * scale
        ax.plot(x, y, color="0.65", lw=0.7, alpha=0.7, label=label, zorder=1)
    ax = _finish(ax, ylabel, title, int(named.sum()) + (1 if others else 0))
    if others:
        ax.set_title(f"{title} (top {legend_units} named)")
    return ax


def plot_active_power(
    history: pd.DataFrame,
    ax: Axes | None = None,
    power_unit: str = "kW",
    labels: Mapping[Any, str] | None = None,
    legend_units: int = LEGEND_UNITS,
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
        legend_units: with more units than this, only the ``legend_units`` largest by
            final |P| are coloured and named; the rest are grey lines, one legend entry
            ``"<n> others"``.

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
        legend_units,
    )


def plot_reactive_power(
    history: pd.DataFrame,
    ax: Axes | None = None,
    power_unit: str = "kW",
    labels: Mapping[Any, str] | None = None,
    legend_units: int = LEGEND_UNITS,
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
        legend_units: with more units than this, only the ``legend_units`` largest by
            final |Q| are coloured and named (the rest grey, ``"<n> others"``).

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
        legend_units,
    )


def _law_voltages(history: pd.DataFrame, net: Any) -> pd.DataFrame:
    """|V| [pu] at each unit's bus per iteration from its Q-V law and the history's Q.

    Newton evaluates every unit on its law at the iterate, Q = q_ref + (vm_ref - |V|)/nq,
    so |V| = vm_ref - nq (Q - q_ref) (|E| behind a virtual impedance); a unit with nq = 0
    holds vm_ref. Units that end at a Q limit are left out (their Q is the limit).
    """
    droop = net["droop"] if "droop" in net else None
    res = net.get("res_droop") if hasattr(net, "get") else None
    out = {}
    if droop is None or res is None or "loop" in history.columns:
        return pd.DataFrame(index=history.index)
    for col, d in _columns(history, "q_mvar_"):
        if d not in droop.index or d not in res.index:
            continue
        at_limit = any(bool(res.at[d, c]) for c in ("at_q_min", "at_q_max") if c in res)
        if at_limit:
            continue
        row = droop.loc[d]
        nq = float(row["nq_pu_per_mvar"])
        q_ref = float(row.get("q_ref_mvar", 0.0))
        vm_ref = float(row.get("vm_ref_pu", 1.0))
        q = history[col].to_numpy(float)
        out[d] = vm_ref - nq * (q - q_ref) if nq > 0 else np.full(len(q), vm_ref)
    return pd.DataFrame(out, index=history.index)


def plot_voltage(
    history: pd.DataFrame,
    ax: Axes | None = None,
    vm: pd.DataFrame | None = None,
    net: Any = None,
    labels: Mapping[Any, str] | None = None,
    legend_units: int = LEGEND_UNITS,
) -> Axes:
    """Bus voltage magnitude [pu] against iteration.

    What is drawn (the history holds no bus voltages):

    * ``vm`` given: one line per column of ``vm`` (index = iteration, columns = buses,
      values in pu; the column name is the legend label, ``"bus <name>"``);
    * else, if the history has ``vm_slack_pu`` (``algorithm="nested"``): the voltage of the
      temporary slack bus, i.e. the set-point V_sb moved by the bisection, one line;
    * else, with ``net`` (``algorithm="newton"``): the voltage at each droop unit's bus
      implied by its Q-V law, |V| = vm_ref_pu - nq_pu_per_mvar (Q - q_ref_mvar) (Newton
      evaluates every unit on its law at each iterate; |E| behind a virtual impedance;
      vm_ref_pu for nq = 0); units that end at a Q limit are left out;
    * else: nothing but a note on the Axes that the history records no bus voltages.

    Args:
        history: the convergence history (``net.res_droop_history``).
        ax: Axes to draw into; a new figure when None.
        vm: optional bus voltages per iteration [pu].
        net: the solved net, for the droop units' law voltages (Newton).
        labels: legend label per droop index (e.g. ``net.droop.name``).
        legend_units: units named at most (by final |V - 1|), the rest grey "others".

    Returns:
        The Axes.
    """
    ax = _axes(ax)
    n_lines = 0
    title = "Bus voltage"
    law = _law_voltages(history, net) if net is not None and vm is None else None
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
    elif law is not None and len(law.columns):
        frame = law.rename(columns=lambda d: f"q_mvar_{d}")
        ax = _plot_units(
            frame,
            ax,
            "q_mvar_",
            1.0,
            "voltage magnitude |V| [pu]",
            "Voltage at the droop units (Q-V laws)",
            labels,
            legend_units,
            center=1.0,
        )
        return ax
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
        vm: optional bus voltages per iteration [pu], see :func:`plot_voltage`; by default
            the nested slack voltage, or (Newton, a net given) the droop units' voltages
            from their Q-V laws.
        power_unit: ``"kW"`` (kW / kVAr, default) or ``"MW"`` (MW / MVAr).
        title: figure title; by default the algorithm and :func:`iteration_count`.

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
    net = None if isinstance(net_or_history, pd.DataFrame) else net_or_history
    plot_voltage(history, ax=axes[1, 1], vm=vm, net=net, labels=labels)
    for ax in axes[0]:
        ax.set_xlabel("")
    algorithm = "nested" if "loop" in history.columns else "Newton"
    fig.suptitle(
        title
        if title is not None
        else f"Convergence history ({algorithm}, {iteration_count(history)} iterations)"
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


def _profile(ax_v, graph, net, droop, res_droop, isl, n, tag):
    """One island's voltage profile along the feeder (lines, buses, units, reference)."""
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
        p = res_droop.p_mw.reindex(units).to_numpy(float)
        shown = _top(p, _ANNOTATE_UNITS)
        for b, name, show in zip(ub, _unit_names(droop, units), shown, strict=True):
            if show:
                ax_v.annotate(
                    name,
                    (dist[b], vm[b]),
                    textcoords="offset points",
                    xytext=(4, 5),
                    fontsize="x-small",
                )
    ax_v.plot([0.0], [vm[ref]], "*", color="k", ms=11, label=f"reference bus{tag}")


def _sharing(ax_s, droop, res_droop, islands, scale, p_unit, q_unit, f_text):
    """Bar chart of the units' P and Q (generator sign)."""
    shown = res_droop.index[res_droop.island.isin(islands)]
    x = np.arange(len(shown))
    width = 0.38
    p = res_droop.loc[shown, "p_mw"].to_numpy(float) * scale
    q = res_droop.loc[shown, "q_mvar"].to_numpy(float) * scale
    ax_s.bar(x - width / 2, p, width, label=f"P [{p_unit}]", color="C0")
    ax_s.bar(x + width / 2, q, width, label=f"Q [{q_unit}]", color="C1")
    names = _unit_names(droop, shown)
    if len(shown) <= 30:
        ax_s.set_xticks(x, names, rotation=0 if len(shown) <= 8 else 45)
        ax_s.set_xlabel("droop unit")
    else:  # too many to name: ticks at a few positions, labelled by droop index
        step = int(np.ceil(len(shown) / 10))
        ax_s.set_xticks(x[::step], [str(d) for d in shown[::step]])
        ax_s.set_xlabel(f"droop unit (net.droop index; {len(shown)} units)")
    ax_s.set_ylabel(f"P [{p_unit}], Q [{q_unit}]")
    ax_s.set_title(
        f"Power sharing (f = {f_text})" if len(shown) else f"No droop units (f = {f_text})"
    )
    ax_s.axhline(0.0, color="k", lw=0.6)
    ax_s.grid(True, axis="y", alpha=0.3)
    ax_s.legend(fontsize="small")


def plot_island(
    net: Any, ax: Sequence[Axes] | None = None, island: int | None = None, power_unit: str = "kW"
) -> Figure:
    """The solved island: voltage profile along the feeder and the units' P/Q sharing.

    Left: ``net.res_bus.vm_pu`` [pu] against the distance [km] along the lines from the
    island's reference bus ``net.res_island.ref_bus`` (:func:`feeder_distance`); each
    in-service branch is a segment between its two buses, the droop units' buses are marked
    and (up to 12, else the 12 largest by |P|) named, the reference bus is a star. Right:
    bar chart of each unit's ``net.res_droop.p_mw`` and ``q_mvar`` (generator sign) in
    kW / kVAr (or MW / MVAr); with more than 30 units the ticks show droop indices. A net
    without ``net.droop`` (grid-connected, solved by :func:`pp_islanded.runpp_droop`) draws
    the profile and an empty sharing chart.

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
    if ax is None:
        fig, (ax_v, ax_s) = _pyplot().subplots(
            1, 2, figsize=(12.0, 4.5), gridspec_kw={"width_ratios": [3, 2]}
        )
    else:
        ax_v, ax_s = ax
        fig = ax_v.figure

    graph = _graph(net)
    droop, res_droop = _empty_droop(net)
    for n, isl in enumerate(islands):
        tag = f" (island {isl})" if len(islands) > 1 else ""
        _profile(ax_v, graph, net, droop, res_droop, isl, n, tag)
    ax_v.set_xlabel("distance from the reference bus [km]")
    ax_v.set_ylabel("voltage magnitude |V| [pu]")
    ax_v.set_title("Voltage profile along the feeder")
    ax_v.grid(True, alpha=0.3)
    ax_v.legend(fontsize="small")
    f_text = ", ".join(f"{res_island.at[i, 'f_hz']:.5f} Hz" for i in islands)
    _sharing(ax_s, droop, res_droop, islands, scale, p_unit, q_unit, f_text)
    if ax is None:
        fig.tight_layout()
    return fig
