"""The nested method converges wherever the coupled Newton method does, and agrees with it.

Reference: the Newton solver (a different algorithm on the same model, no pandapower inner
flows); tolerances 1e-6 pu, 1e-5 Hz, 1e-5 MW / MVAr (issue 10). Cases: case33bw cut from
its grid, a 38-bus Baran-Wu microgrid (dependent loads, a Q limit), pandapower's
mv_oberrhein converted to 155 droop units in 2 islands, and seeded random islands
(mv_oberrhein, the large draw and a few single draws are marked slow). A failed solve fails
the test.
"""

from __future__ import annotations

import copy
import warnings

import numpy as np
import pandapower as pp
import pandapower.networks as pn
import pytest
from helpers import fresh
from nested_cases import baran_wu_38_microgrid, case33bw_island, random_island_net
from strategies import random_case

import pp_islanded as ppi
from pp_islanded.exceptions import DroopInputError

TOL_VM_PU, TOL_F_HZ, TOL_MW = 1e-6, 1e-5, 1e-5


def assert_nested_equals_newton(make, model: dict | None = None, **options) -> ppi.pandapowerNet:
    """Solve ``make()`` by both algorithms (each must converge; ``model``: options of the
    model, e.g. ``load_z_model``, given to both; ``options`` to nested only) and compare."""
    ref, net = make(), make()
    model = model or {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ppi.runpp_droop(ref, algorithm="newton", **model)
        ppi.runpp_droop(net, algorithm="nested", **model, **options)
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


def test_baran_wu_38_bus_microgrid():
    ref = assert_nested_equals_newton(baran_wu_38_microgrid)
    assert len(ref.bus) == 38
    assert bool(ref.res_droop.at_q_max.iloc[0])  # the limited unit holds its limit


@pytest.mark.slow  # k = 1 runs to its outer pass limit: ~20-30 s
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


#: seeds 0-99 that Newton does not solve either (the generator's rare draws past a feeder's
#: nose): nothing to agree with, so they are left out; on every other seed a Newton failure
#: fails the test.
NEWTON_UNSOLVABLE = (3, 72, 78, 80)


def _check_seed(seed: int) -> None:
    net = random_island_net(seed)
    assert_nested_equals_newton(lambda: copy.deepcopy(net))


@pytest.mark.parametrize(
    "seed",
    [0, 1] + [pytest.param(s, marks=pytest.mark.slow) for s in (2, 4, 5)],
)
def test_random_islands(seed):
    _check_seed(seed)


#: seeds on which nested (k="auto") failed before issue 10's fixes, and why (each draw has an
#: LV part behind a 0.63 MVA transformer carrying MV-sized loads, close to its nose):
#:
#: * 9: a 0.87 MW load on that LV part needs 1.22 MVAr from the unit beside it; the study's
#:   start Q = Q_dg(V_sb) = -0.07 MVAr put the first inner flow past the feeder's nose (no
#:   solution from any start). Fixed by the Q-V laws inside the inner flow (the unit holds
#:   up its voltage from the first flow on).
#: * 60: the explicit Q loop has a mode a >> 2 k at those units; it swung a unit to -4.9 MVAr
#:   where no inner flow exists, and the k="auto" retry was reset to the observed k. Fixed
#:   by the laws inside the flow (17 flows).
#: * 66: the explicit loops converged, but to the low-voltage power flow solution of the
#:   stressed LV part (|V| 0.69 pu below Newton's); the implicit laws start on and stay on
#:   the high-voltage branch that Newton's start leads to.
#: * 75: the explicit Q loop walked the LV part down its nose at fixed V_sb; with the laws
#:   inside, the P loop oscillated (its fixed-point slope below -1), fixed by secant steps.
FORMERLY_FAILING = (9, 60, 66, 75)


@pytest.mark.parametrize(
    "seed",
    # 75 (~4 s): its secant steps on P are also taken on draw 546, in
    # test_isochronous_and_voltage_holding_island
    [pytest.param(s, marks=pytest.mark.slow) if s == 75 else s for s in FORMERLY_FAILING],
)
def test_random_islands_formerly_failing(seed):
    _check_seed(seed)


@pytest.mark.slow
@pytest.mark.parametrize(
    "seed", [s for s in range(6, 100) if s not in FORMERLY_FAILING + NEWTON_UNSOLVABLE]
)
def test_random_islands_large_draw(seed):
    _check_seed(seed)


def _mv_oberrhein_islanded() -> ppi.pandapowerNet:
    """pandapower's mv_oberrhein islanded as in examples/convert_existing_nets.ipynb: its two
    ext_grids (rated at twice their grid-connected P) and its sgens as droop units."""
    net = fresh(pn.mv_oberrhein)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pp.runpp(net)
    ppi.convert_to_droop(net, "ext_grid", sn_mva=2 * net.res_ext_grid.p_mw.abs().values)
    ppi.convert_to_droop(net, "sgen")
    return net


@pytest.mark.slow  # 155 units, two islands: ~4-9 s of nested inner flows
def test_mv_oberrhein_converted():
    ref = assert_nested_equals_newton(_mv_oberrhein_islanded)
    assert len(ref.res_island) == 2 and len(ref.droop) == 155


def _capacitive_island() -> tuple[ppi.pandapowerNet, dict]:
    """tests/strategies.py's draw 39: its second island settles at 1.23 pu (a capacitor
    bank), above the default search interval's top max(vm_ref) + 0.2 pu = 1.2003 pu."""
    return random_case(39, nested=True, max_buses=20)


def test_default_search_interval_widens():
    net, options = _capacitive_island()
    ref = assert_nested_equals_newton(lambda: copy.deepcopy(net), model=options)
    assert ref.res_bus.vm_pu.max() > 1.22


def test_user_search_interval_stays():
    net, options = _capacitive_island()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(ppi.IslandedNotConverged, match="raise vm_max_pu"):
            ppi.runpp_droop(net, algorithm="nested", vm_max_pu=1.2, **options)


def test_isochronous_and_voltage_holding_island():
    """tests/strategies.py's draw 546: an island with an isochronous unit holding f and a
    voltage-holding unit at the slack; the study's P loop, which hands P_slack to the
    isochronous unit, swung its P by +-0.022 MW for ever (its fixed-point slope is -2);
    k="auto" takes secant steps on that P."""
    net, options = random_case(546, nested=True, max_buses=20)
    assert options["load_z_model"] == "series_rl"
    assert_nested_equals_newton(lambda: copy.deepcopy(net), model=options)
