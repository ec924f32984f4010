"""The solution object every algorithm returns (it never touches the net)."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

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


def history_names(n_island: int, droop_index: np.ndarray) -> tuple[str, ...]:
    """The value columns of an iteration record: f_hz_k per island, p_mw_d and q_mvar_d
    per unit, max_mismatch_mva (without ``iteration`` and extra columns)."""
    return _history_names(*_history_key(n_island, droop_index))


@lru_cache(maxsize=64)
def _history_names(n_island: int, droop_index: tuple) -> tuple[str, ...]:
    units = [name for d in droop_index for name in (f"p_mw_{d}", f"q_mvar_{d}")]
    return (*(f"f_hz_{k}" for k in range(n_island)), *units, "max_mismatch_mva")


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
    f_island = np.atleast_1d(f_island)
    names = history_names(len(f_island), droop_index)
    pq = np.column_stack([np.asarray(p_mw, float), np.asarray(q_mvar, float)]).ravel()
    values = [*f_island.astype(float).tolist(), *pq.tolist(), float(max_mismatch_mva)]
    row = {"iteration": iteration, **dict(zip(names, values, strict=True))}
    row.update(extra)
    return row


def numeric_history_frame(
    rows: list[np.ndarray], n_island: int, droop_index: np.ndarray
) -> pd.DataFrame:
    """:func:`history_frame` of the records ``[iteration, f..., p, q per unit...,
    max_mismatch_mva, limit_pass]`` (float arrays; the iterations 0, 1, ...): the same
    index, columns and dtypes (int64 ``iteration`` and ``limit_pass``, else float64)."""
    if not rows:
        return history_frame([])
    block = np.array(rows, dtype=np.float64).T
    columns = _history_columns(*_history_key(n_island, droop_index))
    arrays = [*block[1:-1], block[-1].astype(np.int64)]
    # copies: a frame's index name can be set in place, the cached objects must not change
    return frame_of_arrays(arrays, columns.copy(), _iteration_index(len(rows)).copy())


def _history_key(n_island: int, droop_index: np.ndarray) -> tuple:
    return int(n_island), tuple(np.asarray(droop_index).tolist())


@lru_cache(maxsize=64)
def _history_columns(n_island: int, droop_index: tuple) -> pd.Index:
    return pd.Index([*_history_names(n_island, droop_index), "limit_pass"])


@lru_cache(maxsize=256)
def _iteration_index(n: int) -> pd.Index:
    return pd.Index(np.arange(n, dtype=np.int64), name="iteration")


def frame_of_arrays(arrays: list, columns: pd.Index, index: pd.Index) -> pd.DataFrame:
    """A DataFrame of (mixed-dtype) column arrays: pandas' own ``from_records`` builder, a
    third of the dict constructor's cost; the dict constructor where it is missing."""
    try:
        return pd.DataFrame._from_arrays(
            arrays, columns=columns, index=index, verify_integrity=False
        )
    except (AttributeError, TypeError):  # pragma: no cover - another pandas
        return pd.DataFrame(dict(zip(columns, arrays, strict=True)), index=index)
