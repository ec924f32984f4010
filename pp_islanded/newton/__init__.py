"""Coupled Newton-Raphson solver with the island frequencies in the unknowns.

Unknowns: the angle of every bus but one reference per island, every |V| and one f_k per
island; a held quantity's slot takes another unknown (:mod:`pp_islanded.newton.unknowns`).
Equations per bus (complex, pu): F_i = V_i conj(sum_j Y_ij(f) V_j) - S_load,i(|V_i|, f) -
sum_{d at i} (P_d + j Q_d) - S_gen,i = 0 with the droop laws of
:class:`pp_islanded.model.Units`. Jacobian: pandapower's dS/dVa, dS/dVm, the loads' and
droop units' derivatives and one column per island, dF/df_k = diag(V) conj(dY/df V) plus
the units' 1/mp. Droop limits and PV gens' Q limits: an active-set loop around the Newton
solves (:mod:`pp_islanded.newton.active_set`). Buses include the internal buses of units
with a virtual impedance, ordinary buses of the model.
"""

from pp_islanded.newton.solve import solve_newton
from pp_islanded.newton.start import dc_angles, initial_state

__all__ = ["dc_angles", "initial_state", "solve_newton"]
