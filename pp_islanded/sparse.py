"""Sparse matrices of a fixed structure: a new matrix from a template's index arrays and new
values, without scipy's format check (the template was checked once when it was built)."""

from __future__ import annotations

import numpy as np
from scipy.sparse import csc_matrix, csr_matrix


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
