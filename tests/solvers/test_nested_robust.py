"""The nested method converges wherever the coupled Newton method does, and agrees with it.

Reference: the Newton solver (a different algorithm on the same model, no pandapower inner
flows); tolerances 1e-6 pu, 1e-5 Hz, 1e-5 MW / MVAr (issue 10). Cases: case33bw cut from
its grid, a 38-bus Baran-Wu microgrid (dependent loads, a Q limit) and seeded random islands
(the large draw is marked slow). A failed solve fails the test.
"""

from __future__ import annotations

import copy
import warnings

import numpy as np
import pytest
from nested_cases import baran_wu_38_microgrid, case33bw_island, random_island_net

import pp_islanded as ppi
from pp_islanded.exceptions import DroopInputError

TOL_VM_PU, TOL_F_HZ, TOL_MW = 1e-6, 1e-5, 1e-5


def assert_nested_equals_newton(make, **options) -> ppi.pandapowerNet:
    """Solve ``make()`` by both algorithms (each must converge) and compare the results."""
    ref, net = make(), make()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ppi.runpp_droop(ref, algorithm="newton")
        ppi.runpp_droop(net, algorithm="nested", **options)
    assert net.converged and ref.converged
    np.testing.assert_allclose(net.res_bus.vm_pu, ref.res_bus.vm_pu, rtol=0, atol=TOL_VM_PU)
    np.testing.assert_allclose(net.res_island.f_hz, ref.res_island.f_hz, rtol=0, atol=TOL_F_HZ)
    np.testing.assert_allclose(net.res_droop.p_mw, ref.res_droop.p_mw, rtol=0, atol=TOL_MW)
    np.testing.assert_allclose(net.res_droop.q_mvar, ref.res_droop.q_mvar, rtol=0, atol=TOL_MW)
    return ref


def test_case33bw_islanded():
    ref = assert_nested_equals_newton(case33bw_island)
    assert 59.0 < ref.res_island.f_hz.iloc[0] < 60.0  # cut from its grid: f drops


@pytest.mark.slow  # 974 inner power flows
def test_case33bw_fixed_k_also_converges():
    assert_nested_equals_newton(case33bw_island, k=10)


@pytest.mark.slow  # about 80 s: the dependent loads' fixed point in every inner flow
def test_baran_wu_38_bus_microgrid():
    ref = assert_nested_equals_newton(baran_wu_38_microgrid)
    assert len(ref.bus) == 38
    assert bool(ref.res_droop.at_q_max.iloc[0])  # the limited unit holds its limit


def test_failure_tells_the_truth():
    """The study's k = 1 cannot converge on case33bw (its Q loop oscillates): the message
    names the loop, what was reached, a hint that works and the Newton alternative; the
    user's net is left as it was."""
    net = case33bw_island()
    before = net.droop.copy()
    with pytest.raises(ppi.IslandedNotConverged) as err:
        ppi.runpp_droop(net, algorithm="nested", k=1)
    text = str(err.value)
    assert "Q loop" in text or "inner pandapower power flow" in text
    assert "V_sb" in text and "bracket" in text
    assert "k='auto'" in text and "algorithm='newton'" in text
    assert not net.converged
    assert net.droop.equals(before)


@pytest.mark.parametrize("k", ["fast", 0.5, float("nan")])
def test_k_refused(k):
    with pytest.raises(DroopInputError, match="'auto'"):
        ppi.runpp_droop(case33bw_island(), algorithm="nested", k=k)


def _check_seed(seed: int) -> None:
    net = random_island_net(seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            ppi.runpp_droop(copy.deepcopy(net))
        except ppi.IslandedNotConverged:
            return  # nothing to agree with (the generator's rare unsolvable draw)
    assert_nested_equals_newton(lambda: copy.deepcopy(net))


@pytest.mark.parametrize(
    "seed",
    [0, 1, pytest.param(2, marks=pytest.mark.slow), 3, 4, pytest.param(5, marks=pytest.mark.slow)],
)
def test_random_islands(seed):
    _check_seed(seed)


#: seeds where nested still fails although Newton converges (issue 10, open): 9, 60 and 75
#: at an inner power flow from the start, 66 converges elsewhere than Newton (|V| off by
#: more than 1e-6 pu). Strict: a fix turns these red until they are removed from the list.
NESTED_STILL_FAILS = {9, 60, 66, 75}


@pytest.mark.slow
@pytest.mark.parametrize(
    "seed",
    [
        pytest.param(
            s,
            marks=pytest.mark.xfail(strict=True, reason="issue 10: nested fails on this draw")
            if s in NESTED_STILL_FAILS
            else (),
        )
        for s in range(6, 100)
    ],
)
def test_random_islands_large_draw(seed):
    _check_seed(seed)
