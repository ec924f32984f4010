"""Validation of the ``net.droop`` columns: gains, set-points, limits, virtual impedance,
participation and the voltage-holding units."""

from __future__ import annotations

import numpy as np
import pandas as pd

from pp_islanded.exceptions import input_error
from pp_islanded.schema import LIMIT_COLUMNS, VIRTUAL_IMPEDANCE_COLUMNS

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


def numeric_droop_columns(active: pd.DataFrame) -> dict[str, np.ndarray]:
    """The numeric droop columns as floats: finite, gains >= 0 (0: the unit holds
    f_ref_hz / vm_ref_pu)."""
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
    return numeric


def check_set_point_bands(active: pd.DataFrame, numeric: dict, f_nom: float) -> None:
    """f_ref_hz within :data:`F_REF_BAND` x net.f_hz, vm_ref_pu within :data:`VM_REF_BAND`."""
    f_lo, f_hi = F_REF_BAND[0] * f_nom, F_REF_BAND[1] * f_nom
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


def validate_voltage_holding(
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


def validate_virtual_impedance(active: pd.DataFrame) -> dict[str, np.ndarray]:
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


def validate_limits(active: pd.DataFrame) -> dict[str, np.ndarray]:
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


def validate_participation(active: pd.DataFrame) -> np.ndarray:
    """Check the optional ``participation`` column (secondary frequency control weight).

    Missing column or NaN: the default weight 1/mp. Refused: non-numeric values, booleans,
    +-inf and negative values. (An island with secondary control in which no unit
    participates is refused by :func:`pp_islanded.validate.islands.check_participation`,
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
