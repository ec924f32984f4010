"""Helpers shared by the history and island figures (matplotlib imported lazily)."""

from __future__ import annotations

import re
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

if TYPE_CHECKING:  # pragma: no cover - typing only
    from matplotlib.axes import Axes

_POWER_SCALE = {"kW": (1e3, "kW", "kVAr"), "MW": (1.0, "MW", "MVAr")}
_MARKER_LIMIT = 60  # draw markers on history lines up to this many iterations
LEGEND_UNITS = 8  # units named in a legend; the rest are drawn grey as "others"
_ANNOTATE_UNITS = 12  # name the units on the voltage profile up to this many (else the top)
VERTICAL_BAR_UNITS = 8  # the sharing chart: vertical bars up to this many units, else rows
BAR_UNITS = 24  # rows of the sharing chart at most: the largest units and one "others" row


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


def _droop_labels(net_or_history: Any) -> dict | None:
    """``{droop index: name}`` of a net's named droop units; None for a history frame."""
    if isinstance(net_or_history, pd.DataFrame) or "droop" not in net_or_history:
        return None
    names = net_or_history["droop"]["name"]
    return {k: v for k, v in names.items() if isinstance(v, str) and v}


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
    """Iteration numbers: Newton 0 (the start) .. n, nested 1 .. n (one per power flow)."""
    x = np.asarray(history.index, dtype=float)
    return x + 1.0 if "loop" in history.columns and len(x) and x[0] == 0 else x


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
