"""Checks that need the island partition: called by the model's builders before a solve.

Each takes plain arrays of the model's parts (ppci indexing, one entry per droop unit or
island) and raises :class:`~pp_islanded.exceptions.DroopInputError` naming table ``droop``,
a row and a column, so that the model and the solvers never write messages of their own.
"""

from __future__ import annotations

import numpy as np

from pp_islanded.exceptions import LOSSLESS_FREQUENCY_HINT, ImpossibleFrequencyError, input_error


def check_isochronous_units(index: np.ndarray, iso: np.ndarray, island: np.ndarray) -> None:
    """At most one isochronous unit (``iso``, mp = 0 off the grid) per island."""
    iso_pos = np.flatnonzero(iso)
    isl, first_iso = np.unique(island[iso_pos], return_index=True)
    second = np.setdiff1d(np.arange(len(iso_pos)), first_iso)
    if not len(second):
        return
    u = int(iso_pos[second[0]])
    other = int(iso_pos[first_iso[np.searchsorted(isl, island[u])]])
    raise input_error(
        "droop",
        index[u],
        "mp_hz_per_mw",
        f"a second isochronous unit (mp_hz_per_mw = 0) in the island of "
        f"row {index[other]!r}: at most one unit per island "
        "can hold the frequency",
    )


def check_voltage_holding(
    index: np.ndarray, vfix: np.ndarray, bus: np.ndarray, held: np.ndarray
) -> None:
    """A voltage-holding unit (``vfix``, nq = 0) must not sit at a bus whose voltage an
    ext_grid or gen already holds (``held``, bool per ppci bus)."""
    clash = np.flatnonzero(vfix & held[bus]) if vfix.any() else []
    if not len(clash):
        return
    raise input_error(
        "droop",
        index[int(clash[0])],
        "nq_pu_per_mvar",
        "a unit with nq_pu_per_mvar = 0 holds the voltage of a bus that "
        "an ext_grid or gen already holds (directly or through closed "
        "switches): give it nq_pu_per_mvar > 0",
    )


def check_secondary_targets(
    index: np.ndarray,
    f_ref: np.ndarray,
    island_iso: np.ndarray,
    grid: np.ndarray,
    target: np.ndarray,
) -> None:
    """A secondary target (``target`` [Hz] per island, NaN: off) in an island whose
    isochronous unit holds another frequency is refused (column ``f_ref_hz``)."""
    target = np.asarray(target, dtype=float)
    for k in np.flatnonzero(np.isfinite(target) & (island_iso >= 0) & ~grid):
        u = int(island_iso[k])
        if abs(f_ref[u] - target[k]) > 1e-9:
            raise input_error(
                "droop",
                index[u],
                "f_ref_hz",
                f"secondary frequency control asks for {target[k]:g} Hz in "
                f"island {k}, but this isochronous unit (mp_hz_per_mw = 0) "
                f"holds it at {f_ref[u]:g} Hz; set the target to its "
                "f_ref_hz or leave the island out (secondary_f_hz NaN)",
            )


def check_participation(
    index: np.ndarray, island: np.ndarray, sec_island: np.ndarray, total: np.ndarray
) -> None:
    """Every island under secondary control (``sec_island``) needs a participant: the sum of
    its units' weights (``total`` per island) must be > 0 (column ``participation``)."""
    none = np.flatnonzero(sec_island & (total <= 0))
    if not len(none):
        return
    k = int(none[0])
    raise input_error(
        "droop",
        index[np.flatnonzero(island == k)[0]],
        "participation",
        f"no unit of island {k} (the island of this row) takes part in "
        f"secondary frequency control (participation 0 everywhere): "
        f"give a unit a weight > 0 or leave the island out "
        f"(secondary_f_hz NaN for it)",
    )


def check_lossless_frequency(
    index: np.ndarray, island: np.ndarray, f_lossless: np.ndarray, checked: np.ndarray
) -> None:
    """Droop gains that put an island's lossless frequency (``f_lossless`` [Hz] per island,
    of the islands ``checked``) at or below 0 Hz, or make it non-finite, are refused
    before iterating (column ``mp_hz_per_mw``, a row of that island)."""
    f = np.asarray(f_lossless, dtype=float)
    bad = np.flatnonzero(checked & ~(np.isfinite(f) & (f > 0)))
    if not len(bad):
        return
    k = int(bad[0])
    rows = np.flatnonzero(island == k)
    row = index[rows[0]] if len(rows) else None
    where = input_error("droop", row, "mp_hz_per_mw", "")
    raise ImpossibleFrequencyError(
        f"{str(where)[:-2]}: {lossless_frequency_text(k, f[k])}",
        table="droop",
        row=where.row,
        column="mp_hz_per_mw",
        island=k,
        f_hz=f,
    )


def lossless_frequency_text(island: int, f_hz: float) -> str:
    """Why an island's lossless frequency ``f_hz`` [Hz] (<= 0 or non-finite) refuses it,
    without presuming the culprit: a load spike (e.g. one step of a time series) and gains
    too steep for the load look the same here."""
    return (
        f"island {island}'s load is more than its units' P-f droop laws supply above 0 Hz: "
        f"their lossless frequency (at which the laws supply the island's load at 1 pu "
        f"without losses) is {f_hz:.6g} Hz, and no power flow exists at f <= 0; "
        f"{LOSSLESS_FREQUENCY_HINT}"
    )
