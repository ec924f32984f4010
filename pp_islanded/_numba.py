"""numba (a dependency; an install without it still works): :data:`AVAILABLE` and
``njit``, which without numba returns the function unchanged (the kernels' callers then
take their NumPy paths)."""

from __future__ import annotations

try:
    from numba import njit

    AVAILABLE = True
except ImportError:  # pragma: no cover - numba missing
    AVAILABLE = False

    def njit(*args, **kwargs):
        def wrap(func):
            return func

        return wrap


__all__ = ["AVAILABLE", "njit"]
