"""The nested algorithm against Newton on random islanded nets (tests/strategies.py with
``nested=True``: only what the nested algorithm accepts). Strict: a nested failure where
Newton converges is a test failure. Slow (nested solves take seconds), so ``-m "not slow"``
skips this file; CI runs it. ``max_examples`` from the hypothesis profile (conftest.py).

A failing draw is reproduced by its seed: ``random_case(seed, nested=True, max_buses=20)``.
"""

from __future__ import annotations

import copy

import pytest
from helpers import assert_algorithms_agree, assert_reference, solve
from hypothesis import given
from strategies import islanded_cases

pytestmark = pytest.mark.slow


@given(islanded_cases(nested=True, max_buses=20))
def test_newton_and_nested_agree(case):
    net, options = case
    newton = solve(copy.deepcopy(net), **options)
    nested = solve(copy.deepcopy(net), algorithm="nested", **options)
    assert_algorithms_agree(newton, nested)
    assert_reference(nested, "nested", load_z_model=options.get("load_z_model", "admittance"))
