"""``runpp_droop``: the islanded power flow entry point.

One way through: validate -> island model -> solve -> write.
"""

from __future__ import annotations

import logging
import warnings

import numpy as np
import pandas as pd
from pandapower.auxiliary import _init_runpp_options, pandapowerNet

from pp_islanded import recycle as recycle_mod
from pp_islanded.batch.fingerprint import Snapshot, fingerprint
from pp_islanded.conversion import pd2ppc_islanded
from pp_islanded.exceptions import DroopInputError, not_converged
from pp_islanded.exclusive import exclusive
from pp_islanded.model import IslandModel, build_from_ppc
from pp_islanded.newton import solve_newton
from pp_islanded.output_writer import nan_unsolved_steps
from pp_islanded.plausibility import warn_implausible
from pp_islanded.result_writer import setup_writer, write_fast
from pp_islanded.results import (
    clear_results,
    previous_state,
    solved_ppc,
    start_from_previous,
    write_results,
)
from pp_islanded.validate import secondary_targets, validate_net, validate_options
from pp_islanded.virtual_impedance import virtual_impedances

logger = logging.getLogger(__name__)

#: Default options of :func:`runpp_droop` (one dict, like pandapower's ``_options``).
default_options: dict = {
    "algorithm": "newton",
    "tolerance_mva": 1e-8,
    "max_iteration": 30,
    "init": "auto",
    "trafo_model": "t",
    "trafo_loading": "current",
    "voltage_depend_loads": True,
    "load_z_model": "admittance",
    "consider_line_temperature": False,
    "numba": True,
    # gens (PV buses): keep their Q within min_q_mvar / max_q_mvar, as pandapower's option
    "enforce_q_lims": False,
    # nested algorithm
    "k": "auto",
    "slack_bus": None,
    "tol_p_mw": 1e-7,
    "tol_q_mvar": 1e-7,
    "tol_vm_pu": 1e-8,
    "max_outer_iteration": 200,
    "vm_min_pu": None,
    "vm_max_pu": None,
    # secondary frequency control
    "secondary": None,
    "secondary_f_hz": None,
    # one UserWarning after a converged solve at an implausible f or voltage (plausibility.py)
    "check_plausibility": True,
}

#: pandapower runpp keywords this function sets itself (ignored when passed through
#: ``**kwargs``, e.g. by pandapower's time series or control loop).
_FIXED_PP_KEYWORDS = {
    "algorithm",
    "calculate_voltage_angles",
    "init",
    "max_iteration",
    "tolerance_mva",
    "trafo_model",
    "trafo_loading",
    "enforce_p_lims",
    "check_connectivity",
    "voltage_depend_loads",
    "consider_line_temperature",
    "distributed_slack",
    "tdpf",
    "tdpf_delay_s",
    "passed_parameters",
    "init_vm_pu",
    "init_va_degree",
    "run_control",
    "only_v_results",
    "lightsim2grid",
}


def build_model(net: pandapowerNet, **options) -> IslandModel:
    """Validate and convert ``net`` and build its immutable island model.

    The first half of :func:`runpp_droop` (which is ``build_model`` -> solve -> write): the
    model can be solved repeatedly (``solve_newton(model)``) and never changes; a model
    with other set-points is :meth:`IslandModel.with_set_points`.

    Args:
        net: pandapower net with a ``droop`` table (sets ``net._options`` like
            ``pp.runpp``; results are not touched).
        **options: the keywords of :func:`runpp_droop` (:data:`default_options`, e.g.
            ``trafo_model``, ``load_z_model``, ``secondary``, ``secondary_f_hz``) and further
            pandapower ``runpp`` options (e.g. ``trafo3w_losses``).

    Returns:
        The :class:`~pp_islanded.model.IslandModel` of the net's energised islands.

    Raises:
        DroopInputError: invalid droop table, net or option (names table, row, column).
        NetInUseError: another thread is solving ``net`` right now.
    """
    merged = dict(default_options)
    merged.update({k: v for k, v in options.items() if k in default_options})
    validate_options(merged)
    with exclusive(net, "build_model"):
        droop = validate_net(net)
        return build_island_model(net, droop, merged, **options)


def build_island_model(
    net: pandapowerNet, droop: pd.DataFrame, options: dict, **kwargs
) -> IslandModel:
    """Convert the validated ``net`` with pandapower's builders and build the model.

    Args:
        net: the validated net (sets ``net._options``, ``net._ppc``... like ``pp.runpp``).
        droop: the in-service droop rows returned by :func:`validate_net`.
        options: the merged :data:`default_options`.
        **kwargs: further pandapower ``runpp`` options (e.g. ``trafo3w_losses``).
    """
    pp_kwargs = {
        k: v for k, v in kwargs.items() if k not in default_options and k not in _FIXED_PP_KEYWORDS
    }
    _init_runpp_options(
        net,
        algorithm="nr",
        calculate_voltage_angles=True,
        init="flat",
        max_iteration=options["max_iteration"],
        tolerance_mva=options["tolerance_mva"],
        trafo_model="pi",
        trafo_loading=options["trafo_loading"],
        enforce_p_lims=False,
        enforce_q_lims=bool(options["enforce_q_lims"]),
        check_connectivity=False,
        voltage_depend_loads=options["voltage_depend_loads"],
        consider_line_temperature=options["consider_line_temperature"],
        numba=options["numba"],
        **pp_kwargs,
    )
    # pandapower fills missing shunt vn_kv in the user's table: put the NaNs back after
    nan_vn = net.shunt.index[net.shunt.vn_kv.isna()] if len(net.shunt) else []
    virtual = virtual_impedances(net, droop)
    try:
        ppc, ppci, dead = pd2ppc_islanded(net, droop.bus.values, virtual)
    finally:
        if len(nan_vn):
            net.shunt.loc[nan_vn, "vn_kv"] = float("nan")
    net._options["trafo_model"] = options["trafo_model"]
    if len(dead):
        warnings.warn(
            f"{len(dead)} in-service buses lie in islands without an in-service "
            f"droop unit or slack (ext_grid, slack gen) and are de-energised (NaN "
            f"results): {dead[:10].tolist()}"
            f"{' ...' if len(dead) > 10 else ''}",
            UserWarning,
            stacklevel=3,
        )
    f_target = None
    if options["secondary"] is not None:

        def f_target(n_island: int) -> np.ndarray:
            return secondary_targets(options, n_island, float(net.f_hz))

    return build_from_ppc(
        net,
        ppc,
        ppci,
        droop,
        options["trafo_model"],
        load_z_model=options["load_z_model"],
        virtual=virtual,
        f_target=f_target,
        participation=droop.participation.values,
    )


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
    options = dict(default_options)
    options.update({k: v for k, v in kwargs.items() if k in default_options})
    options.update(
        algorithm=algorithm, tolerance_mva=tolerance_mva, max_iteration=max_iteration, init=init
    )
    with exclusive(net):
        try:  # every call, cold or recycled, checks the same options
            validate_options(options)
        except DroopInputError:
            clear_results(net)  # no result of an earlier call survives a refused one
            raise
        _run(net, options, kwargs)
        warn_implausible(net, options)
        if options["secondary"] is not None:
            _warn_not_restored(net)


def _run(net: pandapowerNet, options: dict, kwargs: dict) -> None:
    """The body of :func:`runpp_droop` on validated ``options``."""
    init = options["init"]
    prev = previous_state(net) if init == "results" else None
    recycle = kwargs.pop("recycle", None)
    cache = recycle_mod.cache_of(net)
    cache.last_hit = cache.last_fast_write = False
    warm = options["algorithm"] == "newton" and not recycle_mod.wants_rebuild(recycle)
    # the recycle path writes every table anew: clearing them waits for a failure
    deferred = warm and cache.entry is not None and bool(cache.entry.writer)
    if deferred:
        net["converged"] = False
        nan_unsolved_steps(net)
    else:
        clear_results(net)
    if warm:
        try:
            sol, model = _solve_recycled(net, cache, options, kwargs, prev, deferred)
        except BaseException:  # e.g. an interrupt: nothing half-updated is kept
            cache.entry = None
            if deferred:
                clear_results(net)
            raise
    else:
        cache.entry = None
        model = build_model(net, **{**kwargs, **options})
        if options["algorithm"] == "newton":
            sol = _solve(model, options, init, start_from_previous(model, prev), net)
        else:
            from pp_islanded.nested import solve_nested

            sol = solve_nested(net, model, options)
    if not sol.converged:
        cache.entry = None
        if deferred:  # no result of the previous call is left
            clear_results(net)
        net["res_droop_history"] = sol.history
        raise not_converged(model, sol, options["algorithm"])
    _write(net, cache, model, sol)
    recycle_mod.drop_if_changed(cache, net)


def _write(net: pandapowerNet, cache, model: IslandModel, sol) -> None:
    """The results of a converged solve: on the recycle path with the cached writer, else
    cold (then a writer for the next recycled calls is set up where it reproduces them)."""
    entry = cache.entry
    if cache.last_hit and entry is not None and entry.writer:
        try:
            write_fast(net, entry.writer, solved_ppc(net, model, sol, entry.writer.unit_pos), sol)
        except Exception:  # noqa: BLE001 - never half-written tables: the cold writer
            logger.warning("recycle writer failed; writing cold", exc_info=True)
            entry.writer = False
            clear_results(net)
        else:
            cache.last_fast_write = True
            cache.fast_writes += 1
            return
    solved = write_results(net, model, sol)
    if entry is not None and entry.writer is None and entry.model is model:
        entry.writer = setup_writer(net, solved, sol) or False  # False: tried, none fits


def _solve(model: IslandModel, options: dict, init: str, start: dict | None, net, tol=None):
    """``solve_newton`` of ``model`` with the options of :func:`runpp_droop`."""
    return solve_newton(
        model,
        tolerance_mva=options["tolerance_mva"] if tol is None else tol,
        max_iteration=options["max_iteration"],
        init=init,
        start=start,
        numba=net._options["numba"],
        enforce_q_lims=bool(options["enforce_q_lims"]),
    )


def _solve_recycled(
    net, cache, options: dict, kwargs: dict, prev: dict | None, deferred: bool = False
) -> tuple:
    """Newton on the cached model where only injections changed (warm-started from the
    cached solution unless ``init="flat"``, iterated below the tolerance by
    :func:`~pp_islanded.recycle.warm_tolerance`, retried cold where that fails), else on a
    new model."""
    init = options["init"]
    key = recycle_mod.option_key(options, kwargs)
    try:
        model, unchanged = recycle_mod.reuse(cache, key, net)
    except Exception:
        cache.entry = None
        raise
    if model is None:
        cache.entry = None
        if deferred:  # a rebuild: the tables are cleared as on any cold call
            clear_results(net)
        fp, snapshot = fingerprint(net), Snapshot(net)
        model = build_model(net, **{**kwargs, **options})
        sol = _solve(model, options, init, start_from_previous(model, prev), net)
        if sol.converged:
            recycle_mod.store(cache, key, fp, net, model, options["load_z_model"], snapshot)
            cache.entry.floor = 10.0 * sol.max_mismatch_mva
            cache.entry.start = _state(sol)
        return sol, model
    cache.hits += 1
    cache.last_hit = True
    entry = cache.entry
    tol = options["tolerance_mva"]
    # nothing changed: the same solve as the first call (bit-identical results)
    if init != "flat" and entry.start is not None and not unchanged:
        warm_tol = recycle_mod.warm_tolerance(tol, entry.floor)
        sol = _solve(model, options, "results", entry.start, net, tol=warm_tol)
        if sol.converged:
            entry.start = _state(sol)
            return sol, model
    sol = _solve(model, options, init, start_from_previous(model, prev), net)
    if sol.converged:
        entry.start = _state(sol)
    return sol, model


def _state(sol) -> dict:
    """The warm start of the next call: the solution's vm, va [rad], f [Hz] (ppci)."""
    return {"vm": np.abs(sol.V), "va": np.angle(sol.V), "f_island": np.array(sol.f_island)}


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
