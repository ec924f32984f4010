"""The numba kernel of Y_bus(f) and dY_bus/df: branch and shunt admittances at the island
frequencies summed into Y_bus's stored entries in one pass.

:func:`ybus_values` computes what :meth:`pp_islanded.model.Network.branch_admittances`
and :meth:`~pp_islanded.model.Network.bus_shunts` compute (the same laws, T circuits
included) and sums them into Y_bus's data in the order of the NumPy assembly; on a small
net it replaces some fifty array operations. numba is a dependency; where it is
missing anyway :data:`AVAILABLE` is False and the NumPy path is used.
"""

from __future__ import annotations

import numpy as np

from pp_islanded._numba import AVAILABLE, njit

__all__ = ["AVAILABLE", "ybus_values"]


@njit(cache=True)
def _factors(value, k, fn):  # pragma: no cover - compiled
    """frequency_factor and its derivative of one reactance or susceptance."""
    if value >= 0:
        return k, 1.0 / fn
    return 1.0 / k, -1.0 / (k * k * fn)


@njit(cache=True)
def _t_circuit(r, x, g, b, rr, xr, k, fn):  # pragma: no cover - compiled
    """The exact pi of a T circuit at f (series, from and to shunts) and d/df."""
    za = r * rr + 1j * x * xr * k
    zb = r * (1 - rr) + 1j * x * (1 - xr) * k
    ym = g + 1j * b / k
    ya, yb = 1.0 / za, 1.0 / zb
    s = ya + yb + ym
    ys, sa, sb = ya * yb / s, ya * ym / s, yb * ym / s
    dya = -ya * ya * 1j * x * xr / fn
    dyb = -yb * yb * 1j * x * (1 - xr) / fn
    dym = -1j * b / (k * k * fn)
    ds = dya + dyb + dym
    dys = (dya * yb + ya * dyb - ys * ds) / s
    dsa = (dya * ym + ya * dym - sa * ds) / s
    dsb = (dyb * ym + yb * dym - sb * ds) / s
    return ys, sa, sb, dys, dsa, dsb


@njit(cache=True)
def ybus_values(
    k_br,
    k_bus,
    r,
    x,
    r_t,
    x_t,
    g_f,
    b_f,
    g_t,
    b_t,
    is_trafo,
    t_model,
    r_ratio,
    x_ratio,
    tap,
    gs,
    bs_fixed,
    bs_cap,
    bs_ind,
    inverse,
    nnz,
    fn,
):  # pragma: no cover - compiled
    """Y_bus's and dY_bus/df's data [pu, pu/Hz] (``k_br``, ``k_bus``: f / f_nom of each
    branch and bus; ``inverse``: the stored entry of each (Yff, Yft, Ytf, Ytt, shunt)
    value, :class:`~pp_islanded.model.Network`'s ``y_inverse``)."""
    nbr, nb = len(r), len(gs)
    y = np.empty((4, nbr), np.complex128)
    dy = np.empty((4, nbr), np.complex128)
    for i in range(nbr):
        k = k_br[i]
        if is_trafo[i]:  # leakage X ~ f, magnetising B ~ 1/f
            kxf, dkxf = k, 1.0 / fn
            kxt, dkxt = k, 1.0 / fn
            kbf, dkbf = 1.0 / k, -1.0 / (k * k * fn)
            kbt, dkbt = kbf, dkbf
        else:
            kxf, dkxf = _factors(x[i], k, fn)
            kxt, dkxt = _factors(x_t[i], k, fn)
            kbf, dkbf = _factors(b_f[i], k, fn)
            kbt, dkbt = _factors(b_t[i], k, fn)
        ysf = 1.0 / (r[i] + 1j * x[i] * kxf)
        yst = 1.0 / (r_t[i] + 1j * x_t[i] * kxt)
        shf = (g_f[i] + 1j * b_f[i] * kbf) / 2
        sht = (g_t[i] + 1j * b_t[i] * kbt) / 2
        dysf = -1j * x[i] * dkxf * ysf * ysf
        dyst = -1j * x_t[i] * dkxt * yst * yst
        dshf = 1j * b_f[i] * dkbf / 2
        dsht = 1j * b_t[i] * dkbt / 2
        if t_model[i]:
            ysf, shf, sht, dysf, dshf, dsht = _t_circuit(
                r[i], x[i], g_f[i], b_f[i], r_ratio[i], x_ratio[i], k, fn
            )
            yst, dyst = ysf, dysf
        t = tap[i]
        tap2 = (t * np.conj(t)).real
        y[0, i], y[1, i] = (ysf + shf) / tap2, -ysf / np.conj(t)
        y[2, i], y[3, i] = -yst / t, yst + sht
        dy[0, i], dy[1, i] = (dysf + dshf) / tap2, -dysf / np.conj(t)
        dy[2, i], dy[3, i] = -dyst / t, dyst + dsht
    data = np.zeros(nnz, np.complex128)
    ddata = np.zeros(nnz, np.complex128)
    for j in range(4):
        for i in range(nbr):
            pos = inverse[j * nbr + i]
            data[pos] += y[j, i]
            ddata[pos] += dy[j, i]
    for b in range(nb):
        k = k_bus[b]
        pos = inverse[4 * nbr + b]
        data[pos] += gs[b] + 1j * (bs_fixed[b] + bs_cap[b] * k + bs_ind[b] / k)
        ddata[pos] += 1j * (bs_cap[b] - bs_ind[b] / (k * k)) / fn
    return data, ddata
