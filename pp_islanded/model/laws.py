"""The frequency laws of reactances and susceptances (one rule for both algorithms)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike


def frequency_factor(value: ArrayLike, ratio: ArrayLike) -> np.ndarray:
    """Scaling factor of a reactance or susceptance with the frequency.

    ``value * frequency_factor(value, f/f_nom)`` is the value at f when ``value`` is given
    at f_nom: a positive reactance (inductor) or positive susceptance (capacitor) grows in
    proportion to f, a negative one (capacitor in series, inductor in shunt) in proportion to
    1/f.
    """
    return np.where(np.asarray(value) >= 0, ratio, 1.0 / ratio)


def frequency_factor_derivative(value: ArrayLike, ratio: ArrayLike, f_nom: float) -> np.ndarray:
    """d frequency_factor / df  [1/Hz]."""
    return np.where(np.asarray(value) >= 0, 1.0 / f_nom, -1.0 / (ratio * ratio * f_nom))
