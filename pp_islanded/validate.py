"""Input validation: the one place that checks the droop table, the net and the options.

Everything downstream trusts what passes here. Each failure raises
:class:`~pp_islanded.exceptions.DroopInputError` naming the table, row and column.
"""

from __future__ import annotations

import numbers

import numpy as np
import pandas as pd

from pp_islanded.create import (
    DROOP_COLUMNS,
    LIMIT_COLUMNS,
    SECONDARY_COLUMNS,
    VIRTUAL_IMPEDANCE_COLUMNS,
    empty_droop_table,
)
from pp_islanded.exceptions import DroopInputError, input_error

ALGORITHMS = ("newton", "nested")
INITS = ("auto", "flat", "results")
TRAFO_MODELS = ("t", "pi")
#: ``load_z_model``: the constant-impedance share of loads as pandapower's |V|^2 law
#: (frequency independent) or as a series R-L whose reactance follows f.
LOAD_Z_MODELS = ("admittance", "series_rl")
#: Values of runpp_droop's ``secondary`` option (None: primary droop only).
SECONDARY_MODES = (None, "frequency")

#: Plausible band for f_ref_hz, as a multiple of net.f_hz. Reactances are rescaled with
#: f/f_nom; droop set-points half or one and a half times the nominal frequency are far
#: outside any power system's operation (and usually a unit mix-up, e.g. rad/s or the
#: wrong system frequency), so they are refused rather than solved.
F_REF_BAND = (0.5, 1.5)
#: Plausible band for vm_ref_pu [pu]: outside it the value is almost surely in kV or V.
VM_REF_BAND = (0.5, 1.5)

NUMERIC_DROOP_COLUMNS = (
    "mp_hz_per_mw",
    "nq_pu_per_mvar",
    "p_ref_mw",
    "q_ref_mvar",
    "f_ref_hz",
    "vm_ref_pu",
)

#: Elements that islanded operation does not support yet: (table, why).
_UNSUPPORTED = (
    (
        "xward",
        "extended wards hold their internal bus voltage like a generator; they are not "
        "supported in islands yet (use a ward and an impedance)",
    ),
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


def validate_net(net) -> pd.DataFrame:
    """Check the net for an islanded power flow.

    Returns:
        The in-service rows of ``net.droop`` (a copy, numeric columns as float).
    """
    slack = _validate_grid_elements(net)
    if "droop" not in net or not isinstance(net["droop"], pd.DataFrame):
        if not slack:
            raise input_error(
                "droop",
                None,
                None,
                "the net has no droop table; add "
                "grid-forming units with "
                "pp_islanded.create_droop (or an in-service "
                "ext_grid for a grid-connected net)",
            )
        droop = empty_droop_table()
    else:
        droop = net["droop"]
    for column in DROOP_COLUMNS:
        if (
            column not in droop.columns
            and column not in LIMIT_COLUMNS
            and column not in VIRTUAL_IMPEDANCE_COLUMNS
            and column not in SECONDARY_COLUMNS
        ):
            raise input_error(
                "droop",
                None,
                column,
                "required column is missing (a net saved by an older version?)",
            )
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
    flags = in_service.map(lambda v: isinstance(v, (bool, np.bool_))).values.astype(bool)
    if not flags.all():
        row = droop.index[~flags][0]
        raise input_error(
            "droop", row, "in_service", f"must be True or False, got {in_service.at[row]!r}"
        )
    active = droop[in_service.values.astype(bool)]

    raw_bus = active.bus
    bus_num = pd.to_numeric(raw_bus, errors="coerce").astype(float)
    is_bool = raw_bus.map(lambda v: isinstance(v, (bool, np.bool_))).values.astype(bool)
    bad = is_bool | ~np.isfinite(bus_num.values) | (bus_num.values % 1 != 0)
    if bad.any():
        row = active.index[bad][0]
        raise input_error(
            "droop", row, "bus", f"must be an integer bus index, got {raw_bus.at[row]!r}"
        )
    bus_int = bus_num.values.astype(np.int64)
    exists = np.isin(bus_int, bus.index.values)
    if not exists.all():
        row = active.index[~exists][0]
        raise input_error(
            "droop", row, "bus", f"bus {bus_int[~exists][0]} does not exist in net.bus"
        )
    bus_on = bus.in_service.reindex(bus_int).values.astype(bool)
    if not bus_on.all():
        row = active.index[~bus_on][0]
        raise input_error(
            "droop",
            row,
            "bus",
            f"bus {bus_int[~bus_on][0]} is out of service (take the unit out of service too)",
        )

    numeric = {}
    for column in NUMERIC_DROOP_COLUMNS:
        raw = active[column]
        values = pd.to_numeric(raw, errors="coerce").astype(float).values
        is_bool = (
            raw.map(lambda v: isinstance(v, (bool, np.bool_))).values.astype(bool)
            if raw.dtype == object
            else np.zeros(len(raw), dtype=bool)
        )
        bad = is_bool | ~np.isfinite(values)
        if bad.any():
            row = active.index[bad][0]
            raise input_error("droop", row, column, f"must be a finite number, got {raw.at[row]!r}")
        numeric[column] = values
    for column in ("mp_hz_per_mw", "nq_pu_per_mvar"):
        bad = numeric[column] < 0
        if bad.any():
            row = active.index[bad][0]
            raise input_error(
                "droop",
                row,
                column,
                f"droop gain must be >= 0 (0: the unit "
                f"holds f_ref_hz / vm_ref_pu), got "
                f"{numeric[column][bad][0]!r}",
            )
    virtual = _validate_virtual_impedance(active)
    _validate_voltage_holding(active, bus_int, numeric, virtual)
    f_lo, f_hi = F_REF_BAND[0] * net.f_hz, F_REF_BAND[1] * net.f_hz
    bad = (numeric["f_ref_hz"] < f_lo) | (numeric["f_ref_hz"] > f_hi)
    if bad.any():
        row = active.index[bad][0]
        raise input_error(
            "droop",
            row,
            "f_ref_hz",
            f"{numeric['f_ref_hz'][bad][0]!r} Hz is outside the plausible band "
            f"[{f_lo:g}, {f_hi:g}] Hz ({F_REF_BAND[0]:g}..{F_REF_BAND[1]:g} x "
            "net.f_hz)",
        )
    vm = numeric["vm_ref_pu"]
    bad = (vm < VM_REF_BAND[0]) | (vm > VM_REF_BAND[1])
    if bad.any():
        row = active.index[bad][0]
        raise input_error(
            "droop",
            row,
            "vm_ref_pu",
            f"{vm[bad][0]!r} pu is outside the plausible band "
            f"[{VM_REF_BAND[0]:g}, {VM_REF_BAND[1]:g}] pu (a value in kV?)",
        )

    limits = _validate_limits(active)
    participation = _validate_participation(active)
    _validate_load_dependency(net)

    for table, why in _UNSUPPORTED:
        if table not in net or not len(net[table]):
            continue
        tab = net[table]
        on = tab.in_service.values.astype(bool) if "in_service" in tab else np.ones(len(tab), bool)
        if "bus" in tab:
            on &= np.isin(tab.bus.values, bus.index[bus.in_service.values])
        if on.any():
            raise input_error(table, tab.index[on][0], "in_service", why)

    if len(active) == 0 and not slack:
        raise input_error(
            "droop",
            None,
            "in_service",
            "no in-service droop unit: an "
            "islanded net needs at least one "
            "grid-forming unit per island (or an "
            "in-service ext_grid / slack gen)",
        )
    out = active.copy()
    out["bus"] = bus_int
    for column, values in numeric.items():
        out[column] = values
    for column, values in limits.items():
        out[column] = values
    for column, values in virtual.items():
        out[column] = values
    out["participation"] = participation
    return out


def _validate_voltage_holding(
    active: pd.DataFrame,
    bus_int: np.ndarray,
    numeric: dict[str, np.ndarray],
    virtual: dict[str, np.ndarray] | None = None,
) -> None:
    """At most one unit with ``nq_pu_per_mvar = 0`` (it holds its bus at vm_ref_pu) per bus.

    Two at one bus with different vm_ref_pu contradict each other; two with the same
    vm_ref_pu leave their Q split undetermined, which is not supported either. (At most one
    isochronous unit per island is checked by the island model, which knows the islands.)
    A unit with a virtual impedance holds its own internal voltage |E|, not its bus: it is
    not counted.
    """
    hold_mask = numeric["nq_pu_per_mvar"] == 0
    if virtual is not None:
        hold_mask &= (virtual["r_virtual_ohm"] == 0) & (virtual["x_virtual_ohm"] == 0)
    hold = np.flatnonzero(hold_mask)
    if len(hold) < 2:
        return
    _, first = np.unique(bus_int[hold], return_index=True)
    second = np.setdiff1d(np.arange(len(hold)), first)
    if not len(second):
        return
    i = int(hold[second[0]])
    j = int(hold[np.flatnonzero(bus_int[hold] == bus_int[i])[0]])
    vm_i, vm_j = numeric["vm_ref_pu"][i], numeric["vm_ref_pu"][j]
    why = (
        f"holds bus {bus_int[i]} at vm_ref_pu = {vm_i:g} pu, row {active.index[j]!r} at "
        f"{vm_j:g} pu: contradictory voltage set-points"
        if vm_i != vm_j
        else f"a second unit with nq_pu_per_mvar = 0 at bus {bus_int[i]} (row "
        f"{active.index[j]!r}): their reactive power split is undetermined; give one of "
        "them nq_pu_per_mvar > 0 or merge them"
    )
    raise input_error("droop", active.index[i], "nq_pu_per_mvar", why)


def _as_float(raw: pd.Series) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(values as float, given = not NaN/None, bad = given but boolean, non-numeric or
    +-inf) of a table column."""
    num = pd.to_numeric(raw, errors="coerce").astype(float).values
    is_bool = (
        raw.map(lambda v: isinstance(v, (bool, np.bool_))).values.astype(bool)
        if raw.dtype == object
        else np.zeros(len(raw), dtype=bool)
    )
    given = raw.notna().values
    return num, given, is_bool | (given & ~np.isfinite(num))


def _optional_nonnegative(
    active: pd.DataFrame, column: str, given_hint: str, negative: str
) -> tuple[np.ndarray, np.ndarray]:
    """An optional float column of the in-service droop rows ``active``: NaN = not given,
    otherwise a finite number >= 0 (booleans, non-numeric values, +-inf and negative values
    raise a DroopInputError naming the row and ``column``; ``given_hint``, ``negative``:
    the message's explanations).

    Returns:
        (values as float, NaN where not given; mask of the given values).
    """
    raw = active[column]
    if raw.dtype.kind == "f":  # the usual float64 column: no per-value conversion
        num = np.array(raw.values, dtype=float)  # a copy, never a view of the user's table
        given = ~np.isnan(num)
        bad = np.isinf(num)
    else:
        num, given, bad = _as_float(raw)
    if bad.any():
        row = active.index[bad][0]
        raise input_error(
            "droop", row, column, f"must be a finite number >= 0 {given_hint}, got {raw.at[row]!r}"
        )
    neg = given & (num < 0)
    if neg.any():
        row = active.index[neg][0]
        raise input_error("droop", row, column, f"{negative}, got {num[neg][0]!r}")
    return num, given


def _validate_virtual_impedance(active: pd.DataFrame) -> dict[str, np.ndarray]:
    """Check the optional ``r_virtual_ohm``, ``x_virtual_ohm`` of the in-service droop rows.

    A missing column (a net saved before they existed), NaN and 0 mean "no virtual
    impedance" (r and x both 0: none). Refused: non-numeric values, booleans, +-inf and
    negative values (a negative resistance or a capacitive virtual reactance).

    Returns:
        The two columns as float arrays with NaN read as 0 [ohm].
    """
    n = len(active)
    values: dict[str, np.ndarray] = {}
    for column in VIRTUAL_IMPEDANCE_COLUMNS:
        if column not in active.columns:
            values[column] = np.zeros(n)
            continue
        what = (
            "a negative virtual resistance"
            if column == "r_virtual_ohm"
            else "a negative (capacitive) virtual reactance"
        )
        num, given = _optional_nonnegative(
            active,
            column,
            "[ohm] or NaN (no virtual impedance)",
            f"must be >= 0 ohm ({what} is not supported)",
        )
        values[column] = np.where(given, num, 0.0)
    return values


def _validate_limits(active: pd.DataFrame) -> dict[str, np.ndarray]:
    """Check the optional limit columns of the in-service droop rows.

    A missing column (a net saved before limits existed) and NaN mean "no limit". Refused:
    non-numeric values, booleans, +-inf (write NaN for no limit: an infinite bound on the
    wrong side would be a contradiction, so inf is not read as "no limit"),
    ``p_min_mw > p_max_mw``, ``q_min_mvar > q_max_mvar``, ``sn_mva <= 0`` and limits that
    leave the unit no operating point inside its rating (|Q| forced above ``sn_mva`` by
    ``q_min_mvar > 0`` or ``q_max_mvar < 0``, or no P in [p_min, p_max] with room for it).

    Returns:
        The limit columns as float arrays (NaN = no limit).
    """
    n = len(active)
    values: dict[str, np.ndarray] = {}
    for column in LIMIT_COLUMNS:
        if column not in active.columns:
            values[column] = np.full(n, np.nan)
            continue
        raw = active[column]
        num, given, bad = _as_float(raw)
        if bad.any():
            row = active.index[bad][0]
            raise input_error(
                "droop",
                row,
                column,
                f"must be a finite number or NaN (no limit), got {raw.at[row]!r}",
            )
        values[column] = num

    def refuse(bad: np.ndarray, column: str, problem) -> None:
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise input_error("droop", active.index[i], column, problem(i))

    p_min, p_max = values["p_min_mw"], values["p_max_mw"]
    q_min, q_max = values["q_min_mvar"], values["q_max_mvar"]
    sn = values["sn_mva"]
    refuse(
        p_min > p_max,
        "p_min_mw",
        lambda i: f"p_min_mw = {p_min[i]:g} MW is greater than p_max_mw = {p_max[i]:g} MW",
    )
    refuse(
        q_min > q_max,
        "q_min_mvar",
        lambda i: f"q_min_mvar = {q_min[i]:g} MVAr is greater than q_max_mvar = {q_max[i]:g} MVAr",
    )
    refuse(sn <= 0, "sn_mva", lambda i: f"the apparent power rating must be > 0 MVA, got {sn[i]:g}")
    q0 = np.fmax(np.fmax(q_min, -q_max), 0.0)  # smallest |Q| the Q limits allow
    refuse(
        q0 > sn,
        "sn_mva",
        lambda i: (
            f"{sn[i]:g} MVA is below the |Q| = {q0[i]:g} MVAr that q_min_mvar / q_max_mvar demand"
        ),
    )
    with np.errstate(invalid="ignore"):
        p_cap = np.sqrt(sn * sn - q0 * q0)
    refuse(
        (p_min > p_cap) | (p_max < -p_cap),
        "sn_mva",
        lambda i: (
            f"{sn[i]:g} MVA leaves no active power within [p_min_mw, p_max_mw] = "
            f"[{p_min[i]:g}, {p_max[i]:g}] MW (|P| <= {p_cap[i]:.6g} MW with the "
            "Q limits)"
        ),
    )
    return values


def _validate_participation(active: pd.DataFrame) -> np.ndarray:
    """Check the optional ``participation`` column (secondary frequency control weight).

    Missing column or NaN: the default weight 1/mp. Refused: non-numeric values, booleans,
    +-inf and negative values. (An island with secondary control in which no unit
    participates is refused by :meth:`pp_islanded.model.IslandModel.configure_secondary`,
    which knows the islands.)

    Returns:
        The weights as float array (NaN = default).
    """
    n = len(active)
    if "participation" not in active.columns:
        return np.full(n, np.nan)
    num, _ = _optional_nonnegative(
        active, "participation", "or NaN (weight 1/mp)", "must be >= 0 (0: the unit takes no part)"
    )
    return num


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


def _validate_load_dependency(net) -> None:
    """``net.load_dependency`` (optional; nets without it work unchanged): every row names
    an existing load, at most one row per load, finite numeric exponents and k's."""
    table = net.get("load_dependency")
    if not isinstance(table, pd.DataFrame) or not len(table):
        return
    for column in ("load", "vm_exponent_p", "vm_exponent_q", "kpf", "kqf"):
        if column not in table:
            raise input_error("load_dependency", None, column, "required column is missing")
    raw = table["load"]
    numeric_load = pd.to_numeric(raw, errors="coerce")
    as_float = numeric_load.values.astype(float)
    bad = ~np.isfinite(as_float) | (as_float != np.round(as_float))
    if bad.any():
        row = table.index[np.flatnonzero(bad)[0]]
        raise input_error(
            "load_dependency", row, "load", f"must be an integer load index, got {raw.at[row]!r}"
        )
    loads = as_float.astype(np.int64)
    missing = ~np.isin(loads, net.load.index.values)
    if missing.any():
        i = int(np.flatnonzero(missing)[0])
        raise input_error(
            "load_dependency", table.index[i], "load", f"load {loads[i]} does not exist in net.load"
        )
    dup = pd.Index(loads).duplicated()
    if dup.any():
        i = int(np.flatnonzero(dup)[0])
        first = table.index[int(np.flatnonzero(loads == loads[i])[0])]
        first = first.item() if isinstance(first, np.generic) else first
        raise input_error(
            "load_dependency",
            table.index[i],
            "load",
            f"load {loads[i]} already has a dependency (row {first!r}): at most one row per load",
        )
    for column in ("vm_exponent_p", "vm_exponent_q", "kpf", "kqf"):
        values = pd.to_numeric(table[column], errors="coerce").values.astype(float)
        bad = ~np.isfinite(values)
        if bad.any():
            row = table.index[np.flatnonzero(bad)[0]]
            raise input_error(
                "load_dependency",
                row,
                column,
                f"must be a finite number, got {table[column].at[row]!r}",
            )


def _numeric(
    table: str, tab: pd.DataFrame, column: str, *, positive: bool = False, allow_nan: bool = False
) -> np.ndarray:
    """``tab[column]`` as floats; refuses non-numeric, booleans, +-inf, NaN (unless
    ``allow_nan``) and, with ``positive``, values <= 0, naming table, row and column."""
    raw = tab[column]
    values = pd.to_numeric(raw, errors="coerce").astype(float).values
    is_bool = (
        raw.map(lambda v: isinstance(v, (bool, np.bool_))).values.astype(bool)
        if raw.dtype == object
        else np.zeros(len(raw), dtype=bool)
    )
    given = raw.notna().values
    bad = is_bool | (given & ~np.isfinite(values)) | (~given & (not allow_nan))
    if positive:
        bad |= np.isfinite(values) & (values <= 0)
    if bad.any():
        row = tab.index[bad][0]
        what = "a finite number" + (" > 0" if positive else "") + (" or NaN" if allow_nan else "")
        raise input_error(table, row, column, f"must be {what}, got {raw.at[row]!r}")
    return values


def _validate_grid_elements(net) -> bool:
    """Check the in-service ``ext_grid`` and ``gen`` rows at in-service buses (elements at
    out-of-service buses are ignored, as pandapower does).

    ext_grid: ``vm_pu`` finite > 0 [pu], ``va_degree`` finite [deg]. gen: ``p_mw`` finite
    [MW], ``vm_pu`` finite > 0 [pu], ``scaling`` finite, ``min_q_mvar`` / ``max_q_mvar``
    finite or NaN (no limit) with ``min_q_mvar <= max_q_mvar``.

    Returns:
        Whether the net holds an in-service ext_grid or slack gen (a grid-connected island).
    """
    bus = net.bus
    has = [t for t in ("ext_grid", "gen") if t in net and len(net[t])]
    if not has:  # the common islanded case: nothing to check
        return False
    live_bus = bus.index[bus.in_service.values.astype(bool)]

    def active(table: str) -> pd.DataFrame:
        if table not in has:
            return net.bus.iloc[0:0]
        tab = net[table]
        flags = tab.in_service.map(lambda v: isinstance(v, (bool, np.bool_))).values
        if not flags.astype(bool).all():
            row = tab.index[~flags.astype(bool)][0]
            raise input_error(
                table, row, "in_service", f"must be True or False, got {tab.in_service.at[row]!r}"
            )
        on = tab.in_service.values.astype(bool) & np.isin(tab.bus.values, live_bus)
        return tab[on]

    eg = active("ext_grid")
    if len(eg):
        _numeric("ext_grid", eg, "vm_pu", positive=True)
        _numeric("ext_grid", eg, "va_degree")
    gen = active("gen")
    slack_gen = False
    if len(gen):
        _numeric("gen", gen, "p_mw")
        _numeric("gen", gen, "vm_pu", positive=True)
        if "scaling" in gen:
            _numeric("gen", gen, "scaling")
        lims = {
            c: _numeric("gen", gen, c, allow_nan=True) if c in gen else np.full(len(gen), np.nan)
            for c in ("min_q_mvar", "max_q_mvar")
        }
        bad = lims["min_q_mvar"] > lims["max_q_mvar"]
        if bad.any():
            row = gen.index[bad][0]
            raise input_error(
                "gen",
                row,
                "min_q_mvar",
                f"min_q_mvar = {lims['min_q_mvar'][bad][0]:g} MVAr is greater "
                f"than max_q_mvar = {lims['max_q_mvar'][bad][0]:g} MVAr",
            )
        if "slack" in gen:
            slack_gen = bool(gen.slack.fillna(False).astype(bool).any())
    return bool(len(eg)) or slack_gen
