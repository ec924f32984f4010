"""Figures of an islanded solve: convergence history and the solved island.

Everything here draws from what :func:`pp_islanded.runpp_droop` leaves in the net:

* the convergence history ``net.res_droop_history`` (:func:`pp_islanded.convergence_history`;
  each function takes the frame or the solved net; one row per iteration, columns
  ``f_hz_<island>``, ``p_mw_<droop index>``, ``q_mvar_<droop index>``,
  ``max_mismatch_mva`` and, for ``algorithm="nested"``, ``loop``, ``vm_slack_pu``,
  ``p_slack_mw``, ``q_slack_mvar``):
  :func:`plot_frequency`, :func:`plot_active_power`, :func:`plot_reactive_power`,
  :func:`plot_voltage` and the 2x2 overview :func:`plot_history`;
* the solution ``net.res_bus``, ``net.res_droop``, ``net.res_island``: :func:`plot_island`
  (voltage profile along the feeder and the units' P/Q sharing; with more than
  :data:`VERTICAL_BAR_UNITS` units the sharing chart has one row per unit, at most
  :data:`BAR_UNITS` rows);
* :func:`iteration_count`: the one iteration count (Newton steps or inner power flows) that
  the figures and the command line print. With more than :data:`LEGEND_UNITS` units the
  legends name the largest and draw the rest grey as "others".

matplotlib is imported only when a function is called, so :mod:`pp_islanded` works without
it (``pip install pp_islanded[plot]``). The functions use :mod:`matplotlib.pyplot` to create
figures when no Axes is given, and never call ``show``; they work with any backend,
including the headless ``Agg``.

Units: frequency in Hz, voltage in pu, powers in kW / kVAr by default (``power_unit="MW"``
for MW / MVAr), distance along the feeder in km.
"""

from pp_islanded.plotting._common import (
    BAR_UNITS,
    LEGEND_UNITS,
    VERTICAL_BAR_UNITS,
    iteration_count,
)
from pp_islanded.plotting._history import (
    plot_active_power,
    plot_frequency,
    plot_history,
    plot_reactive_power,
    plot_voltage,
)
from pp_islanded.plotting._island import feeder_distance, plot_island

__all__ = [
    "BAR_UNITS",
    "LEGEND_UNITS",
    "VERTICAL_BAR_UNITS",
    "feeder_distance",
    "iteration_count",
    "plot_active_power",
    "plot_frequency",
    "plot_history",
    "plot_island",
    "plot_reactive_power",
    "plot_voltage",
]
