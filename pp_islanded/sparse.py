"""Small sparse matrices at low cost: a new matrix from a template's index arrays and new
values, without scipy's format check (the template was checked once when it was built),
the csr matrix-vector product without scipy's operator overhead, and sums of rows per
group with a trailing step axis."""

from __future__ import annotations

import numpy as np
from scipy.sparse import csc_matrix, csr_matrix

from pp_islanded._numba import AVAILABLE, njit


def with_data(template: csr_matrix | csc_matrix, data: np.ndarray) -> csr_matrix | csc_matrix:
    """A matrix of ``template``'s class, shape and index arrays (shared) holding ``data``.

    ``data`` must have one value per stored entry of the template, in its order, and the
    template's dtype. scipy's constructor checks the format on every call (about as long
    as the solve of a small net's Newton step); the structure here is the template's.
    """
    m = object.__new__(type(template))
    m.__dict__.update(template.__dict__)
    m.data = data
    return m


@njit(cache=True)
def _csr_matvec(data, indices, indptr, x, out):  # pragma: no cover - compiled
    for i in range(len(indptr) - 1):
        acc = out[i]
        for j in range(indptr[i], indptr[i + 1]):
            acc += data[j] * x[indices[j]]
        out[i] = acc
    return out


def matvec(m: csr_matrix, x: np.ndarray) -> np.ndarray:
    """``m @ x`` of a csr matrix and a vector (numba where installed: scipy's operator
    costs more than the product on a small net's matrices)."""
    if AVAILABLE and m.format == "csr" and x.ndim == 1 and x.dtype.kind in "fc":
        out = np.zeros(m.shape[0], np.result_type(m.dtype, x.dtype))
        return _csr_matvec(m.data, m.indices, m.indptr, x, out)
    return m @ x


def group_sum(group: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """Sums of the rows of real ``values`` per ``group`` (``np.bincount(group, values,
    minlength=n)``); ``values`` rows x S (a trailing step axis) give n x S, each step's
    column summed in the order of the rows, as ``np.bincount`` of that column."""
    values = np.asarray(values, dtype=np.float64)
    if values.ndim == 1:
        return np.bincount(group, weights=values, minlength=n)
    S = values.shape[1]
    if S == 1:
        return np.bincount(group, weights=values[:, 0], minlength=n)[:, None]
    flat = (np.asarray(group, dtype=np.int64)[:, None] * S + np.arange(S)).ravel()
    return np.bincount(flat, weights=values.ravel(), minlength=n * S).reshape(n, S)
