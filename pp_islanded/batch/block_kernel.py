"""The numba kernel of the block residual: bus powers of many steps in one pass.

:func:`bus_powers` computes, for every step, the complex bus powers V conj(Y(f) V) [pu]
(branch admittances at the step's island frequency with the frequency laws of
:meth:`pp_islanded.model.Network.branch_admittances`, bus shunts with theirs) and, on
request, the branch end flows, looping over branches outside and steps inside (the
arrays are C-ordered, bus x step). Each branch current is formed from V_f / tap - V_t
computed from the polar state, so its rounding is that of the flow, not of |Y| |V|
(``docs/time-series.md``, "Rounding"). It covers every branch but transformers converted as
a T circuit (those nets take the NumPy path of
:class:`~pp_islanded.batch.block_model.BlockModel`). numba is a dependency; where it is
missing anyway :data:`AVAILABLE` is False and the NumPy path is used.
"""

from __future__ import annotations

import numpy as np

from pp_islanded._numba import AVAILABLE, njit

__all__ = ["AVAILABLE", "bus_powers"]


#: below this angle [rad], e^(jd) - 1 is summed as its series (eight terms: exact to
#: rounding), above it taken from sin and cos
SERIES_MAX = 0.05


#: the series' coefficients: 1/2, 1/24, 1/720, 1/40320, 1/3628800 of 1 - cos and 1, 1/6,
#: 1/120, 1/5040, 1/362880 of sin (multiplications: a division costs a dozen)
_C2, _C4, _C6, _C8, _C10 = 1 / 2, 1 / 24, 1 / 720, 1 / 40320, 1 / 3628800
_S3, _S5, _S7, _S9 = 1 / 6, 1 / 120, 1 / 5040, 1 / 362880


@njit(cache=True)
def rotation_minus_one(d):  # pragma: no cover - compiled
    """(cos d - 1, sin d) without cancellation: by their series for |d| <
    :data:`SERIES_MAX` (a libm call costs ten times more), else -2 sin^2(d/2) and sin d."""
    if abs(d) < SERIES_MAX:
        d2 = d * d
        re = -d2 * (_C2 - d2 * (_C4 - d2 * (_C6 - d2 * (_C8 - d2 * _C10))))
        im = d * (1.0 - d2 * (_S3 - d2 * (_S5 - d2 * (_S7 - d2 * _S9))))
        return re, im
    h = np.sin(0.5 * d)
    return -2.0 * h * h, np.sin(d)


@njit(cache=True)
def _inverse(re, im):  # pragma: no cover - compiled
    """1 / (re + j im) for finite, nonzero impedances (no scaling: one real division)."""
    k = 1.0 / (re * re + im * im)
    return complex(re * k, -im * k)


@njit(cache=True)
def bus_powers(
    vm,
    va,
    k_isl,
    f_bus,
    t_bus,
    br_island,
    r,
    x,
    r_t,
    x_t,
    g_f,
    b_f,
    g_t,
    b_t,
    law,
    tap,
    gs,
    bs_fixed,
    bs_cap,
    bs_ind,
    bus_island,
    flows,
):  # pragma: no cover - compiled
    """V conj(Y(f) V) per bus and step [pu] and (``flows``) the branch end powers.

    ``k_isl``: f / f_nom per island and step; ``law``: per branch the sign flags of its
    frequency laws (x, x_t grow with f; b_f, b_t grow with f), 1 or 0.
    """
    nb, S = vm.shape
    nbr = len(f_bus)
    same_t = (r == r_t) & (x == x_t)
    i_isl = 1.0 / k_isl
    E = np.empty((nb, S), dtype=np.complex128)  # e^(j va); V = vm E
    for i in range(nb):
        for s in range(S):
            E[i, s] = np.cos(va[i, s]) + 1j * np.sin(va[i, s])
    current = np.zeros((nb, S), dtype=np.complex128)
    n_fl = nbr if flows else 0
    s_from = np.empty((n_fl, S), dtype=np.complex128)
    s_to = np.empty((n_fl, S), dtype=np.complex128)
    for b in range(nbr):
        fb, tb, isl = f_bus[b], t_bus[b], br_island[b]
        t = tap[b]
        i_ta, phi = 1.0 / abs(t), np.angle(t)
        i_ct = 1.0 / np.conj(t)
        i_tap2 = i_ta * i_ta
        for s in range(S):
            k = k_isl[isl, s]
            ik = i_isl[isl, s]
            kx = k if law[b, 0] else ik
            kxt = k if law[b, 1] else ik
            kbf = k if law[b, 2] else ik
            kbt = k if law[b, 3] else ik
            y_sf = _inverse(r[b], x[b] * kx)
            y_st = y_sf if same_t[b] and kxt == kx else _inverse(r_t[b], x_t[b] * kxt)
            sh_f = 0.5 * (g_f[b] + 1j * b_f[b] * kbf)
            sh_t = 0.5 * (g_t[b] + 1j * b_t[b] * kbt)
            et = E[tb, s]
            vf = vm[fb, s] * E[fb, s]
            vt = vm[tb, s] * et
            # V_f / tap - V_t from the polar state (no cancellation of rounded phasors)
            re, im = rotation_minus_one(va[fb, s] - phi - va[tb, s])
            m = vm[fb, s] * i_ta
            dv = et * ((m - vm[tb, s]) + m * re + 1j * m * im)
            i_f = y_sf * i_ct * dv + sh_f * i_tap2 * vf
            i_t = -y_st * dv + sh_t * vt
            current[fb, s] += i_f
            current[tb, s] += i_t
            if flows:
                s_from[b, s] = vf * np.conj(i_f)
                s_to[b, s] = vt * np.conj(i_t)
    out = np.empty((nb, S), dtype=np.complex128)
    for i in range(nb):
        isl = bus_island[i]
        for s in range(S):
            k = k_isl[isl, s]
            y = gs[i] + 1j * (bs_fixed[i] + bs_cap[i] * k + bs_ind[i] * i_isl[isl, s])
            v = vm[i, s] * E[i, s]
            out[i, s] = v * np.conj(current[i, s] + y * v)
    return out, s_from, s_to
