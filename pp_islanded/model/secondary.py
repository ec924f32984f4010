"""Secondary frequency control: its configuration and the balances it needs.

In an island k with a target f_t,k the units follow the shifted law
P_d = clip(p_ref0_d + alpha_d s_k + (f_ref_d - f_k)/mp_d, p_lo_d, p_hi_d), alpha_d =
w_d / sum_island(w) (w = ``participation``, NaN: 1/mp_hz_per_mw, 0: no part), and s_k [pu]
holds f_k = f_t,k (steady state of an integral controller). The signal s_k is solver
state: a model with shifted set-points is :meth:`IslandModel.with_secondary_signal`. An
island with an isochronous unit already holds f (s_k stays 0), so does a grid-connected one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from pp_islanded.model.balance import Law, solve_clipped_sum
from pp_islanded.model.frozen import Part
from pp_islanded.model.units import Units, per_step
from pp_islanded.validate.islands import check_participation, check_secondary_targets


@dataclass(frozen=True, eq=False)
class Secondary(Part):
    """Configuration of secondary frequency control (all off when ``any`` is False).

    Attributes:
        f_target: target [Hz] per island (NaN: no secondary control).
        island: per island, True where s_k is solved for (a target, no isochronous unit,
            not grid-connected).
        alpha: normalised participation per unit (0 outside those islands).
        p_ref0: the units' table set-points [pu], which the signal shifts.
        any: whether any island is under secondary control.
    """

    f_target: np.ndarray
    island: np.ndarray
    alpha: np.ndarray
    p_ref0: np.ndarray
    any: bool

    def signal(self, s_island: ArrayLike) -> np.ndarray:
        """The signals s_k [pu] that apply: 0 outside :attr:`island` (per island, or
        islands x S)."""
        s = np.asarray(s_island, dtype=float)
        return np.where(per_step(self.island, s), s, 0.0)

    def shifted_p_ref(self, units: Units, s_island: ArrayLike) -> np.ndarray:
        """p_ref0_d + alpha_d s_k [pu] of each unit for the signals ``s_island`` (per
        island, or islands x S: then units x S; ``p_ref0`` may carry the step axis too)."""
        s = self.signal(s_island)
        if not len(s):
            return self.p_ref0
        shift = s[units.island]
        return per_step(self.p_ref0, shift) + per_step(self.alpha, shift) * shift

    def balance(self, units: Units, p_demand: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signals s_k [pu] that balance ``p_demand`` [pu] at f_k = f_t,k, per island:
        sum_d clip(p_ref0_d + alpha_d s + (f_ref_d - f_t)/mp_d, p_lo_d, p_hi_d) = p_demand.

        Returns:
            (s per island, restorable per island): where the participants' limits cannot
            cover the demand at f_t, s is the edge at which the last participant reaches
            its limit and restorable is False (False, s = 0 outside secondary islands).
        """
        lim = units.limits
        part = (self.alpha > 0) & self.island[units.island]
        a = self.p_ref0 + (units.f_ref - self.f_target[units.island]) * units.inv_mp
        target = np.asarray(p_demand, dtype=float).copy()
        for k in np.flatnonzero(self.island):  # the non-participants' P at f_t
            rest = (units.island == k) & ~part
            target[k] -= np.clip(a[rest], lim.p_lo[rest], lim.p_hi[rest]).sum()
        # P_d = a_d + alpha_d s: the clipped sum's law with x = -s, x0 = 0, k = alpha
        zero = np.zeros(len(a))
        law = Law(a, zero, self.alpha, lim.p_lo, lim.p_hi, units.island, part, anchor="right")
        x, shortfall = solve_clipped_sum(law, target)
        s = np.where(self.island, -x, 0.0)
        return s, self.island & (shortfall == 0)

    def holding(self, units: Units, p_state: np.ndarray) -> np.ndarray:
        """Islands whose f is held at the target (bool per island; islands x S for a
        ``p_state`` of units x S): secondary islands with at least one participating unit
        on its P law (``p_state == 0``)."""
        on = per_step(self.alpha > 0, p_state) & (p_state == 0)
        n = len(self.island)
        if on.ndim == 1:
            return self.island & (np.bincount(units.island, weights=on, minlength=n) > 0)
        count = np.zeros((n, *on.shape[1:]))  # islands x S
        np.add.at(count, units.island, on)
        return per_step(self.island, count) & (count > 0)

    def unit_shift(self, units: Units, p: np.ndarray, f_island: np.ndarray) -> np.ndarray:
        """Shift [pu] of each unit's output at injections ``p`` [pu] and island
        frequencies [Hz]: P_d - clip(p_ref0_d + (f_ref_d - f_k)/mp_d, p_lo_d, p_hi_d) for
        participants (alpha_d s_k on the law, what its limit leaves at a limit), else 0."""
        f_d = np.asarray(f_island, dtype=float)[units.island]
        primary = np.clip(
            self.p_ref0 + (units.f_ref - f_d) * units.inv_mp, units.limits.p_lo, units.limits.p_hi
        )
        return np.where(self.alpha > 0, p - primary, 0.0)


def build_secondary(
    units: Units,
    grid: np.ndarray,
    base_mva: float,
    f_target: ArrayLike | None = None,
    participation: ArrayLike | None = None,
) -> Secondary:
    """The :class:`Secondary` configuration; ``f_target`` [Hz] per island (None or NaN:
    off), ``participation`` per unit (NaN: 1/mp_hz_per_mw). Checks the targets against the
    isochronous units and that every controlled island has a participant."""
    ni, nd = len(grid), len(units.bus)
    target = np.full(ni, np.nan) if f_target is None else np.asarray(f_target, dtype=float)
    w = np.full(nd, np.nan) if participation is None else np.asarray(participation, float)
    check_secondary_targets(units.index, units.f_ref, units.island_iso, grid, target)
    island = np.isfinite(target) & ~(units.island_iso >= 0) & ~grid
    w = np.where(np.isfinite(w), w, units.inv_mp * base_mva)
    w = np.where(island[units.island], w, 0.0)
    total = np.bincount(units.island, weights=w, minlength=ni)
    check_participation(units.index, units.island, island, total)
    with np.errstate(divide="ignore", invalid="ignore"):
        alpha = np.where(w > 0, w / total[units.island], 0.0)
    return Secondary(
        f_target=target.copy(),
        island=island,
        alpha=alpha,
        p_ref0=np.array(units.p_ref),
        any=bool(island.any()),
    )
