"""``runpp_droop``: the islanded power flow entry point.

Validates the options, then the net's :class:`~pp_islanded.engine.Engine` runs the one
pipeline (build or reuse the model -> solve -> write); warnings on the solved state last.
"""

from __future__ import annotations

import warnings

import numpy as np
from pandapower.auxiliary import pandapowerNet

from pp_islanded.engine import Engine, build_model, default_options, merged_options
from pp_islanded.exceptions import DroopInputError
from pp_islanded.exclusive import exclusive
from pp_islanded.results.plausibility import warn_implausible
from pp_islanded.results.solved import clear_results
from pp_islanded.validate import validate_options

__all__ = ["build_model", "default_options", "runpp_droop"]


def runpp_droop(
    net: pandapowerNet,
    algorithm: str = "newton",
    tolerance_mva: float = 1e-8,
    max_iteration: int = 30,
    init: str = "auto",
    **kwargs,
) -> None:
    """Islanded power flow: droop units set each island's frequency and voltages.

    Solves, for every island that holds at least one in-service ``net.droop`` unit, the
    bus voltages and the island frequency f such that every bus balances and every droop
    unit d follows its laws (injections in generator sign)::

        f   = f_ref_hz[d]  - mp_hz_per_mw[d]   * (P_d - p_ref_mw[d])
        |V| = vm_ref_pu[d] - nq_pu_per_mvar[d] * (Q_d - q_ref_mvar[d])

    (``mp_hz_per_mw = 0``: the unit holds f = f_ref_hz, ``nq_pu_per_mvar = 0``: it holds
    |V| = vm_ref_pu at its bus) or holds the limit its law asks to exceed (``p_min_mw``,
    ``p_max_mw``, ``q_min_mvar``, ``q_max_mvar``, ``sn_mva``;
    :meth:`pp_islanded.model.IslandModel.limit_droop`), with line and transformer
    reactances and susceptances evaluated at f
    (:mod:`pp_islanded.model`). An island with an in-service ``ext_grid`` (or a ``gen`` with
    ``slack=True``) is grid-connected: f = net.f_hz, the ext_grid is its slack (|V| = vm_pu,
    angle va_degree, P and Q free) and the units follow their laws at that f. pandapower
    ``gen`` elements (not slack) hold |V| = vm_pu at their bus with P = p_mw * scaling, in
    every island. Islands without a droop unit and without a slack are de-energised (NaN
    results and a warning), like pandapower's unsupplied buses; a net without droop units
    but with an ext_grid gives pandapower's ``runpp`` result.

    Args:
        net: pandapower net with a ``droop`` table (see :func:`pp_islanded.create_droop`).
        algorithm: ``"newton"`` (coupled Newton, f in the unknowns; default) or
            ``"nested"`` (the study's loops around ``pandapower.runpp``).
        tolerance_mva: largest bus P or Q mismatch [MVA] accepted (``newton``; the inner
            power flows of ``nested``).
        max_iteration: Newton iterations (``newton``) or inner iterations per loop
            (``nested``).
        init: ``"auto"`` (flat voltages, f from the lossless droop balance), ``"flat"``
            (1 pu, 0 deg, f = net.f_hz) or ``"results"`` (start from the previous result).
        **kwargs: ``trafo_model`` ("t" or "pi", as in pandapower), ``trafo_loading``,
            ``voltage_depend_loads``, ``numba``, ``load_z_model`` (``"admittance"``,
            default: the constant-impedance share of loads (``const_z_*_percent``) draws
            its nominal power times |V|^2 at any f, pandapower's law; ``"series_rl"``: it
            is a series R-L, R + jX = 1/conj(S_z) at f_nom, whose X scales with f, so it
            draws |V|^2 / conj(R + jX f/f_nom)), ``enforce_q_lims`` (keep the gens' Q within
            min_q_mvar / max_q_mvar; default False like ``pandapower.runpp``); for
            ``nested``: ``k`` (damping >= 1 or ``"auto"``, default), ``slack_bus``,
            ``tol_p_mw``, ``tol_q_mvar``, ``tol_vm_pu``, ``max_outer_iteration``; secondary
            control: ``secondary`` (None:
            primary droop only, default; ``"frequency"``: restore each island's frequency,
            see below) and ``secondary_f_hz`` (None: ``net.f_hz`` in every island; a number
            [Hz] for all islands; a sequence with one target per island or a mapping
            ``{island: Hz}``, islands not named: ``net.f_hz``; NaN leaves an island on
            primary droop only); ``check_plausibility`` (default True: one ``UserWarning``
            after a converged solve whose island frequency lies more than 5 % from
            net.f_hz or whose bus voltages leave [0.85, 1.15] pu, naming the likely cause;
            False: no check). Other pandapower ``runpp`` keywords are accepted and
            ignored where they do not apply, so ``run=runpp_droop`` works in
            ``pandapower.timeseries.run_timeseries``.

    Secondary frequency control (``secondary="frequency"``), the steady state of an integral
    controller per island k: f_k = f_t,k and every unit follows its shifted law

        P_d = clip(p_ref_d + alpha_d * s_k + (f_ref_d - f_k) / mp_d, p_min_d, p_max_d)

    with s_k [MW] the island's signal and alpha_d = w_d / sum_island(w) the normalised
    participation (``net.droop.participation``, NaN: w_d = 1/mp_hz_per_mw, 0: no part).
    ``res_droop.p_shift_mw`` is each unit's shift
    P_d - clip(p_ref_d + (f_ref_d - f_k)/mp_d, p_min_d, p_max_d) (alpha_d s_k on its law,
    what its limit leaves at a limit); ``res_island`` has ``f_target_hz``, ``p_shift_mw``
    and ``restored``. Where every participant sits at a P limit, f floats on the others'
    primary droop, ``restored`` is False and a ``UserWarning`` says so. An island with an
    isochronous unit is already held at its f_ref_hz (shifts 0; another target is refused).

    The angle reference of each island (0 degrees) is the bus of its first in-service droop
    unit in ``net.droop`` order (``net.res_island.ref_bus``).

    A unit with a virtual impedance (``r_virtual_ohm``, ``x_virtual_ohm``;
    :mod:`pp_islanded.virtual_impedance`) follows these laws with the power leaving its
    internal voltage E and |E| in place of its bus voltage.

    Results: ``net.res_island`` (``f_hz`` per island, ...), ``net.res_droop`` (P, Q, vm, va
    of each unit at its bus; ``*_internal_*`` behind a virtual impedance), the usual
    ``net.res_bus``, ``res_line``, ``res_trafo``, ``res_load``, ... at the solved frequency,
    ``net.res_droop_history`` (iterations) and ``net.converged``.

    Raises:
        DroopInputError: invalid droop table, net or option (names table, row, column).
        IslandedNotConverged: no convergence (a ``LoadflowNotConverged``); the results
            are then empty and ``net.converged`` is False.
        IslandInfeasible: (an ``IslandedNotConverged``) an island's demand lies outside its
            droop units' active power limits (``net.droop`` p_min_mw / p_max_mw /
            sn_mva); names the island and the shortfall in MW.
        NetInUseError: another thread is solving ``net`` right now (a net belongs to one
            thread at a time: solve deep copies in parallel, or use :func:`run_batch`).
    """
    options = merged_options(
        kwargs,
        algorithm=algorithm,
        tolerance_mva=tolerance_mva,
        max_iteration=max_iteration,
        init=init,
    )
    with exclusive(net):
        try:  # every call, cold or recycled, checks the same options
            validate_options(options)
        except DroopInputError:
            clear_results(net)  # no result of an earlier call survives a refused one
            raise
        Engine.of(net).run(net, options, kwargs)
        warn_implausible(net, options)
        if options["secondary"] is not None:
            _warn_not_restored(net)


def _warn_not_restored(net: pandapowerNet) -> None:
    """Warn for each island whose frequency secondary control could not restore."""
    isl = net.res_island
    bad = isl.index[np.isfinite(isl.f_target_hz.values) & ~isl.restored.values]
    for k in bad:
        warnings.warn(
            f"secondary frequency control: island {k} not restored to "
            f"{isl.f_target_hz.at[k]:g} Hz (f = {isl.f_hz.at[k]:.6g} Hz): the units "
            f"that restore it (its participating units, or its isochronous unit) "
            f"sit at their active power limits (shift {isl.p_shift_mw.at[k]:.6g} "
            f"MW); the others' primary droop sets f",
            UserWarning,
            stacklevel=3,
        )
