"""The solution object every algorithm returns (it never touches the net)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd


@dataclass
class Solution:
    """Result of an islanded solve, in the model's ppci indexing and per unit.

    Attributes:
        V: complex bus voltages [pu] (ppci order).
        f_island: frequency of each island [Hz].
        converged: whether the tolerance was met.
        iterations: Newton steps (``newton``) or inner power flows (``nested``).
        max_mismatch_mva: largest bus power mismatch of the final iterate [MVA].
        worst_bus: ppci index of the bus with the largest mismatch.
        history: one row per iteration (see :func:`pp_islanded.convergence_history`).
        elapsed_s: wall time of the solve [s].
        algorithm: name of the algorithm.
        message: why it stopped when it did not converge.
        p_state, q_state: the droop units' active set at the solution (int8 per unit: -1 at
            the lower limit, 0 on the droop law, +1 at the upper limit); None: all on their
            laws.
        p_fix: P [pu] of the isochronous units holding f (NaN for the others).
        q_fix: Q [pu] of the voltage-holding units holding |V| (NaN for the others).
        secondary_signal: each island's secondary signal s_k [pu] (0 outside secondary
            control); the shifted set-points are ``model.with_secondary_signal(...)``.
        extra: algorithm-specific details.
    """

    V: np.ndarray
    f_island: np.ndarray
    converged: bool
    iterations: int
    max_mismatch_mva: float
    worst_bus: int
    history: pd.DataFrame
    elapsed_s: float
    algorithm: str
    message: str = ""
    extra: dict = field(default_factory=dict)
    p_state: np.ndarray | None = None
    q_state: np.ndarray | None = None
    p_fix: np.ndarray | None = None
    q_fix: np.ndarray | None = None
    secondary_signal: np.ndarray | None = None


def history_frame(rows: list[dict]) -> pd.DataFrame:
    """DataFrame of iteration records (index ``iteration``)."""
    frame = pd.DataFrame(rows)
    if len(frame):
        frame = frame.set_index("iteration")
    return frame


def history_row(
    iteration: int,
    f_island: np.ndarray,
    p_mw: np.ndarray,
    q_mvar: np.ndarray,
    droop_index: np.ndarray,
    max_mismatch_mva: float,
    **extra: object,
) -> dict:
    """One iteration record: island frequencies, each unit's P and Q, largest mismatch."""
    row = {"iteration": iteration}
    for k, f in enumerate(np.atleast_1d(f_island)):
        row[f"f_hz_{k}"] = float(f)
    for d, p, q in zip(droop_index, p_mw, q_mvar, strict=True):
        row[f"p_mw_{d}"] = float(p)
        row[f"q_mvar_{d}"] = float(q)
    row["max_mismatch_mva"] = float(max_mismatch_mva)
    row.update(extra)
    return row


def frame_of_arrays(arrays: list, columns: pd.Index, index: pd.Index) -> pd.DataFrame:
    """A DataFrame of (mixed-dtype) column arrays: pandas' own ``from_records`` builder, a
    third of the dict constructor's cost; the dict constructor where it is missing."""
    try:
        return pd.DataFrame._from_arrays(
            arrays, columns=columns, index=index, verify_integrity=False
        )
    except (AttributeError, TypeError):  # pragma: no cover - another pandas
        return pd.DataFrame(dict(zip(columns, arrays, strict=True)), index=index)
