"""The build stage: the options of a solve, and a validated net's frozen island model.

:func:`build_model` validates the net and converts it with pandapower's builders
(:func:`~pp_islanded.ppc.pd2ppc.pd2ppc_islanded`) into the immutable
:class:`~pp_islanded.model.IslandModel` every solve works on.
"""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
from pandapower.auxiliary import _init_runpp_options, pandapowerNet

from pp_islanded.exclusive import exclusive
from pp_islanded.model import IslandModel, build_from_ppc
from pp_islanded.ppc.pd2ppc import pd2ppc_islanded
from pp_islanded.validate import secondary_targets, validate_net, validate_options
from pp_islanded.virtual_impedance import virtual_impedances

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


def merged_options(kwargs: dict, **given) -> dict:
    """:data:`default_options` updated with the keywords of ``kwargs`` it names, then with
    ``given`` (the explicit arguments of ``runpp_droop``)."""
    options = dict(default_options)
    options.update({k: v for k, v in kwargs.items() if k in default_options})
    options.update(given)
    return options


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
    merged = merged_options(options)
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
