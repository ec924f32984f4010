"""The one place where the nested method shifts the model's set-points (secondary control).

The model is immutable: a shifted model is a new model sharing every unchanged part
(:meth:`~pp_islanded.model.IslandModel.with_secondary_signal`). The loops only ever call
:func:`shifted_model` and use the model it returns.
"""

from __future__ import annotations

import numpy as np

from pp_islanded.model import IslandModel


def shifted_model(model: IslandModel, s_island: np.ndarray) -> IslandModel:
    """The model with the islands' secondary signals ``s_island`` [pu] applied.

    Args:
        model: the island model (shifted or not: the shift is taken from the table's p_ref).
        s_island: secondary signal s_k per island [pu] (ignored outside secondary islands).

    Returns:
        A new model whose ``units.p_ref`` is p_ref0 + alpha_d s_k.
    """
    return model.with_secondary_signal(s_island)
