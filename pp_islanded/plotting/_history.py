"""Convergence history figures: f, P, Q and voltage against iteration."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

if TYPE_CHECKING:  # pragma: no cover - typing only
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

from pp_islanded.plotting._common import (
    LEGEND_UNITS,
    _axes,
    _columns,
    _droop_labels,
    _finish,
    _history,
    _power,
    _pyplot,
    _style,
    _top,
    _unit_label,
    _x,
    iteration_count,
)


def plot_frequency(history: pd.DataFrame | Any, ax: Axes | None = None) -> Axes:
    """Island frequency [Hz] against iteration, one line per island (``f_hz_<island>``).

    Args:
        history: the convergence history (``net.res_droop_history``) or a net solved with
            :func:`pp_islanded.runpp_droop` (its ``res_droop_history`` is drawn).
        ax: Axes to draw into; a new figure when None.

    Returns:
        The Axes.

    Raises:
        TypeError: ``history`` is neither a history DataFrame nor a solved net.
    """
    history = _history(history)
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
    history: pd.DataFrame | Any,
    ax: Axes | None = None,
    power_unit: str = "kW",
    labels: Mapping[Any, str] | None = None,
    legend_units: int = LEGEND_UNITS,
) -> Axes:
    """Active power P of each droop unit against iteration (``p_mw_<droop index>``).

    One line per unit, generator sign (injection), in kW (``power_unit="kW"``, default) or
    MW (``power_unit="MW"``).

    Args:
        history: the convergence history (``net.res_droop_history``) or a net solved with
            :func:`pp_islanded.runpp_droop` (its history is drawn, the legend names its
            units by ``net.droop.name``).
        ax: Axes to draw into; a new figure when None.
        power_unit: ``"kW"`` or ``"MW"``.
        labels: legend label per droop index (e.g. ``net.droop.name``); default the
            net's unit names, else ``"unit <index>"``.
        legend_units: with more units than this, only the ``legend_units`` largest by
            final |P| are coloured and named; the rest are grey lines, one legend entry
            ``"<n> others"``.

    Returns:
        The Axes.

    Raises:
        TypeError: ``history`` is neither a history DataFrame nor a solved net.
    """
    scale, p_unit, _ = _power(power_unit)
    frame = _history(history)
    if labels is None:
        labels = _droop_labels(history)
    return _plot_units(
        frame,
        ax,
        "p_mw_",
        scale,
        f"active power P [{p_unit}]",
        "Active power of the droop units",
        labels,
        legend_units,
    )


def plot_reactive_power(
    history: pd.DataFrame | Any,
    ax: Axes | None = None,
    power_unit: str = "kW",
    labels: Mapping[Any, str] | None = None,
    legend_units: int = LEGEND_UNITS,
) -> Axes:
    """Reactive power Q of each droop unit against iteration (``q_mvar_<droop index>``).

    One line per unit, generator sign (injection), in kVAr (``power_unit="kW"``, default) or
    MVAr (``power_unit="MW"``).

    Args:
        history: the convergence history (``net.res_droop_history``) or a net solved with
            :func:`pp_islanded.runpp_droop` (its history is drawn, the legend names its
            units by ``net.droop.name``).
        ax: Axes to draw into; a new figure when None.
        power_unit: ``"kW"`` (kVAr) or ``"MW"`` (MVAr).
        labels: legend label per droop index (e.g. ``net.droop.name``); default the
            net's unit names, else ``"unit <index>"``.
        legend_units: with more units than this, only the ``legend_units`` largest by
            final |Q| are coloured and named (the rest grey, ``"<n> others"``).

    Returns:
        The Axes.

    Raises:
        TypeError: ``history`` is neither a history DataFrame nor a solved net.
    """
    scale, _, q_unit = _power(power_unit)
    frame = _history(history)
    if labels is None:
        labels = _droop_labels(history)
    return _plot_units(
        frame,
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
    history: pd.DataFrame | Any,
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
    * else, with a net (``net``, or ``history`` itself a net; ``algorithm="newton"``): the
      voltage at each droop unit's bus implied by its Q-V law,
      |V| = vm_ref_pu - nq_pu_per_mvar (Q - q_ref_mvar) (Newton evaluates every unit on its
      law at each iterate; |E| behind a virtual impedance; vm_ref_pu for nq = 0); units that
      end at a Q limit are left out;
    * else: nothing but a note on the Axes that the history records no bus voltages.

    Args:
        history: the convergence history (``net.res_droop_history``) or a net solved with
            :func:`pp_islanded.runpp_droop` (then also the ``net`` of the law voltages).
        ax: Axes to draw into; a new figure when None.
        vm: optional bus voltages per iteration [pu].
        net: the solved net, for the droop units' law voltages (Newton); default
            ``history`` when that is a net.
        labels: legend label per droop index (e.g. ``net.droop.name``); default the
            net's unit names.
        legend_units: units named at most (by final |V - 1|), the rest grey "others".

    Returns:
        The Axes.

    Raises:
        TypeError: ``history`` is neither a history DataFrame nor a solved net.
    """
    frame = _history(history)
    if net is None and not isinstance(history, pd.DataFrame):
        net = history
    if labels is None and net is not None:
        labels = _droop_labels(net)
    history = frame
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
    labels = _droop_labels(net_or_history)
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
