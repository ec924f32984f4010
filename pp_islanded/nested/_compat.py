"""The one place where the nested method shifts the model's set-points (secondary control).

Today's :class:`~pp_islanded.model.IslandModel` carries the secondary signal itself
(``set_secondary`` rewrites ``p_ref``); the immutable model returns a new model with shifted
set-points instead. The loops only ever call :func:`shifted_model` and use the model it
returns, so swapping this body is all the new API needs.
"""

from __future__ import annotations

import numpy as np

from pp_islanded.model import IslandModel


def shifted_model(model: IslandModel, s_island: np.ndarray) -> IslandModel:
    """The model with the islands' secondary signals ``s_island`` [pu] applied.

    Args:
        model: the island model.
        s_island: secondary signal s_k per island [pu] (ignored outside secondary islands).

    Returns:
        The model whose ``p_ref`` is p_ref0 + alpha_d s_k (today: ``model`` itself, shifted).
    """
    model.set_secondary(s_island)
    return model
