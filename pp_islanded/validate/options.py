"""Validation of the options of ``runpp_droop`` and of secondary control's targets."""

from __future__ import annotations

import numbers

import numpy as np
import pandas as pd

from pp_islanded.exceptions import DroopInputError
from pp_islanded.validate.droop import F_REF_BAND

ALGORITHMS = ("newton", "nested")
INITS = ("auto", "flat", "results")
TRAFO_MODELS = ("t", "pi")
#: ``load_z_model``: the constant-impedance share of loads as pandapower's |V|^2 law
#: (frequency independent) or as a series R-L whose reactance follows f.
LOAD_Z_MODELS = ("admittance", "series_rl")
#: Values of runpp_droop's ``secondary`` option (None: primary droop only).
SECONDARY_MODES = (None, "frequency")


def _is_positive_int(value) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool) and value > 0


def validate_options(options: dict) -> None:
    """Check ``runpp_droop`` options; raises DroopInputError naming the option."""

    def bad(name, problem):
        return DroopInputError(f"option '{name}': {problem}", table=None, row=None, column=name)

    if options["algorithm"] not in ALGORITHMS:
        raise bad(
            "algorithm", f"unknown algorithm {options['algorithm']!r}; choose one of {ALGORITHMS}"
        )
    if options["init"] not in INITS:
        raise bad("init", f"unknown init {options['init']!r}; choose one of {INITS}")
    if options["trafo_model"] not in TRAFO_MODELS:
        raise bad(
            "trafo_model",
            f"unknown trafo_model {options['trafo_model']!r}; choose one of {TRAFO_MODELS}",
        )
    if not _is_positive_int(options["max_iteration"]):
        raise bad("max_iteration", f"must be a positive integer, got {options['max_iteration']!r}")
    for name in ("tolerance_mva", "tol_p_mw", "tol_q_mvar", "tol_vm_pu"):
        value = options[name]
        if not isinstance(value, numbers.Real) or not np.isfinite(value) or value <= 0:
            raise bad(name, f"must be a finite number > 0, got {value!r}")
    if options["load_z_model"] not in LOAD_Z_MODELS:
        raise bad(
            "load_z_model",
            f"unknown load_z_model {options['load_z_model']!r}; choose one of {LOAD_Z_MODELS}",
        )
    k = options["k"]
    if k != "auto" and (not isinstance(k, numbers.Real) or not np.isfinite(k) or k < 1):
        raise bad("k", f"the damping factor must be 'auto' or a finite number >= 1, got {k!r}")
    secondary = options.get("secondary")
    if not (secondary is None or (isinstance(secondary, str) and secondary in SECONDARY_MODES)):
        raise bad(
            "secondary",
            f"unknown secondary control {secondary!r}; choose one of "
            f"{SECONDARY_MODES} (voltage restoration is not supported)",
        )
    if secondary is None and options.get("secondary_f_hz") is not None:
        raise bad("secondary_f_hz", "a frequency target needs secondary='frequency'")


def secondary_targets(options: dict, n_island: int, f_nom: float) -> np.ndarray:
    """The frequency target [Hz] of each island for ``secondary="frequency"``.

    ``secondary_f_hz``: None -> ``f_nom`` (net.f_hz) in every island; a number -> that in
    every island; a sequence with one value per island (``net.res_island`` order) or a
    mapping ``{island: f_hz}`` (islands not named: ``f_nom``). A NaN entry leaves that
    island on primary droop only. Values must lie in the band of ``f_ref_hz``
    (:data:`F_REF_BAND` times net.f_hz).

    Returns:
        Targets per island, NaN where secondary control is off (all NaN if
        ``secondary`` is None).

    Raises:
        DroopInputError: naming the option ``secondary_f_hz``.
    """

    def bad(problem):
        return DroopInputError(
            f"option 'secondary_f_hz': {problem}", table=None, row=None, column="secondary_f_hz"
        )

    out = np.full(n_island, np.nan)
    if options.get("secondary") is None:
        return out
    value = options.get("secondary_f_hz")
    if value is None:
        out[:] = f_nom
    elif isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_)):
        out[:] = float(value)
    elif isinstance(value, dict):
        out[:] = f_nom
        for key, v in value.items():
            if (
                isinstance(key, (bool, np.bool_))
                or not isinstance(key, numbers.Integral)
                or not 0 <= int(key) < n_island
            ):
                raise bad(
                    f"{key!r} is not an island number (0..{n_island - 1}, net.res_island order)"
                )
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Real):
                raise bad(f"island {key!r}: must be a number [Hz] or NaN, got {v!r}")
            out[int(key)] = float(v)
    elif isinstance(value, (list, tuple, np.ndarray, pd.Series)):
        seq = list(value)
        if len(seq) != n_island:
            raise bad(
                f"{len(seq)} values for {n_island} energised island(s); give one per "
                f"island (net.res_island order), a single number or a mapping"
            )
        for i, v in enumerate(seq):
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Real):
                raise bad(f"island {i}: must be a number [Hz] or NaN, got {v!r}")
            out[i] = float(v)
    else:
        raise bad(
            f"must be None, a number [Hz], a sequence (one per island) or a mapping "
            f"{{island: Hz}}, got {value!r}"
        )
    lo, hi = F_REF_BAND[0] * f_nom, F_REF_BAND[1] * f_nom
    wrong = np.isinf(out) | (np.isfinite(out) & ((out < lo) | (out > hi)))
    if wrong.any():
        i = int(np.flatnonzero(wrong)[0])
        raise bad(
            f"island {i}: {out[i]!r} Hz is outside the plausible band [{lo:g}, {hi:g}] "
            f"Hz ({F_REF_BAND[0]:g}..{F_REF_BAND[1]:g} x net.f_hz)"
        )
    return out
