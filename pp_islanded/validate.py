"""Input validation: the one place that checks the droop table, the net and the options.

Everything downstream trusts what passes here. Each failure raises
:class:`~pp_islanded.exceptions.DroopInputError` naming the table, row and column.
"""

from __future__ import annotations

import numbers

import numpy as np
import pandas as pd

from pp_islanded.create import DROOP_COLUMNS
from pp_islanded.exceptions import DroopInputError, input_error

ALGORITHMS = ("newton", "nested")
INITS = ("auto", "flat", "results")
TRAFO_MODELS = ("t", "pi")

#: Plausible band for f_ref_hz, as a multiple of net.f_hz. Reactances are rescaled with
#: f/f_nom; droop set-points half or one and a half times the nominal frequency are far
#: outside any power system's operation (and usually a unit mix-up, e.g. rad/s or the
#: wrong system frequency), so they are refused rather than solved.
F_REF_BAND = (0.5, 1.5)
#: Plausible band for vm_ref_pu [pu]: outside it the value is almost surely in kV or V.
VM_REF_BAND = (0.5, 1.5)

NUMERIC_DROOP_COLUMNS = ("mp_hz_per_mw", "nq_pu_per_mvar", "p_ref_mw", "q_ref_mvar",
                         "f_ref_hz", "vm_ref_pu")

#: Elements that islanded operation does not support yet: (table, why).
_UNSUPPORTED = (
    ("ext_grid", "an in-service ext_grid makes its island grid-connected; grid-connected "
                 "operation is not supported yet (set it out of service to study the island)"),
    ("gen", "pandapower gen elements (voltage-controlled or slack) are not supported in "
            "islands yet; model grid-forming units as net.droop rows"),
    ("dcline", "DC lines are not supported in islanded operation"),
    ("svc", "FACTS devices are not supported in islanded operation"),
    ("tcsc", "FACTS devices are not supported in islanded operation"),
    ("ssc", "FACTS devices are not supported in islanded operation"),
    ("vsc", "VSC converters are not supported in islanded operation"),
)


def _is_positive_int(value) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool) and value > 0


def validate_options(options: dict) -> None:
    """Check ``runpp_droop`` options; raises DroopInputError naming the option."""

    def bad(name, problem):
        return DroopInputError(f"option '{name}': {problem}", table=None, row=None, column=name)

    if options["algorithm"] not in ALGORITHMS:
        raise bad("algorithm", f"unknown algorithm {options['algorithm']!r}; "
                               f"choose one of {ALGORITHMS}")
    if options["init"] not in INITS:
        raise bad("init", f"unknown init {options['init']!r}; choose one of {INITS}")
    if options["trafo_model"] not in TRAFO_MODELS:
        raise bad("trafo_model", f"unknown trafo_model {options['trafo_model']!r}; "
                                 f"choose one of {TRAFO_MODELS}")
    if not _is_positive_int(options["max_iteration"]):
        raise bad("max_iteration", f"must be a positive integer, got "
                                   f"{options['max_iteration']!r}")
    for name in ("tolerance_mva", "tol_p_mw", "tol_q_mvar", "tol_vm_pu"):
        value = options[name]
        if not isinstance(value, numbers.Real) or not np.isfinite(value) or value <= 0:
            raise bad(name, f"must be a finite number > 0, got {value!r}")
    k = options["k"]
    if not isinstance(k, numbers.Real) or not np.isfinite(k) or k < 1:
        raise bad("k", f"the damping factor must be a finite number >= 1, got {k!r}")


def validate_net(net) -> pd.DataFrame:
    """Check the net for an islanded power flow.

    Returns:
        The in-service rows of ``net.droop`` (a copy, numeric columns as float).
    """
    if "droop" not in net or not isinstance(net["droop"], pd.DataFrame):
        raise input_error("droop", None, None, "the net has no droop table; add grid-forming "
                                               "units with pp_islanded.create_droop")
    droop = net["droop"]
    for column in DROOP_COLUMNS:
        if column not in droop.columns:
            raise input_error("droop", None, column, "required column is missing (a net "
                                                     "saved by an older version?)")
    if droop.index.has_duplicates:
        dup = droop.index[droop.index.duplicated()][0]
        raise input_error("droop", dup, None, "duplicate row index")

    bus = net.bus
    vn = bus.vn_kv.values
    bad_vn = ~(np.isfinite(vn.astype(float)) & (vn.astype(float) > 0))
    if bad_vn.any():
        row = bus.index[bad_vn][0]
        raise input_error("bus", row, "vn_kv", f"must be > 0 kV, got {bus.vn_kv.at[row]!r}")

    in_service = droop.in_service
    for row, value in in_service.items():
        if not isinstance(value, (bool, np.bool_)):
            raise input_error("droop", row, "in_service", f"must be True or False, got "
                                                          f"{value!r}")
    active = droop[in_service.values.astype(bool)]

    for row, value in active.bus.items():
        if isinstance(value, (bool, np.bool_)) or not (
                isinstance(value, numbers.Integral)
                or (isinstance(value, numbers.Real) and float(value).is_integer())):
            raise input_error("droop", row, "bus", f"must be an integer bus index, got "
                                                   f"{value!r}")
        if int(value) not in bus.index:
            raise input_error("droop", row, "bus", f"bus {int(value)} does not exist in "
                                                   "net.bus")
        if not bool(bus.in_service.at[int(value)]):
            raise input_error("droop", row, "bus", f"bus {int(value)} is out of service "
                                                   "(take the unit out of service too)")

    for column in NUMERIC_DROOP_COLUMNS:
        values = pd.to_numeric(active[column], errors="coerce")
        for row in active.index:
            raw, num = active.at[row, column], values.at[row]
            if isinstance(raw, (bool, np.bool_)) or not np.isfinite(num):
                raise input_error("droop", row, column, f"must be a finite number, got "
                                                        f"{raw!r}")
    for column in ("mp_hz_per_mw", "nq_pu_per_mvar"):
        values = active[column].astype(float)
        for row in values.index[values.values <= 0]:
            raise input_error("droop", row, column, f"droop gain must be > 0, got "
                                                    f"{values.at[row]!r}")
    f_lo, f_hi = F_REF_BAND[0] * net.f_hz, F_REF_BAND[1] * net.f_hz
    for row, value in active.f_ref_hz.astype(float).items():
        if not f_lo <= value <= f_hi:
            raise input_error("droop", row, "f_ref_hz",
                              f"{value!r} Hz is outside the plausible band [{f_lo:g}, "
                              f"{f_hi:g}] Hz ({F_REF_BAND[0]:g}..{F_REF_BAND[1]:g} x net.f_hz)")
    for row, value in active.vm_ref_pu.astype(float).items():
        if not VM_REF_BAND[0] <= value <= VM_REF_BAND[1]:
            raise input_error("droop", row, "vm_ref_pu",
                              f"{value!r} pu is outside the plausible band "
                              f"[{VM_REF_BAND[0]:g}, {VM_REF_BAND[1]:g}] pu (a value in kV?)")

    for table, why in _UNSUPPORTED:
        if table not in net or not len(net[table]):
            continue
        tab = net[table]
        on = tab.in_service.values.astype(bool) if "in_service" in tab else np.ones(len(tab),
                                                                                      bool)
        if table in ("ext_grid", "gen", "svc", "ssc", "vsc") and "bus" in tab:
            on &= np.isin(tab.bus.values, bus.index[bus.in_service.values])
        if on.any():
            raise input_error(table, tab.index[on][0], "in_service", why)

    if len(active) == 0:
        raise input_error("droop", None, "in_service", "no in-service droop unit: an "
                                                       "islanded net needs at least one "
                                                       "grid-forming unit per island")
    out = active.copy()
    out["bus"] = out.bus.astype(np.int64)
    for column in NUMERIC_DROOP_COLUMNS:
        out[column] = out[column].astype(float)
    return out
