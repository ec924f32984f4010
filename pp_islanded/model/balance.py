"""Balance: the one clipped-sum solver and the island balances built on it.

Every balance of the droop units is sum_d clip(a_d + b_d x, lo_d, hi_d) = D per island
(:func:`solve_clipped_sum`, exact: the left side is piecewise linear and non-decreasing):
the P-f balance of the start and of the nested P loop (x = -f, a = p_ref + f_ref/mp, b =
1/mp; :func:`balance_frequency`), the feasibility check before iterating and the secondary
signal s_k at the target frequency (x = s_k, b = alpha; :func:`secondary_balance`). An
isochronous unit (mp = 0, the limit mp -> 0 of its law: a step from p_hi below f_ref to p_lo
above) holds f = f_ref and takes the rest where that lies within its limits; otherwise it
holds the limit it exceeds and the drooping units balance the rest.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pp_islanded.model.units import Units


@dataclass(frozen=True, eq=False)
class Law:
    """Terms clip(c_d + k_d (x0_d - x), lo_d, hi_d) (k_d > 0: non-increasing in x) summed
    per group (``group``; ``take``: the terms that count).

    ``m`` = 1/k where it is known exactly (the droop gain mp itself), None: divide by k.
    ``anchor``: the end of the bracketing segment the interpolation starts from ("left":
    the smaller x, "right"). Both are rounding choices of a balance in which some term
    meets a bound (where none does, the root of the unbounded sum is the answer).
    """

    c: np.ndarray
    x0: np.ndarray
    k: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    group: np.ndarray
    take: np.ndarray
    m: np.ndarray | None = None
    anchor: str = "left"


def clipped_sum(law: Law, x: np.ndarray, group: np.ndarray) -> np.ndarray:
    """sum over the terms of group[i] of clip(c + k (x0 - x[i]), lo, hi), per i."""
    val = np.clip(law.c + (law.x0 - x[:, None]) * law.k, law.lo, law.hi)
    take = (law.group == group[:, None]) & law.take
    return np.where(take, val, 0.0).sum(axis=1)


def solve_clipped_sum(law: Law, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """x per group with sum_d clip(c_d + k_d (x0_d - x), lo_d, hi_d) = target, exactly.

    The sum is continuous, non-increasing and piecewise linear in x with breakpoints where
    a term meets a bound; the root lies on the segment between the last breakpoint whose
    sum is at or above the target and the first at or below (a flat stretch: its largest
    x; where no term meets a bound at the root of the unbounded sum, that root itself).
    Returns (x, shortfall): shortfall = target - sum hi > 0 where the target lies
    beyond the terms' range (x: the breakpoint at which the last term reaches hi), target -
    sum lo < 0 below it (likewise lo), else 0. A group without terms gives NaN or inf.
    """
    n = len(target)
    grp, take = law.group, law.take
    w = take.astype(float)
    num = np.bincount(grp, weights=w * (law.c + law.x0 * law.k), minlength=n)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_free = (num - target) / np.bincount(grp, weights=w * law.k, minlength=n)
    sum_hi = np.bincount(grp, weights=np.where(take, law.hi, 0.0), minlength=n)
    sum_lo = np.bincount(grp, weights=np.where(take, law.lo, 0.0), minlength=n)
    shortfall = np.where(
        target > sum_hi, target - sum_hi, np.where(target < sum_lo, target - sum_lo, 0.0)
    )
    if not np.isfinite(law.lo[take]).any() and not np.isfinite(law.hi[take]).any():
        return x_free, shortfall
    if np.isfinite(x_free).all():  # every term strictly inside its bounds: x_free is it
        val = law.c + (law.x0 - x_free[grp]) * law.k
        if np.all(~take | ((val > law.lo) & (val < law.hi))):
            return x_free, shortfall
    x_hi, x_lo = _breakpoints(law)
    x = _bracket(law, target, x_hi, x_lo, x_free)
    sat_hi = np.full(n, np.inf)
    sat_lo = np.full(n, -np.inf)
    np.minimum.at(sat_hi, grp, x_hi)
    np.maximum.at(sat_lo, grp, x_lo)
    return np.where(shortfall > 0, sat_hi, np.where(shortfall < 0, sat_lo, x)), shortfall


def _breakpoints(law: Law) -> tuple[np.ndarray, np.ndarray]:
    """x at which each term reaches hi and lo (+inf / -inf: never, or not taken)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        if law.m is not None:
            x_hi = law.x0 - law.m * (law.hi - law.c)
            x_lo = law.x0 - law.m * (law.lo - law.c)
        else:
            x_hi = law.x0 - (law.hi - law.c) / law.k
            x_lo = law.x0 - (law.lo - law.c) / law.k
    return np.where(law.take, x_hi, np.inf), np.where(law.take, x_lo, -np.inf)


def _bracket(law: Law, target, x_hi, x_lo, x_free) -> np.ndarray:
    """x on the segment between the breakpoints that bracket the target (extrapolated by
    the terms without that bound beyond the outermost breakpoint)."""
    n = len(target)
    grp = law.group
    bp = np.concatenate([x_hi, x_lo])
    bp_grp = np.concatenate([grp, grp])
    keep = np.isfinite(bp)
    bp, bp_grp = bp[keep], bp_grp[keep]
    g_bp = clipped_sum(law, bp, bp_grp)
    above = g_bp >= target[bp_grp]
    below = g_bp <= target[bp_grp]
    left = np.full(n, -np.inf)
    right = np.full(n, np.inf)
    np.maximum.at(left, bp_grp[above], bp[above])
    np.minimum.at(right, bp_grp[below], bp[below])
    fl, fr = np.isfinite(left), np.isfinite(right)
    groups = np.arange(n)
    g_left = clipped_sum(law, np.where(fl, left, 0.0), groups)
    g_right = clipped_sum(law, np.where(fr, right, 0.0), groups)
    w = law.take.astype(float)
    s_left = np.bincount(grp, weights=np.where(np.isinf(law.hi), w * law.k, 0.0), minlength=n)
    s_right = np.bincount(grp, weights=np.where(np.isinf(law.lo), w * law.k, 0.0), minlength=n)
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = g_left - g_right
        if law.anchor == "right":
            step = right - (target - g_right) / denom * (right - left)
        else:
            step = left + (g_left - target) / denom * (right - left)
        inner = np.where(denom > 0, step, left)
        return np.where(
            fl & fr,
            inner,
            np.where(
                fr,
                right - (target - g_right) / s_left,
                np.where(fl, left + (g_left - target) / s_right, x_free),
            ),
        )


def p_law(units: Units, droop: np.ndarray) -> Law:
    """The units' P-f laws P_d = p_ref_d + (f_ref_d - f)/mp_d over the units ``droop``."""
    lim = units.limits
    return Law(
        c=units.p_ref,
        x0=units.f_ref,
        k=units.inv_mp,
        lo=lim.p_lo,
        hi=lim.p_hi,
        group=units.island,
        take=droop,
        m=units.mp,
    )


def balance_frequency(
    units: Units, grid: np.ndarray, f_nom: float, p_demand: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Island frequencies [Hz] at which the limited units supply ``p_demand`` [pu].

    Returns:
        (f, shortfall [pu], p_fix [pu] per unit): shortfall = demand - sum p_hi > 0 where the
        demand exceeds the units' limits, demand - sum p_lo < 0 below them, else 0 (there f
        is the frequency at which every unit has just reached that limit); p_fix the P of
        each isochronous unit that holds f (NaN elsewhere). A grid-connected island runs at
        f_nom and its slack balances any demand.
    """
    demand = np.asarray(p_demand, dtype=float)
    ni = len(grid)
    p_fix = np.full(len(units.bus), np.nan)
    droop = ~units.iso & ~units.base_load  # mp > 0 (base-load units: grid islands)
    law = p_law(units, droop)
    if not units.iso.any():
        f, shortfall = solve_clipped_sum(law, demand)
        return _grid_frequency(grid, f_nom, f, shortfall) + (p_fix,)
    lim = units.limits
    has = units.island_iso >= 0
    u = np.where(has, units.island_iso, 0)
    f_ref = np.where(has, units.f_ref[u], np.nan)
    rest = demand - clipped_sum(law, np.where(has, f_ref, 0.0), np.arange(ni))
    lo, hi = lim.p_lo[u], lim.p_hi[u]
    holds = has & (rest >= lo) & (rest <= hi)
    fixed = np.where(has & (rest > hi), hi, np.where(has & (rest < lo), lo, 0.0))
    f, shortfall = solve_clipped_sum(law, demand - np.where(holds, 0.0, fixed))
    f = np.where(holds, f_ref, f)
    shortfall = np.where(holds, 0.0, shortfall)
    # an island whose only unit is a limited isochronous one: f undefined, report f_ref
    f = np.where(has & ~np.isfinite(f), f_ref, f)
    p_fix[u[holds]] = rest[holds]
    return _grid_frequency(grid, f_nom, f, shortfall) + (p_fix,)


def _grid_frequency(grid: np.ndarray, f_nom: float, f: np.ndarray, shortfall: np.ndarray):
    """A grid-connected island runs at net.f_hz and its slack balances any demand."""
    if not grid.any():
        return f, shortfall
    return (np.where(grid, f_nom, f), np.where(grid, 0.0, shortfall))
