"""Property tests of the Newton solver over random islanded nets (tests/strategies.py).

Strict: every draw has a solution, so a failed solve fails the test. The solution must
equal its frozen pandapower re-solve and the droop laws must hold on the injections
pandapower recovers (tests/helpers.py). ``max_examples`` comes from the hypothesis profile
(conftest.py: ``ci`` by default, ``HYPOTHESIS_PROFILE=thorough`` for many more).
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
from conftest import input_tables_json
from helpers import assert_reference, solve
from hypothesis import example, given
from hypothesis import strategies as st
from strategies import islanded_cases, random_case

import pp_islanded as ppi


def solve_unchanged(net, **options):
    """Solve (a failure raises and fails the test); the input tables stay unchanged."""
    before = input_tables_json(net)
    solve(net, **options)
    assert input_tables_json(net) == before
    return net


@given(islanded_cases())
def test_newton_solution_equals_frozen_pandapower_and_laws(case):
    net, options = case
    solve_unchanged(net, **options)
    assert_reference(net, "newton", load_z_model=options.get("load_z_model", "admittance"))


@given(islanded_cases(features=False, lossless=True, zip_loads=False), st.floats(0.3, 3.0))
def test_lossless_sharing_and_gain_scaling(case, factor):
    net, _ = case
    solve_unchanged(net)
    # equal f_ref, p_ref = 0, no losses: P_d proportional to 1/mp_d, summing to the load
    share = net.res_droop.p_mw.values * net.droop.mp_hz_per_mw.values
    np.testing.assert_allclose(share, share[0], rtol=1e-9, atol=1e-12)
    assert net.res_droop.p_mw.sum() == pytest.approx(net.load.p_mw.sum(), rel=1e-9)
    f_ref = net.f_hz + 0.5
    drop = f_ref - net.res_island.f_hz.iloc[0]
    assert drop == pytest.approx(net.load.p_mw.sum() / np.sum(1 / net.droop.mp_hz_per_mw))
    scaled = copy.deepcopy(net)
    scaled.droop["mp_hz_per_mw"] *= factor
    solve_unchanged(scaled)
    assert f_ref - scaled.res_island.f_hz.iloc[0] == pytest.approx(drop * factor, rel=1e-8)


@given(islanded_cases(features=False))
def test_more_load_lowers_the_frequency(case):
    net, _ = case
    solve_unchanged(net)
    heavier = copy.deepcopy(net)
    heavier.load["p_mw"] *= 1.1
    solve_unchanged(heavier)
    assert np.all(heavier.res_island.f_hz.values < net.res_island.f_hz.values)
    # and the units carry it: their total P rose by at least the added load
    assert heavier.res_droop.p_mw.sum() - net.res_droop.p_mw.sum() > 0.09 * net.load.p_mw.sum()


@given(islanded_cases(features=False, zip_loads=False), st.floats(0.2, 0.9))
# the load alone fits under the units' p_max, load plus losses does not (by 3.3e-5 MW)
@example(random_case(3242084787, features=False, zip_loads=False), 0.75)
@example(random_case(106042434, features=False, zip_loads=False), 0.5)  # 7.8 % losses
def test_all_units_p_limited_is_infeasible_or_solved(case, factor):
    """Every unit capped at ``factor`` times its share: the lossless check proves the island
    infeasible (demand from the test's own load sum, limit from the test's p_max sum), or
    the iteration does once losses push the demand over the limits, or the solve succeeds
    with every unit at its limit or on its law."""
    net, _ = case
    p_share = (net.droop.f_ref_hz - net.f_hz) / net.droop.mp_hz_per_mw
    net.droop["p_max_mw"] = factor * p_share.values
    demand, limit = net.load.p_mw.sum(), net.droop.p_max_mw.sum()
    try:
        solve_unchanged(net)
    except ppi.IslandInfeasible as err:
        assert not net.converged
        assert err.limit_mw == pytest.approx(limit, rel=1e-9)
        assert err.shortfall_mw == pytest.approx(err.demand_mw - limit, rel=1e-9, abs=1e-12)
        if err.iterations == 0:  # the lossless check: loads at 1 pu against the limits
            assert err.demand_mw == pytest.approx(demand, rel=1e-9)
            assert demand > limit
        else:  # during the iteration: the load fits, load plus losses does not
            assert demand <= limit * (1 + 1e-9) < err.demand_mw
        return
    assert demand <= limit * (1 + 1e-9) + 0.05 * demand  # losses may fit only just
    assert_reference(net, "newton")


@pytest.mark.slow  # 40 nets drawn (~6 s); it checks the generator, not the package
def test_generators_draw_every_feature():
    """The generator is not just easy cases: over 40 seeds each feature appears."""
    seen = {}
    for seed in range(40):
        net, opt = random_case(seed)
        d = net.droop
        for key, hit in [
            ("60 Hz", net.f_hz == 60.0),
            ("2 islands", len(net.switch) > 0),
            ("p_max", d.p_max_mw.notna().any()),
            ("q_max", d.q_max_mvar.notna().any()),
            ("sn", d.sn_mva.notna().any()),
            ("isochronous", (d.mp_hz_per_mw == 0).any()),
            ("voltage-holding", (d.nq_pu_per_mvar == 0).any()),
            ("virtual", d.x_virtual_ohm.notna().any()),
            ("dependent", "load_dependency" in net and len(net.load_dependency) > 0),
            (
                "negative exponent",
                "load_dependency" in net and (net.load_dependency.vm_exponent_p < 0).any(),
            ),
            ("secondary", opt.get("secondary") == "frequency"),
            ("series_rl", opt.get("load_z_model") == "series_rl"),
            ("trafo", len(net.trafo) > 0),
            ("charging", (net.line.c_nf_per_km > 0).any()),
            ("shunt", len(net.shunt) > 0),
        ]:
            seen[key] = seen.get(key, 0) + bool(hit)
    assert all(v > 0 for v in seen.values()), seen
