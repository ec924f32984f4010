"""Droop unit limits (p_min/p_max, q_min/q_max, sn_mva) in both algorithms.

Every case runs the coupled Newton solver and the study's nested loops; they must agree to
1e-6 pu, 1e-5 Hz and 1e-5 MW / MVAr, and the final state must be consistent for every unit:
on its law and within its limits, or at a limit with its law asking beyond it.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pandapower as pp
import pytest
from conftest import meshed_mv_lv_net, two_island_net
from helpers import assert_reference
from hypothesis import given, settings
from hypothesis import strategies as st

import pp_islanded as ppi
from pp_islanded.engine import build_island_model, default_options
from pp_islanded.model import DroopLimits, IslandModel
from pp_islanded.validate import validate_net

ALGORITHMS = ["newton", "nested"]
DG4 = 3  # net.droop index of DG4 (bus R10) in the CIGRE island


def cigre(**limits) -> pp.pandapowerNet:
    """The CIGRE island with ``{column: value}`` limits set on DG4."""
    net = ppi.networks.cigre_lv_residential_island()
    for column, value in limits.items():
        net.droop.loc[DG4, column] = value
    return net


def solve(net, algorithm, **kwargs):
    """Solve and check the solution against its frozen pandapower re-solve, with the droop
    laws and limits on the injections pandapower recovers (tests/helpers.py), so that the
    res_droop checks below (the active set) do not rest on res_droop alone."""
    ppi.runpp_droop(net, algorithm=algorithm, **kwargs)
    assert net.converged
    assert_reference(net, algorithm, load_z_model=kwargs.get("load_z_model", "admittance"))
    return net


def both(make, **kwargs):
    newton = solve(make(), "newton", **kwargs)
    nested = solve(make(), "nested", **kwargs)
    assert_agree(newton, nested)
    return newton, nested


def assert_agree(a, b):
    np.testing.assert_allclose(b.res_island.f_hz, a.res_island.f_hz, rtol=0, atol=1e-5)
    np.testing.assert_allclose(b.res_bus.vm_pu, a.res_bus.vm_pu, rtol=0, atol=1e-6)
    np.testing.assert_allclose(b.res_droop.p_mw, a.res_droop.p_mw, rtol=0, atol=1e-5)
    np.testing.assert_allclose(b.res_droop.q_mvar, a.res_droop.q_mvar, rtol=0, atol=1e-5)
    for column in ("at_p_min", "at_p_max", "at_q_min", "at_q_max"):
        assert b.res_droop[column].tolist() == a.res_droop[column].tolist(), column


def law_values(net):
    """(P_law, Q_law) [MW, MVAr] of each unit at the solved f and bus voltage."""
    d, r = net.droop, net.res_droop
    f = net.res_island.f_hz.values[r.island.values]
    p_law = d.p_ref_mw + (d.f_ref_hz - f) / d.mp_hz_per_mw
    q_law = d.q_ref_mvar + (d.vm_ref_pu - r.vm_pu) / d.nq_pu_per_mvar
    return p_law.values, q_law.values


def assert_consistent(net, atol=1e-6):
    """Every unit on its law within its limits, or at a limit with its law beyond it."""
    d, r = net.droop, net.res_droop
    p_law, q_law = law_values(net)
    p, q = r.p_mw.values, r.q_mvar.values
    inf = np.inf
    p_lo = d.p_min_mw.fillna(-inf).values
    p_hi = d.p_max_mw.fillna(inf).values
    sn = d.sn_mva.fillna(inf).values
    p_hi, p_lo = np.minimum(p_hi, sn), np.maximum(p_lo, -sn)
    cap = np.sqrt(np.maximum(sn**2 - p**2, 0))
    q_hi = np.minimum(d.q_max_mvar.fillna(inf).values, cap)
    q_lo = np.maximum(d.q_min_mvar.fillna(-inf).values, -cap)
    for law, x, lo, hi, at_lo, at_hi in (
        (p_law, p, p_lo, p_hi, r.at_p_min, r.at_p_max),
        (q_law, q, q_lo, q_hi, r.at_q_min, r.at_q_max),
    ):
        free = ~(at_lo.values | at_hi.values)
        np.testing.assert_allclose(x[free], law[free], rtol=0, atol=atol)
        assert np.all(x[free] <= hi[free] + atol) and np.all(x[free] >= lo[free] - atol)
        np.testing.assert_allclose(x[at_hi.values], hi[at_hi.values], rtol=0, atol=1e-9)
        np.testing.assert_allclose(x[at_lo.values], lo[at_lo.values], rtol=0, atol=1e-9)
        assert np.all(law[at_hi.values] >= hi[at_hi.values] - atol)
        assert np.all(law[at_lo.values] <= lo[at_lo.values] + atol)


@pytest.fixture(scope="module")
def unlimited():
    return {a: solve(cigre(), a) for a in ALGORITHMS}


# ---------------------------------------------------------------- P limit
def test_p_max_holds_the_unit_and_lowers_the_frequency(unlimited):
    nets = both(lambda: cigre(p_max_mw=0.030))
    for algorithm, net in zip(ALGORITHMS, nets, strict=True):
        r = net.res_droop
        assert r.p_mw.at[DG4] == pytest.approx(0.030, abs=1e-12)
        assert r.at_p_max.tolist() == [i == DG4 for i in r.index]
        assert not (r.at_p_min | r.at_q_min | r.at_q_max).any()
        assert_consistent(net)
        # the limited unit no longer sets f: its law asks for more than it gives
        assert law_values(net)[0][DG4] > 0.030 + 1e-3
        f_free = unlimited[algorithm].res_island.f_hz.iloc[0]
        assert net.res_island.f_hz.iloc[0] < f_free - 0.05
        # the island is still balanced by the others
        assert r.p_mw.sum() == pytest.approx(
            net.res_island.p_load_mw.iloc[0] + net.res_island.p_loss_mw.iloc[0], abs=1e-6
        )


def test_p_limit_newton_iterations_stay_few():
    net = solve(cigre(p_max_mw=0.030), "newton")
    # the limit-aware lossless start already holds DG4 at p_max: one Newton solve
    assert len(net.res_droop_history) - 1 <= 4
    assert (net.res_droop_history.p_mw_3 == 0.030).all()


# ---------------------------------------------------------------- Q limit
def test_q_max_holds_the_unit_and_frees_its_voltage(unlimited):
    newton, nested = both(lambda: cigre(q_max_mvar=0.010))
    for net in (newton, nested):
        r, d = net.res_droop, net.droop
        assert r.q_mvar.at[DG4] == pytest.approx(0.010, abs=1e-12)
        assert r.at_q_max.tolist() == [i == DG4 for i in r.index]
        assert_consistent(net)
        # its bus voltage no longer follows its Q-V law: the law would give a higher V
        v_law = d.vm_ref_pu.at[DG4] - d.nq_pu_per_mvar.at[DG4] * (0.010 - d.q_ref_mvar.at[DG4])
        assert v_law - r.vm_pu.at[DG4] > 0.01
        assert r.vm_pu.at[DG4] < unlimited["newton"].res_droop.vm_pu.at[DG4]
    # newton found the limit after its first solve: a second pass, one history row per
    # iterate, the last rows with DG4 at the limit
    history = newton.res_droop_history
    assert history.index.is_unique and history.limit_pass.tolist()[-1] == 2
    assert history.q_mvar_3.iloc[-1] == pytest.approx(0.010)
    assert len(history) - 1 <= 8
    # the others pick up the reactive power DG4 no longer gives
    others = newton.res_droop.index != DG4
    assert (newton.res_droop.q_mvar[others] > unlimited["newton"].res_droop.q_mvar[others]).all()


# ---------------------------------------------------------------- apparent power
def test_sn_mva_limits_q_with_p_priority():
    newton, nested = both(lambda: cigre(sn_mva=0.042))
    for net in (newton, nested):
        r = net.res_droop
        assert_consistent(net)
        assert not r.at_p_max.at[DG4] and r.at_q_max.at[DG4]
        assert np.hypot(r.p_mw.at[DG4], r.q_mvar.at[DG4]) == pytest.approx(0.042, abs=1e-12)
        # P stays on its law (P priority)
        assert r.p_mw.at[DG4] == pytest.approx(law_values(net)[0][DG4], abs=1e-8)


def test_sn_mva_below_the_p_law_holds_p_at_sn_and_q_at_zero():
    newton, nested = both(lambda: cigre(sn_mva=0.035))
    for net in (newton, nested):
        r = net.res_droop
        assert_consistent(net)
        assert r.at_p_max.at[DG4] and r.at_q_max.at[DG4]
        assert r.p_mw.at[DG4] == pytest.approx(0.035, abs=1e-12)
        assert r.q_mvar.at[DG4] == pytest.approx(0.0, abs=1e-12)


# ---------------------------------------------------------------- leaving a limit
def test_unit_starting_at_its_limits_leaves_them_again(unlimited):
    """From a flat start (f = 50 Hz, 1 pu) DG4's laws ask for P = 25 kW, Q = 0, below its
    minima; both algorithms start with it at p_min and q_min and release it, ending at the
    unlimited solution."""
    for algorithm in ALGORITHMS:
        net = solve(cigre(p_min_mw=0.035, q_min_mvar=0.005), algorithm, init="flat")
        first = net.res_droop_history.iloc[0]
        assert first.p_mw_3 == pytest.approx(0.035)
        if algorithm == "newton":  # nested starts Q at its slack-voltage search's start
            assert first.q_mvar_3 == pytest.approx(0.005)
        assert not net.res_droop[["at_p_min", "at_p_max", "at_q_min", "at_q_max"]].any().any()
        assert_consistent(net)
        ref = unlimited[algorithm]
        np.testing.assert_allclose(net.res_droop.p_mw, ref.res_droop.p_mw, rtol=0, atol=1e-6)
        np.testing.assert_allclose(net.res_droop.q_mvar, ref.res_droop.q_mvar, rtol=0, atol=1e-6)
        assert net.res_island.f_hz.iloc[0] == pytest.approx(ref.res_island.f_hz.iloc[0], abs=1e-6)


def test_flat_start_below_every_p_min_still_solves():
    """At init='flat' (f = 50 Hz) every unit's law is below p_min = 30 kW: the start must
    not hold all of them (no unit would set f)."""

    def make():
        net = ppi.networks.cigre_lv_residential_island()
        net.droop["p_min_mw"] = 0.030
        return net

    newton, nested = both(make, init="flat")
    auto = solve(make(), "newton")
    assert newton.res_droop.at_p_min.tolist() == [False, True, False, False, False, True]
    np.testing.assert_allclose(newton.res_bus.vm_pu, auto.res_bus.vm_pu, rtol=0, atol=1e-7)
    for net in (newton, nested):
        assert_consistent(net)


def test_newton_releases_a_unit_from_a_previous_result():
    """init='results' from an overloaded state starts DG4 at p_max; with the load back to
    normal its law falls inside the limit and the active-set loop releases it."""
    net = cigre(p_max_mw=0.045)
    net.load["scaling"] = 1.3
    solve(net, "newton")
    assert net.res_droop.at_p_max.at[DG4]
    net.load["scaling"] = 1.0
    solve(net, "newton", init="results")
    assert net.res_droop_history.p_mw_3.iloc[0] == 0.045
    assert not net.res_droop.at_p_max.any()
    assert_consistent(net)
    ref = ppi.networks.cigre_lv_residential_island()
    solve(ref, "newton")
    np.testing.assert_allclose(net.res_bus.vm_pu, ref.res_bus.vm_pu, rtol=0, atol=1e-9)


# ---------------------------------------------------------------- infeasible islands
def _count_calls(monkeypatch):
    calls = {"newton": 0, "runpp": 0}
    real_ybus = IslandModel.ybus_and_derivative
    real_runpp = pp.runpp

    def ybus(self, f):
        calls["newton"] += 1
        return real_ybus(self, f)

    def runpp(net, **kwargs):
        calls["runpp"] += 1
        return real_runpp(net, **kwargs)

    monkeypatch.setattr(IslandModel, "ybus_and_derivative", ybus)
    monkeypatch.setattr(pp, "runpp", runpp)
    return calls


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_overloaded_island_fails_fast_with_the_shortfall(monkeypatch, algorithm):
    net = ppi.networks.cigre_lv_residential_island()
    net.droop["p_max_mw"] = 0.030  # 180 kW for 193.8 kW of load
    calls = _count_calls(monkeypatch)
    with pytest.raises(ppi.IslandInfeasible, match=r"Island 0 .* by 0\.0138 MW") as info:
        ppi.runpp_droop(net, algorithm=algorithm)
    err = info.value
    assert isinstance(err, ppi.IslandedNotConverged)
    assert err.island == 0 and err.iterations == 0
    assert err.shortfall_mw == pytest.approx(0.0138, abs=1e-12)
    assert err.limit_mw == pytest.approx(0.18) and err.demand_mw == pytest.approx(0.1938)
    assert calls == {"newton": 0, "runpp": 0}  # no Newton step, no inner power flow
    assert not net.converged and len(net.res_droop) == 0


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_surplus_below_p_min_fails_fast(algorithm):
    net = ppi.networks.cigre_lv_residential_island()
    net.droop["p_min_mw"] = 0.04  # 240 kW minimum for 193.8 kW of load
    with pytest.raises(ppi.IslandInfeasible, match=r"below .*p_min_mw.*\(surplus\)") as info:
        ppi.runpp_droop(net, algorithm=algorithm)
    assert info.value.shortfall_mw == pytest.approx(0.1938 - 0.24, abs=1e-12)


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_losses_push_the_island_over_its_limits(algorithm):
    """sum p_max lies between the lossless load (193.8 kW) and load plus losses (~195.8 kW):
    the fast check passes and the iteration finds every unit at p_max."""
    net = ppi.networks.cigre_lv_residential_island()
    share = 1.0 / net.droop.mp_hz_per_mw
    net.droop["p_max_mw"] = 0.1946 * share / share.sum()
    with pytest.raises(ppi.IslandInfeasible, match="load plus losses") as info:
        ppi.runpp_droop(net, algorithm=algorithm)
    err = info.value
    assert err.island == 0 and err.iterations > 0
    if algorithm == "newton":  # found after the first Newton solve, not at max_iteration
        assert err.iterations < 10
    assert err.limit_mw == pytest.approx(0.1946)
    assert 1e-3 < err.shortfall_mw < 2e-3  # the losses, ~1.95 kW, minus the 0.8 kW margin


# ---------------------------------------------------------------- two islands, old nets
def test_limits_per_island():
    def make():
        net = two_island_net()
        net.droop.loc[0, "p_max_mw"] = 0.02  # island 0: load 0.08 MW, unit 0 saturates
        return net

    newton, nested = both(make)
    for net in (newton, nested):
        assert net.res_droop.at_p_max.tolist() == [True, False, False]
        assert_consistent(net)


def test_net_without_limit_columns_solves_as_before(unlimited):
    net = ppi.networks.cigre_lv_residential_island()
    net.droop = net.droop.drop(
        columns=["p_min_mw", "p_max_mw", "q_min_mvar", "q_max_mvar", "sn_mva"]
    )
    solve(net, "newton")
    ref = unlimited["newton"]
    np.testing.assert_allclose(net.res_bus.vm_pu, ref.res_bus.vm_pu, rtol=0, atol=1e-12)
    assert not net.res_droop[["at_p_min", "at_p_max", "at_q_min", "at_q_max"]].any().any()


@pytest.mark.parametrize(
    "algorithm",
    ["newton", pytest.param("nested", marks=pytest.mark.slow)],  # nested: ~14 s
)
def test_all_units_at_q_limits_fail_with_the_reason(algorithm):
    net = ppi.networks.cigre_lv_residential_island()
    net.droop["q_max_mvar"] = 0.0105  # 63 kVAr for 63.7 kVAr of load plus line losses
    with pytest.raises(
        ppi.IslandedNotConverged,
        match="every droop unit of island 0 sits at a reactive power limit",
    ):
        ppi.runpp_droop(net, algorithm=algorithm)


def test_newton_active_set_that_keeps_flipping_ends_with_a_clear_failure(monkeypatch):
    """A rule that flips DG4's Q state after every solve (a stand-in for chattering): the
    loop changes one unit per pass once a set repeats and stops after its pass limit."""
    real = IslandModel.limit_droop

    def flipping(self, p_law, q_law, p_state=None, q_state=None, tol=0.0):
        st = real(self, p_law, q_law, p_state, q_state, tol)
        if q_state is not None:
            st.q_state = st.q_state.copy()
            st.q_state[DG4] = 1 - q_state[DG4]
        return st

    monkeypatch.setattr(IslandModel, "limit_droop", flipping)
    net = cigre(q_max_mvar=0.010)
    with pytest.raises(ppi.IslandedNotConverged, match="active set .* still changes after 22"):
        ppi.runpp_droop(net)


def test_a_unit_leaving_a_limit_returns_to_its_law_not_to_the_other_limit():
    from pp_islanded.model.units import _next_state

    lo, hi = np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0])
    law = np.array([-3.0, 3.0, 0.5])  # past the other limit (twice), within both
    state = np.array([1, -1, 1], dtype=np.int8)
    np.testing.assert_array_equal(_next_state(law, lo, hi, state, 0.0), [0, 0, 0])
    # from its law, a unit goes to the limit its law exceeds; at a limit, it stays
    np.testing.assert_array_equal(_next_state(law, lo, hi, np.zeros(3, np.int8), 0.0), [-1, 1, 0])
    np.testing.assert_array_equal(_next_state(-law, lo, hi, state, 0.0), [1, -1, 0])


@pytest.mark.parametrize("seed", [548, 1543, 777, 941])
def test_q_limits_of_a_unit_that_moves_its_own_law_do_not_cycle(seed):
    """Random draws (tests/strategies.py) with a unit behind a virtual impedance whose own Q
    moves its law by more than its Q range: Newton's active set jumped between the unit's
    two Q limits forever (limit to limit); now it converges, to the nested algorithm's
    answer and the frozen pandapower re-solve."""
    import copy

    from helpers import assert_algorithms_agree
    from helpers import solve as solve_tight
    from strategies import random_case

    net, options = random_case(seed, nested=True)
    newton = solve_tight(copy.deepcopy(net), **options)
    nested = solve_tight(copy.deepcopy(net), algorithm="nested", **options)
    assert_algorithms_agree(newton, nested)
    assert_reference(newton, "newton", load_z_model=options.get("load_z_model", "admittance"))


# ---------------------------------------------------------------- the P balance rule
@functools.cache
def _cigre_model() -> IslandModel:
    net = ppi.networks.cigre_lv_residential_island()
    return build_island_model(net, validate_net(net), dict(default_options))


_limit = st.one_of(st.none(), st.floats(0.0, 0.06))


@settings(max_examples=60, deadline=None)
@given(
    p_lo=st.lists(st.one_of(st.none(), st.floats(-0.02, 0.03)), min_size=6, max_size=6),
    width=st.lists(_limit, min_size=6, max_size=6),
    demand=st.floats(-0.1, 0.4),
)
def test_balance_frequency_solves_the_clipped_balance(p_lo, width, demand):
    """For random P limits the returned f makes the clipped laws sum to the demand, or, if
    the demand is out of reach, every unit sits at the limit and the shortfall is the gap."""
    model = _cigre_model()
    lo = np.array([-np.inf if v is None else v for v in p_lo])
    hi = np.array(
        [
            np.inf if w is None else (0.0 if v is None else v) + w
            for v, w in zip(p_lo, width, strict=True)
        ]
    )
    limits = DroopLimits(
        p_lo=lo / model.base_mva,
        p_hi=hi / model.base_mva,
        q_min=np.full(6, -np.inf),
        q_max=np.full(6, np.inf),
        sn=np.full(6, np.inf),
        any=True,
    )
    model = dataclasses.replace(model, units=dataclasses.replace(model.units, limits=limits))
    d = demand / model.base_mva
    f, shortfall = model.balance_frequency(np.array([d]))
    p_law, _ = model.droop_pq(np.ones(model.n_bus), f)
    p = np.clip(p_law, model.units.limits.p_lo, model.units.limits.p_hi)
    assert np.isfinite(f[0])
    if shortfall[0] == 0:
        assert p.sum() == pytest.approx(d, abs=1e-12)
    else:
        assert p.sum() + shortfall[0] == pytest.approx(d, abs=1e-12)
        limit = model.units.limits.p_hi if shortfall[0] > 0 else model.units.limits.p_lo
        np.testing.assert_allclose(p, limit, rtol=0, atol=1e-12)


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_infeasible_second_island_is_named(algorithm):
    net = two_island_net()
    net.droop.loc[2, "p_max_mw"] = 0.05  # island 1 alone: 0.08 MW of load
    with pytest.raises(ppi.IslandInfeasible, match=r"Island 1 .* by 0\.03 MW") as info:
        ppi.runpp_droop(net, algorithm=algorithm)
    assert info.value.island == 1 and info.value.iterations == 0


def test_meshed_net_with_p_q_and_sn_limits_at_once():
    """ZIP loads, a transformer and shunts: G1 at p_max, G0 at q_min (it absorbs reactive
    power), G2 at its rating's circle with P on its law; both algorithms agree."""

    def make():
        net = meshed_mv_lv_net()
        net.droop.loc[1, "p_max_mw"] = 0.5
        net.droop.loc[0, "q_min_mvar"] = -0.1
        net.droop.loc[2, "sn_mva"] = 0.145
        return net

    newton, nested = both(make)
    for net in (newton, nested):
        r = net.res_droop
        assert r.at_p_max.tolist() == [False, True, False]
        assert r.at_q_min.tolist() == [True, False, False]
        assert r.at_q_max.tolist() == [False, False, True]
        assert np.hypot(r.p_mw.at[2], r.q_mvar.at[2]) == pytest.approx(0.145, abs=1e-12)
        assert_consistent(net)
