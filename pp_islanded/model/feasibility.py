"""Feasibility: fail fast where an island cannot be balanced within its units' limits.

Before iterating (the lossless balance, :func:`check_lossless_balance`) and whenever every
unit of an island would sit at a P limit (:func:`check_saturation`), an infeasible island
raises :class:`~pp_islanded.exceptions.IslandInfeasible` naming the island and the
shortfall in MW; :func:`q_saturation_note` explains a failure where every unit of an island
sits at a Q limit.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from pp_islanded.exceptions import island_infeasible

if TYPE_CHECKING:
    from pp_islanded.model.island import IslandModel


def check_lossless_balance(model: IslandModel, algorithm: str) -> None:
    """Fail fast, before iterating, where an island's lossless demand (loads at 1 pu)
    lies outside [sum p_min, sum p_max] of its units.

    Raises:
        IslandInfeasible: naming the first such island and the shortfall in MW.
    """
    if not model.units.limits.any:
        return
    demand = model.lossless_demand()
    f, shortfall = model.balance_frequency(demand)
    bad = np.flatnonzero(np.abs(shortfall) > 1e-12 * np.maximum(np.abs(demand), 1.0))
    if len(bad):
        k = int(bad[0])
        base = model.base_mva
        raise island_infeasible(
            k,
            demand[k] * base,
            (demand[k] - shortfall[k]) * base,
            lossless=True,
            algorithm=algorithm,
            iterations=0,
            f_hz=f,
        )


def check_saturation(
    model: IslandModel,
    p_state: np.ndarray,
    p: np.ndarray,
    *,
    algorithm: str,
    iterations: int,
    f_hz: ArrayLike,
) -> None:
    """Raise where every unit of an island sits at a P limit (none sets f).

    ``p`` [pu] are the injections of the state just solved, so their island sum is the
    load plus losses there; the shortfall is that minus the sum of the limits.

    Raises:
        IslandInfeasible: naming the first such island and the shortfall in MW.
    """
    ni = model.n_island
    free = np.bincount(model.units.island, weights=(p_state == 0), minlength=ni)
    bad = np.flatnonzero((free == 0) & ~model.topology.grid)  # a slack balances grid islands
    if not len(bad):
        return
    k = int(bad[0])
    lim = model.units.limits
    at = np.where(p_state > 0, lim.p_hi, lim.p_lo)
    unit = model.units.island == k
    base = model.base_mva
    raise island_infeasible(
        k,
        float(p[unit].sum()) * base,
        float(at[unit].sum()) * base,
        lossless=False,
        algorithm=algorithm,
        iterations=iterations,
        f_hz=f_hz,
    )


def q_saturation_note(model: IslandModel, q_state: np.ndarray, q: np.ndarray) -> str:
    """A sentence for a failure message when every unit of an island sits at a Q limit
    (nobody sets the voltage; the reactive demand may exceed the limits), else ""."""
    ni = model.n_island
    free = np.bincount(model.units.island, weights=(q_state == 0), minlength=ni)
    bad = np.flatnonzero((free == 0) & ~model.topology.grid)
    if not model.units.limits.any or not len(bad):
        return ""
    k = int(bad[0])
    total = float(q[model.units.island == k].sum()) * model.base_mva
    return (
        f"; every droop unit of island {k} sits at a reactive power limit (together "
        f"{total:.6g} MVAr), so none sets the voltage: the island's reactive demand "
        f"may exceed its units' Q limits"
    )
