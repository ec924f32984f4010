"""The engine: the pipeline of every solve (build -> solve -> write) and its cache.

:mod:`~pp_islanded.engine.build` (options, the frozen model of a validated net),
:mod:`~pp_islanded.engine.fingerprint` and :mod:`~pp_islanded.engine.cache` (what changed
since the model was built, its reuse) and :class:`Engine`, the one object that owns the
solves of a net: ``runpp_droop``, ``run_batch`` and the Dask workers go through it.
"""

from pp_islanded.engine.build import (
    build_island_model,
    build_model,
    default_options,
    merged_options,
)
from pp_islanded.engine.cache import KEY, Entry, warm_tolerance
from pp_islanded.engine.engine import Engine

__all__ = [
    "KEY",
    "Engine",
    "Entry",
    "build_island_model",
    "build_model",
    "default_options",
    "merged_options",
    "warm_tolerance",
]
