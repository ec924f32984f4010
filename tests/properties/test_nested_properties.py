"""The nested algorithm converges wherever Newton does and agrees with it (issue 10, item 4).

Two families of random islanded nets (tests/strategies.py): ``islanded_cases(nested=True)``
(LV feeders, radial or meshed, some behind a 20/0.4 kV transformer, limits, isochronous and
voltage-holding units, virtual impedances, ZIP, dependent and series R-L loads, secondary
control, one or two islands; only what the nested algorithm accepts) and
``mv_islanded_cases()`` (20 kV feeders with weak LV parts behind a 0.63 MVA transformer,
limits, dependent loads, one or two islands). Strict: a nested failure where Newton
converges fails the test. Examples per profile: :data:`EXAMPLES` (``"ci"``: 200 nets,
``"thorough"``: 1,000), more than the profile's default, hence marked slow.

A failing draw is reproduced by its seed: ``random_case(seed, nested=True, max_buses=20)``
or ``random_mv_case(seed)``.
"""

from __future__ import annotations

import copy
import os

import pytest
from helpers import assert_algorithms_agree, assert_reference, solve
from hypothesis import given, settings
from strategies import islanded_cases, mv_islanded_cases

pytestmark = pytest.mark.slow

#: (LV draws, MV draws) per hypothesis profile (conftest.py registers the profiles)
EXAMPLES = {"ci": (120, 80), "thorough": (600, 400)}
N_LV, N_MV = EXAMPLES.get(os.environ.get("HYPOTHESIS_PROFILE", "ci"), EXAMPLES["ci"])


@settings(max_examples=N_LV)
@given(islanded_cases(nested=True, max_buses=20))
def test_newton_and_nested_agree(case):
    net, options = case
    newton = solve(copy.deepcopy(net), **options)
    nested = solve(copy.deepcopy(net), algorithm="nested", **options)
    assert_algorithms_agree(newton, nested)
    assert_reference(nested, "nested", load_z_model=options.get("load_z_model", "admittance"))


@settings(max_examples=N_MV)
@given(mv_islanded_cases())
def test_newton_and_nested_agree_mv(case):
    """MV draws: nested against Newton only (the frozen pandapower re-solve of
    tests/helpers.py asks 1e-12 MVA, below the rounding of short 20 kV lines' admittances;
    Newton's own solution fails it on about one MV draw in ten)."""
    net, options = case
    newton = solve(copy.deepcopy(net), **options)
    nested = solve(copy.deepcopy(net), algorithm="nested", **options)
    assert nested.converged
    assert_algorithms_agree(newton, nested)
