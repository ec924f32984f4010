"""The study's nested-loop method around ``pandapower.runpp`` (``algorithm="nested"``).

A temporary slack (an ``ext_grid``) sits at one bus of each island of a private working copy
of the net, the droop units become ``sgen`` elements, and ordinary pandapower power flows
are repeated while outer loops move the droop set-points until the slack carries no power
(reference page, section 2; Algorithm 2 with damping k, k = 1 is Algorithm 1):

* P loop: the slack's P is shared among the units by their droop laws (a new f);
* Q loop: damped updates Q <- Q + (Q_dg(V) - Q) / k until the voltages settle (k given as
  a number, the study's); with ``k="auto"`` (default) the laws enter every inner flow
  linearised at the last |V| (a shunt per unit), so the flows solve them themselves;
* bisection of the slack voltage V_sb until the slack's Q vanishes.

Modules: :mod:`~pp_islanded.nested.scaling` (X and B at f), :mod:`~.zipload` (ZIP and
dependent loads on the copy), :mod:`~.working` (the copy and its inner power flow),
:mod:`~.slack` (slack placement, search interval), :mod:`~.state` (the explicit state and
the typed result), :mod:`~.loops` (the three loops), :mod:`~.solve` (:func:`solve_nested`)
and :mod:`~.bracket` (the slack-voltage search); secondary control shifts the set-points
through :meth:`~pp_islanded.model.IslandModel.with_secondary_signal`. Input checks live in
:mod:`pp_islanded.validate.nested`. The theory is in the documentation pages.
"""

from __future__ import annotations

from pp_islanded.nested.scaling import FrequencyScaler, scale_net_to_frequency
from pp_islanded.nested.solve import solve_nested
from pp_islanded.nested.state import NestedSolution

__all__ = ["FrequencyScaler", "NestedSolution", "scale_net_to_frequency", "solve_nested"]
