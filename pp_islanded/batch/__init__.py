"""Batch calculation: many time steps of injections and set-points on one net.

:func:`run_batch` (profiles in, OutputWriter-like DataFrames out; serial or on Dask),
:func:`profiles_from_controllers` (a pandapower ConstControl/DFData setup as profiles),
:func:`fingerprint` (topology vs injections of a net, for the recycle path). The per-step
solve goes through one seam, :class:`StepSolver`; chunks of steps go through
the block path beside it (:mod:`pp_islanded.batch.block`, a chord Newton method over many
steps at once).
"""

from pp_islanded.batch.core import run_batch
from pp_islanded.batch.profiles import PROFILE_KEYS, profiles_from_controllers
from pp_islanded.batch.solver import DEFAULT_OUTPUT, StepSolver
from pp_islanded.engine.fingerprint import (
    INJECTION_COLUMNS,
    Fingerprint,
    fingerprint,
    only_injections_changed,
)

__all__ = [
    "DEFAULT_OUTPUT",
    "Fingerprint",
    "INJECTION_COLUMNS",
    "PROFILE_KEYS",
    "StepSolver",
    "fingerprint",
    "only_injections_changed",
    "profiles_from_controllers",
    "run_batch",
]
