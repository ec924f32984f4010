"""Immutability for the model's parts: frozen dataclasses whose numpy arrays are read-only."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from scipy.sparse import spmatrix


def freeze_array(value: object) -> object:
    """Make ``value`` read-only in place where it is an array or a sparse matrix."""
    if isinstance(value, np.ndarray):
        value.flags.writeable = False
    elif isinstance(value, spmatrix):
        for part in ("data", "indices", "indptr"):
            arr = getattr(value, part, None)
            if isinstance(arr, np.ndarray):
                arr.flags.writeable = False
    return value


@dataclass(frozen=True, eq=False)
class Part:
    """Base of the model's parts: attribute assignment raises ``FrozenInstanceError`` and
    every array field is read-only once the part is built."""

    def __post_init__(self) -> None:
        for f in fields(self):
            freeze_array(getattr(self, f.name))
