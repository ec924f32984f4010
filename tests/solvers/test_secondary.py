"""Secondary frequency control: ``runpp_droop(net, secondary="frequency")``.

In an island k with target f_t the units follow
P_d = clip(p_ref_d + alpha_d s_k + (f_ref_d - f_k)/mp_d, p_lo_d, p_hi_d) with f_k = f_t,
alpha_d = w_d / sum w (w = participation, NaN: 1/mp). The shift of a unit is
P_d - clip(p_ref_d + (f_ref_d - f_k)/mp_d, p_lo_d, p_hi_d). Every case runs both
algorithms, which must agree to 1e-6 pu, 1e-6 Hz and 1e-6 MW.
"""

from __future__ import annotations

import warnings

import numpy as np
import pandapower as pp
import pytest
from conftest import input_tables_json, two_island_net
from helpers import assert_reference, control_load_p, empty_network

import pp_islanded as ppi

ALGORITHMS = ["newton", "nested"]


def cigre(**columns) -> pp.pandapowerNet:
    """The CIGRE island with whole ``net.droop`` columns replaced (lists or scalars)."""
    net = ppi.networks.cigre_lv_residential_island()
    for column, values in columns.items():
        net.droop[column] = values
    return net


def run(net, algorithm: str, **kwargs) -> list[str]:
    """Solve with secondary control; returns the messages of the warnings raised."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ppi.runpp_droop(net, algorithm=algorithm, secondary="frequency", **kwargs)
    assert net.converged
    return [str(w.message) for w in caught]


def solve_both(make, **kwargs) -> dict[str, pp.pandapowerNet]:
    """Solve a fresh ``make()`` with each algorithm and check that they agree.

    Where f floats (not restored), nested's P tolerance tol_p_mw = 1e-7 MW allows an f
    error of tol_p_mw / sum(1/mp) of the drooping units (about 1.3e-6 Hz on CIGRE with two
    saturated participants); 2e-6 Hz is allowed there. Restored islands agree exactly."""
    nets = {}
    for algorithm in ALGORITHMS:
        net = make()
        run(net, algorithm, **kwargs)
        nets[algorithm] = net
    a, b = nets["newton"], nets["nested"]
    assert np.abs(a.res_bus.vm_pu - b.res_bus.vm_pu).max() < 1e-6
    assert np.abs(a.res_bus.va_degree - b.res_bus.va_degree).max() < 1e-4
    restored = a.res_island.restored.values
    df = np.abs(a.res_island.f_hz - b.res_island.f_hz).values
    assert (df[restored] == 0).all()
    assert df.max() < 2e-6
    assert np.abs(a.res_droop.p_mw - b.res_droop.p_mw).max() < 1e-6
    assert np.abs(a.res_droop.q_mvar - b.res_droop.q_mvar).max() < 1e-6
    assert np.abs(a.res_droop.p_shift_mw - b.res_droop.p_shift_mw).max() < 1e-6
    assert (a.res_island.restored == b.res_island.restored).all()
    assert (
        (a.res_droop[["at_p_min", "at_p_max"]] == b.res_droop[["at_p_min", "at_p_max"]]).all().all()
    )
    return nets


def primary_law_mw(net) -> np.ndarray:
    """clip(p_ref + (f_ref - f)/mp, p_min, p_max) [MW] of every unit at its island's f."""
    d, r = net.droop, net.res_droop
    f = net.res_island.f_hz.values[r.island.values]
    law = d.p_ref_mw.values + (d.f_ref_hz.values - f) / d.mp_hz_per_mw.values
    lo = d.p_min_mw.fillna(-np.inf).values
    hi = d.p_max_mw.fillna(np.inf).values
    return np.clip(law, lo, hi)


def balance_error_mw(net) -> float:
    isl = net.res_island
    return float(np.abs(isl.p_droop_mw - isl.p_load_mw - isl.p_loss_mw).max())


# ---------------------------------------------------------------------- restoration
@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_frequency_restored_exactly_to_nominal(algorithm):
    primary = cigre()
    ppi.runpp_droop(primary, algorithm=algorithm)
    assert primary.res_island.f_hz.iloc[0] < 49.4  # primary droop: f sags under load
    net = cigre()
    assert not run(net, algorithm)
    isl = net.res_island.iloc[0]
    assert isl.f_hz == 50.0  # exactly net.f_hz
    assert isl.f_target_hz == 50.0 and isl.restored
    # the island's shift from element data: what the units give (the loads' draw and the
    # lines' losses, pandapower's res_load / res_line) minus their primary laws at f
    d = net.droop
    primary = (d.p_ref_mw + (d.f_ref_hz - isl.f_hz) / d.mp_hz_per_mw).sum()
    supplied = net.res_load.p_mw.sum() + net.res_line.pl_mw.sum()
    tol = 1e-9 if algorithm == "newton" else 1e-6
    assert isl.p_shift_mw == pytest.approx(supplied - primary, abs=tol)
    assert isl.p_shift_mw > 0.07
    assert balance_error_mw(net) < (1e-8 if algorithm == "newton" else 2e-7)
    # the units share one signal by participation, on the recovered injections
    assert_reference(net, algorithm)


def test_newton_keeps_quadratic_convergence():
    net = cigre()
    run(net, "newton")
    assert len(net.res_droop_history) - 1 <= 4  # 3 Newton steps as with primary only
    ppi.runpp_droop(net, secondary="frequency", init="results")
    assert len(net.res_droop_history) - 1 <= 2
    assert net.res_island.f_hz.iloc[0] == 50.0


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_default_shift_in_proportion_to_inverse_mp(algorithm):
    net = cigre()
    run(net, algorithm)
    shift_times_mp = net.res_droop.p_shift_mw * net.droop.mp_hz_per_mw  # = s / sum(1/mp)
    assert shift_times_mp.min() > 0.6
    np.testing.assert_allclose(shift_times_mp, shift_times_mp.iloc[0], rtol=1e-12)


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_shift_in_proportion_to_participation(algorithm):
    net = cigre(participation=[2.0, 1.0, 0.0, 1.0, 0.0, 0.0])
    run(net, algorithm)
    shift = net.res_droop.p_shift_mw.values
    total = net.res_island.p_shift_mw.iloc[0]
    np.testing.assert_allclose(
        shift, np.array([0.5, 0.25, 0, 0.25, 0, 0]) * total, rtol=1e-12, atol=1e-15
    )
    # the units that do not participate sit on their primary law at 50 Hz
    out = [2, 4, 5]
    d = net.droop.loc[out]
    np.testing.assert_allclose(
        net.res_droop.p_mw.loc[out], (d.f_ref_hz - 50.0) / d.mp_hz_per_mw, atol=1e-12
    )


def test_mixed_explicit_and_default_weights():
    """NaN weights are 1/mp [MW/Hz], compared as numbers with explicit ones."""
    mp = cigre().droop.mp_hz_per_mw.values
    weights = np.array([np.nan, 0.0, 1.0 / mp[2], 3.0 / mp[3], np.nan, 0.0])
    net = cigre(participation=weights)
    run(net, "newton")
    w = np.where(np.isnan(weights), 1.0 / mp, weights)
    np.testing.assert_allclose(
        net.res_droop.p_shift_mw, w / w.sum() * net.res_island.p_shift_mw.iloc[0], rtol=1e-12
    )


@pytest.mark.parametrize("case", ["default", "participation", "p_max", "saturated"])
def test_against_primary_solve_with_shifted_set_points(case):
    """Independent construction: the net without secondary control but with p_ref moved by
    the reported shifts has the same steady state (f at the target where restored)."""
    make = {
        "default": cigre,
        "participation": lambda: cigre(participation=[1.0, 0.0, 2.0, 0.0, 0.0, 1.0]),
        "p_max": lambda: cigre(p_max_mw=[np.nan, np.nan, np.nan, 0.035, np.nan, np.nan]),
        "saturated": lambda: cigre(
            participation=[1.0, 0, 0, 1.0, 0, 0],
            p_max_mw=[0.05, np.nan, np.nan, 0.06, np.nan, np.nan],
        ),
    }[case]
    net = make()
    run(net, "newton")
    shifted = make()
    shifted.droop["p_ref_mw"] = shifted.droop.p_ref_mw + net.res_droop.p_shift_mw
    ppi.runpp_droop(shifted)
    if case != "saturated":
        assert net.res_island.restored.iloc[0]
        assert shifted.res_island.f_hz.iloc[0] == pytest.approx(50.0, abs=1e-9)
    assert shifted.res_island.f_hz.iloc[0] == pytest.approx(net.res_island.f_hz.iloc[0], abs=1e-9)
    np.testing.assert_allclose(shifted.res_bus.vm_pu, net.res_bus.vm_pu, atol=1e-10)
    np.testing.assert_allclose(shifted.res_bus.va_degree, net.res_bus.va_degree, atol=1e-8)
    np.testing.assert_allclose(shifted.res_droop.p_mw, net.res_droop.p_mw, atol=1e-10)
    np.testing.assert_allclose(shifted.res_droop.q_mvar, net.res_droop.q_mvar, atol=1e-10)


# ---------------------------------------------------------------------- newton vs nested
AGREEMENT_CASES = {
    "default": cigre,
    "participation": lambda: cigre(participation=[1.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
    "p_max on a participant": lambda: cigre(
        p_max_mw=[np.nan, np.nan, np.nan, 0.035, np.nan, np.nan]
    ),
    "f_ref above nominal": lambda: cigre(f_ref_hz=52.0),
    "sn and q limits": lambda: cigre(
        sn_mva=[0.05, np.nan, np.nan, 0.045, np.nan, np.nan],
        q_max_mvar=[np.nan, 0.01, np.nan, np.nan, np.nan, 0.01],
    ),
}


def _dependent_loads() -> pp.pandapowerNet:
    net = cigre()
    ppi.create_load_dependencies(
        net, net.load.index, vm_exponent_p=1.0, vm_exponent_q=2.0, kpf=2.0, kqf=-1.0
    )
    return net


def _voltage_holding() -> pp.pandapowerNet:
    net = cigre()
    net.droop.loc[3, "nq_pu_per_mvar"] = 0.0
    return net


AGREEMENT_CASES["frequency-dependent loads"] = _dependent_loads
AGREEMENT_CASES["voltage-holding unit"] = _voltage_holding


@pytest.mark.parametrize("case", list(AGREEMENT_CASES))
def test_newton_and_nested_agree(case):
    nets = solve_both(AGREEMENT_CASES[case])
    for net in nets.values():
        assert net.res_island.f_hz.iloc[0] == 50.0


def test_frequency_dependent_loads_at_an_off_nominal_target():
    """With kpf the load depends on f: restoring to 50.2 Hz changes the demand, and the
    shift covers exactly the load at 50.2 Hz plus losses."""
    nets = solve_both(_dependent_loads, secondary_f_hz=50.2)
    at_nominal = _dependent_loads()
    run(at_nominal, "newton")
    for net in nets.values():
        assert net.res_island.f_hz.iloc[0] == 50.2
        assert net.res_island.p_load_mw.iloc[0] > at_nominal.res_island.p_load_mw.iloc[0]
        assert balance_error_mw(net) < 2e-7


@pytest.mark.slow
def test_meshed_net_with_zip_loads_and_trafo():
    from conftest import meshed_mv_lv_net

    nets = solve_both(meshed_mv_lv_net, secondary_f_hz=50.05)
    for net in nets.values():
        assert net.res_island.f_hz.iloc[0] == 50.05
        assert net.res_island.restored.iloc[0]


# ---------------------------------------------------------------------- limits
def test_participant_at_p_max_gives_what_its_limit_leaves():
    nets = solve_both(lambda: cigre(p_max_mw=[np.nan, np.nan, np.nan, 0.035, np.nan, np.nan]))
    for net in nets.values():
        r = net.res_droop
        assert r.at_p_max.tolist() == [False, False, False, True, False, False]
        assert r.p_mw.at[3] == pytest.approx(0.035, abs=1e-12)
        # DG4's primary law at 50 Hz gives (51 - 50)/40 = 0.025 MW: its shift is 0.01 MW
        assert r.p_shift_mw.at[3] == pytest.approx(0.035 - 0.025, abs=1e-12)
        # the others share the rest in proportion to 1/mp
        others = [0, 1, 2, 4, 5]
        x = (r.p_shift_mw * net.droop.mp_hz_per_mw).loc[others]
        np.testing.assert_allclose(x, x.iloc[0], rtol=1e-10)
        assert net.res_island.restored.iloc[0]


def saturated_net() -> pp.pandapowerNet:
    """DG1 and DG4 alone participate and cannot cover the load at 50 Hz."""
    return cigre(
        participation=[1.0, 0, 0, 1.0, 0, 0], p_max_mw=[0.05, np.nan, np.nan, 0.06, np.nan, np.nan]
    )


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_all_participants_saturated_frequency_floats(algorithm):
    net = saturated_net()
    messages = run(net, algorithm)
    assert any("island 0 not restored to 50 Hz" in m for m in messages)
    isl = net.res_island.iloc[0]
    assert not isl.restored and isl.f_target_hz == 50.0
    primary = cigre(p_max_mw=[0.05, np.nan, np.nan, 0.06, np.nan, np.nan])
    ppi.runpp_droop(primary)
    assert primary.res_island.f_hz.iloc[0] < isl.f_hz < 50.0  # partly restored
    r = net.res_droop
    assert r.at_p_max.tolist() == [True, False, False, True, False, False]
    np.testing.assert_allclose(r.p_mw.loc[[0, 3]], [0.05, 0.06], atol=1e-12)
    # the others droop at the floating f; the participants' shift is what their limit leaves
    np.testing.assert_allclose(
        r.p_mw.loc[[1, 2, 4, 5]], primary_law_mw(net)[[1, 2, 4, 5]], atol=1e-9
    )
    d = net.droop
    np.testing.assert_allclose(
        r.p_shift_mw.loc[[0, 3]],
        [0.05, 0.06] - (d.f_ref_hz - isl.f_hz).loc[[0, 3]] / d.mp_hz_per_mw.loc[[0, 3]],
        atol=1e-9,
    )
    assert (r.p_shift_mw.loc[[1, 2, 4, 5]] == 0).all()
    # the same as primary droop with the two units pinned at p_max
    pinned = cigre(
        p_ref_mw=[1.0, 0, 0, 1.0, 0, 0], p_max_mw=[0.05, np.nan, np.nan, 0.06, np.nan, np.nan]
    )
    ppi.runpp_droop(pinned, algorithm=algorithm)
    assert pinned.res_island.f_hz.iloc[0] == pytest.approx(isl.f_hz, abs=1e-6)
    np.testing.assert_allclose(pinned.res_bus.vm_pu, net.res_bus.vm_pu, atol=1e-8)


def test_saturated_newton_and_nested_agree():
    solve_both(saturated_net)


def test_losses_push_the_participants_over_their_limits():
    """Lossless, DG1 + DG4 can restore 50 Hz (limits 0.1198 MW against 0.1188 MW needed),
    with the losses they cannot: Newton's active set moves to the floating f."""
    nets = solve_both(
        lambda: cigre(
            participation=[1.0, 0, 0, 1.0, 0, 0],
            p_max_mw=[0.05, np.nan, np.nan, 0.0698, np.nan, np.nan],
        )
    )
    for net in nets.values():
        assert not net.res_island.restored.iloc[0]
        assert 49.98 < net.res_island.f_hz.iloc[0] < 50.0
    assert nets["newton"].res_droop_history.limit_pass.max() == 2


def test_surplus_participants_at_p_min_frequency_above_target():
    nets = solve_both(
        lambda: cigre(
            f_ref_hz=52.0,
            participation=[1.0, 0, 0, 1.0, 0, 0],
            p_min_mw=[0.03, np.nan, np.nan, 0.03, np.nan, np.nan],
        )
    )
    for net in nets.values():
        assert not net.res_island.restored.iloc[0]
        assert net.res_island.f_hz.iloc[0] > 50.0
        assert net.res_droop.at_p_min.tolist() == [True, False, False, True, False, False]
        assert (net.res_droop.p_shift_mw.loc[[0, 3]] < 0).all()


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_nobody_can_balance_is_infeasible(algorithm):
    net = cigre(participation=[1.0, 0, 0, 1.0, 0, 0], p_max_mw=0.03)
    before = input_tables_json(net)
    with pytest.raises(ppi.IslandInfeasible) as info:
        ppi.runpp_droop(net, algorithm=algorithm, secondary="frequency")
    assert info.value.shortfall_mw > 0.013
    assert not net.converged
    assert input_tables_json(net) == before


# ---------------------------------------------------------------------- several islands
def test_per_island_targets_sequence():
    nets = solve_both(two_island_net, secondary_f_hz=[50.1, 50.0])
    for net in nets.values():
        assert net.res_island.f_hz.tolist() == [50.1, 50.0]
        assert net.res_island.f_target_hz.tolist() == [50.1, 50.0]
        assert net.res_island.restored.all()
        r = net.res_droop
        # island 0: units 0 and 1 share by 1/mp (20 and 40 Hz/MW), island 1: unit 2 alone
        assert r.p_shift_mw.at[0] == pytest.approx(2 * r.p_shift_mw.at[1], rel=1e-12)
        # each island's shift from element data: its loads' draw and line losses minus
        # its units' primary laws at its f (pandapower's res_load / res_line)
        isl_of_bus = {b: k for k, buses in enumerate(([0, 1, 2, 3], [4, 5, 6, 7])) for b in buses}
        d = net.droop
        f_unit = net.res_island.f_hz.values[[isl_of_bus[b] for b in d.bus]]
        primary = d.p_ref_mw + (d.f_ref_hz - f_unit) / d.mp_hz_per_mw
        load_isl = net.load.bus.map(isl_of_bus)
        line_isl = net.line.from_bus.map(isl_of_bus)
        for k in (0, 1):
            supplied = (
                net.res_load.p_mw[load_isl == k].sum() + net.res_line.pl_mw[line_isl == k].sum()
            )
            unit_k = np.array([isl_of_bus[b] == k for b in d.bus])
            assert net.res_island.p_shift_mw.at[k] == pytest.approx(
                supplied - primary[unit_k].sum(), abs=1e-6
            )


def test_per_island_targets_mapping_and_opt_out():
    nets = solve_both(two_island_net, secondary_f_hz={1: 50.2})
    for net in nets.values():
        assert net.res_island.f_hz.tolist() == [50.0, 50.2]  # unnamed island: net.f_hz
    primary = two_island_net()
    ppi.runpp_droop(primary)
    for algorithm in ALGORITHMS:
        net = two_island_net()
        assert not run(net, algorithm, secondary_f_hz=[np.nan, 50.0])  # island 0 left out
        isl = net.res_island
        assert isl.f_hz.iloc[0] == pytest.approx(primary.res_island.f_hz.iloc[0], abs=1e-6)
        assert np.isnan(isl.f_target_hz.iloc[0]) and not isl.restored.iloc[0]
        assert isl.f_hz.iloc[1] == 50.0 and isl.restored.iloc[1]
        assert (net.res_droop.p_shift_mw.loc[[0, 1]] == 0).all()


def test_one_island_restored_the_other_saturated():
    def make():
        net = two_island_net()
        net.droop.loc[2, "p_max_mw"] = 0.06  # island 1 needs about 0.081 MW
        ppi.create_droop(
            net, 5, mp_hz_per_mw=30.0, nq_pu_per_mvar=3.0, f_ref_hz=50.4, participation=0.0
        )  # primary droop only
        return net

    nets = solve_both(make, secondary_f_hz=[50.1, 50.0])
    for net in nets.values():
        isl = net.res_island
        assert isl.restored.tolist() == [True, False]
        assert isl.f_hz.iloc[0] == 50.1
        assert isl.f_hz.iloc[1] < 49.85  # unit 2 at its p_max: f floats on unit 3's droop
        assert net.res_droop.at_p_max.tolist() == [False, False, True, False]
        assert net.res_droop.p_shift_mw.at[3] == 0
    with pytest.warns(UserWarning, match="island 1 not restored to 50 Hz"):
        ppi.runpp_droop(make(), secondary="frequency", secondary_f_hz=[50.1, 50.0])


# ---------------------------------------------------------------------- isochronous units
def iso_net(**dg4) -> pp.pandapowerNet:
    net = cigre()
    net.droop.loc[3, "mp_hz_per_mw"] = 0.0
    net.droop.loc[3, "f_ref_hz"] = 50.0
    for column, value in dg4.items():
        net.droop.loc[3, column] = value
    return net


def test_isochronous_unit_already_restores():
    nets = solve_both(iso_net)
    for net in nets.values():
        assert net.res_island.f_hz.iloc[0] == 50.0 and net.res_island.restored.iloc[0]
        assert (net.res_droop.p_shift_mw == 0).all()


def test_isochronous_unit_at_its_limit_is_not_restored():
    nets = solve_both(lambda: iso_net(p_max_mw=0.06))
    for net in nets.values():
        assert not net.res_island.restored.iloc[0]
        assert net.res_island.f_hz.iloc[0] < 50.0


def test_target_contradicting_an_isochronous_unit_is_refused():
    net = iso_net()
    before = input_tables_json(net)
    with pytest.raises(
        ppi.DroopInputError,
        match=r"net\.droop row 3, column 'f_ref_hz': secondary frequency "
        r"control asks for 50\.1 Hz",
    ):
        ppi.runpp_droop(net, secondary="frequency", secondary_f_hz=50.1)
    assert input_tables_json(net) == before


# ---------------------------------------------------------------------- results, inputs
def test_without_secondary_the_new_columns_are_neutral():
    net = cigre()
    ppi.runpp_droop(net)
    assert (net.res_droop.p_shift_mw == 0).all()
    assert net.res_island.f_target_hz.isna().all()
    assert not net.res_island.restored.any()
    assert net.res_island.p_shift_mw.iloc[0] == 0


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_user_net_unchanged(algorithm):
    net = saturated_net()
    before = input_tables_json(net)
    p_ref = net.droop.p_ref_mw.copy()
    run(net, algorithm)
    assert input_tables_json(net) == before
    assert (net.droop.p_ref_mw == p_ref).all()
    # a second call gives the same result (no shift carried over)
    f = net.res_island.f_hz.iloc[0]
    run(net, algorithm)
    assert net.res_island.f_hz.iloc[0] == pytest.approx(f, abs=1e-9)


def test_old_net_without_participation_column():
    net = cigre()
    net.droop = net.droop.drop(columns=["participation"])
    run(net, "newton")
    assert net.res_island.f_hz.iloc[0] == 50.0
    reference = cigre()
    run(reference, "newton")
    np.testing.assert_allclose(net.res_droop.p_shift_mw, reference.res_droop.p_shift_mw, atol=1e-15)


def test_create_droop_participation_keyword():
    net = empty_network()
    b = pp.create_bus(net, 0.4)
    i = ppi.create_droop(net, b, 50.0, 4.0, participation=2.5)
    j = ppi.create_droop_from_limits(net, b, 0.04, 0.02, 51.0, 49.0, 1.05, 0.95, participation=0.0)
    k = ppi.create_droop(net, b, 50.0, 4.0)
    assert net.droop.participation.loc[[i, j]].tolist() == [2.5, 0.0]
    assert np.isnan(net.droop.participation.at[k])
    assert str(net.droop.participation.dtype) == "float64"
    idx = ppi.create_droops(net, [b, b], 50.0, 4.0, participation=[1.0, np.nan])
    assert net.droop.participation.at[idx[0]] == 1.0
    assert np.isnan(net.droop.participation.at[idx[1]])
    clone = pp.from_json_string(pp.to_json(net))
    np.testing.assert_array_equal(clone.droop.participation, net.droop.participation)


# ---------------------------------------------------------------------- validation
def refused(net, match, **kwargs):
    before = input_tables_json(net)
    with pytest.raises(ppi.DroopInputError, match=match) as info:
        ppi.runpp_droop(net, **kwargs)
    assert not net.converged
    assert input_tables_json(net) == before
    return info.value


@pytest.mark.parametrize("value", [-1.0, np.inf, "half", True])
def test_bad_participation(value):
    net = cigre()
    if not isinstance(value, float):
        net.droop["participation"] = net.droop.participation.astype(object)
    net.droop.loc[4, "participation"] = value
    err = refused(net, r"net\.droop row 4, column 'participation': must be", secondary="frequency")
    assert (err.table, err.row, err.column) == ("droop", 4, "participation")


def test_island_without_participant_refused():
    net = two_island_net()
    net.droop["participation"] = [1.0, 1.0, 0.0]
    refused(
        net, r"net\.droop row 2, column 'participation': no unit of island 1", secondary="frequency"
    )
    ppi.runpp_droop(net, secondary="frequency", secondary_f_hz=[50.0, np.nan])  # left out
    assert net.res_island.restored.tolist() == [True, False]


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"secondary": "voltage"}, r"option 'secondary': unknown secondary control 'voltage'"),
        ({"secondary": True}, r"option 'secondary': unknown"),
        ({"secondary_f_hz": 50.0}, r"option 'secondary_f_hz': a frequency target needs"),
        (
            {"secondary": "frequency", "secondary_f_hz": [50.0, 50.0]},
            r"option 'secondary_f_hz': 2 values for 1 energised island",
        ),
        ({"secondary": "frequency", "secondary_f_hz": 314.16}, r"outside the plausible band"),
        ({"secondary": "frequency", "secondary_f_hz": np.inf}, r"outside the plausible band"),
        ({"secondary": "frequency", "secondary_f_hz": "50"}, r"must be None, a number"),
        ({"secondary": "frequency", "secondary_f_hz": {3: 50.0}}, r"3 is not an island number"),
        ({"secondary": "frequency", "secondary_f_hz": [None]}, r"island 0: must be a number"),
    ],
)
def test_bad_secondary_options(kwargs, match):
    err = refused(cigre(), match, **kwargs)
    assert err.table is None and err.column in ("secondary", "secondary_f_hz")


def test_run_timeseries_with_secondary_control():
    """``secondary`` passes through pandapower's run_timeseries(**kwargs): f stays at the
    target at every step while the shift follows the load."""
    from pandapower.timeseries import OutputWriter, run_timeseries

    net = cigre()
    steps = 4
    profile = np.array([0.6, 0.8, 1.0, 0.7])
    control_load_p(net, profile)
    ow = OutputWriter(net, time_steps=range(steps), log_variables=[])
    ow.log_variable("res_island", "f_hz", index=[0])
    ow.log_variable("res_island", "p_shift_mw", index=[0])
    run_timeseries(
        net, time_steps=range(steps), run=ppi.runpp_droop, verbose=False, secondary="frequency"
    )
    np.testing.assert_array_equal(ow.output["res_island.f_hz"][0].values, 50.0)
    shift = ow.output["res_island.p_shift_mw"][0].values
    assert np.all(np.sign(np.diff(shift)) == np.sign(np.diff(profile)))


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_random_participation_and_limits_newton_and_nested_agree(seed):
    """Drawn weights (some 0, some NaN) and p_max limits on the CIGRE island."""
    rng = np.random.default_rng(seed)
    weights = rng.choice([0.0, np.nan, 0.5, 1.0, 3.0], size=6)
    weights[rng.integers(6)] = 1.0  # at least one participant
    p_max = np.where(rng.random(6) < 0.5, rng.uniform(0.03, 0.06, 6), np.nan)
    nets = solve_both(lambda: cigre(participation=weights, p_max_mw=p_max))
    for algorithm, net in nets.items():
        r = net.res_droop
        # participants on their laws share one signal by weight, on recovered injections
        assert_reference(net, algorithm)
        assert (r.p_shift_mw.values[weights == 0] == 0).all()
