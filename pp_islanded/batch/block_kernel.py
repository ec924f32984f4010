"""The numba kernel of the block residual: bus powers of many steps in one pass.

:func:`bus_powers` computes, for every step, the complex bus powers V conj(Y(f) V) [pu]
(branch admittances at the step's island frequency with the frequency laws of
:meth:`pp_islanded.model.Network.branch_admittances`, bus shunts with theirs) and, on
request, the branch end flows, looping over branches outside and steps inside (the
arrays are C-ordered, bus x step). It covers every branch but transformers converted as
a T circuit (those nets take the NumPy path of
:class:`~pp_islanded.batch.block_model.BlockModel`). numba is optional (the ``[numba]``
extra): :data:`AVAILABLE` is False without it and the NumPy path is used.
"""

from __future__ import annotations

import numpy as np

from pp_islanded._numba import AVAILABLE, njit

__all__ = ["AVAILABLE", "bus_powers"]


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
    V = np.empty((nb, S), dtype=np.complex128)
    for i in range(nb):
        for s in range(S):
            V[i, s] = vm[i, s] * (np.cos(va[i, s]) + 1j * np.sin(va[i, s]))
    current = np.zeros((nb, S), dtype=np.complex128)
    n_fl = nbr if flows else 0
    s_from = np.empty((n_fl, S), dtype=np.complex128)
    s_to = np.empty((n_fl, S), dtype=np.complex128)
    for b in range(nbr):
        fb, tb, isl = f_bus[b], t_bus[b], br_island[b]
        t = tap[b]
        tap2 = (t * np.conj(t)).real
        ct = np.conj(t)
        for s in range(S):
            k = k_isl[isl, s]
            ik = 1.0 / k
            kx = k if law[b, 0] else ik
            kxt = k if law[b, 1] else ik
            kbf = k if law[b, 2] else ik
            kbt = k if law[b, 3] else ik
            y_sf = 1.0 / (r[b] + 1j * x[b] * kx)
            y_st = 1.0 / (r_t[b] + 1j * x_t[b] * kxt)
            sh_f = 0.5 * (g_f[b] + 1j * b_f[b] * kbf)
            sh_t = 0.5 * (g_t[b] + 1j * b_t[b] * kbt)
            vf = V[fb, s]
            vt = V[tb, s]
            i_f = (y_sf + sh_f) / tap2 * vf - y_sf / ct * vt
            i_t = -y_st / t * vf + (y_st + sh_t) * vt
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
            y = gs[i] + 1j * (bs_fixed[i] + bs_cap[i] * k + bs_ind[i] / k)
            c = current[i, s] + y * V[i, s]
            out[i, s] = V[i, s] * np.conj(c)
    return out, s_from, s_to
