"""runpp_droop with the coupled Newton solver: the published case, laws, balances, results."""

import copy

import numpy as np
import pandapower as pp
import pytest
from conftest import input_tables_json
from helpers import assert_reference
from pandapower.auxiliary import LoadflowNotConverged

import pp_islanded as ppi


def assert_psim(net, f_tol_hz, p_tol_kw, q_tol_kvar):
    ref = ppi.networks.cigre_lv_psim_reference()
    assert abs(net.res_island.f_hz.iloc[0] - ref["f_hz"]) <= f_tol_hz
    for idx, unit in zip(net.droop.index, ref["units"], strict=True):
        assert abs(net.res_droop.p_mw.at[idx] * 1e3 - unit["p_kw"]) <= p_tol_kw, unit
        assert abs(net.res_droop.q_mvar.at[idx] * 1e3 - unit["q_kvar"]) <= q_tol_kvar, unit


@pytest.mark.parametrize("init", ["auto", "flat"])
def test_cigre_reproduces_published_psim_steady_state(cigre, init):
    ppi.runpp_droop(cigre, init=init)
    assert cigre.converged
    # the acceptance bounds, and the reference page's "correct solution" bounds
    assert_psim(cigre, 2e-4, 0.01, 0.01)
    tol = ppi.networks.cigre_lv_psim_reference()["tolerance"]
    assert_psim(cigre, tol["f_hz"], tol["p_kw"], tol["q_kvar"])


def test_quadratic_convergence_from_flat_start(cigre):
    ppi.runpp_droop(cigre, init="flat")
    mis = cigre.res_droop_history.max_mismatch_mva.values
    assert len(mis) - 1 <= 8
    # quadratic: log(e_k+1) / log(e_k) ~ 2 on the last steps above round-off
    e = mis[(mis > 1e-12)] / cigre.sn_mva
    assert len(e) >= 3
    orders = np.log(e[2:]) / np.log(e[1:-1])
    assert orders[-1] > 1.7


def test_droop_laws_and_bus_balance_hold(meshed):
    ppi.runpp_droop(meshed)
    d, r = meshed.droop, meshed.res_droop
    # the laws on the injections the frozen pandapower re-solve recovers
    assert_reference(meshed, "newton")
    np.testing.assert_allclose(r.vm_pu, meshed.res_bus.vm_pu.loc[d.bus].values)
    # the sum of bus consumption equals minus the branch losses
    losses = meshed.res_line.pl_mw.sum() + meshed.res_trafo.pl_mw.sum()
    assert meshed.res_bus.p_mw.sum() == pytest.approx(-losses, abs=1e-8)
    assert meshed.res_island.p_loss_mw.iloc[0] == pytest.approx(losses, abs=1e-9)
    qlosses = meshed.res_line.ql_mvar.sum() + meshed.res_trafo.ql_mvar.sum()
    assert meshed.res_bus.q_mvar.sum() == pytest.approx(-qlosses, abs=1e-8)
    assert meshed.res_island.ref_bus.iloc[0] == d.bus.iloc[0]
    assert meshed.res_bus.va_degree.at[d.bus.iloc[0]] == 0.0


def test_trafo_models_and_inits_agree_with_each_other(meshed):
    ppi.runpp_droop(meshed, init="flat")
    vm_flat = meshed.res_bus.vm_pu.copy()
    ppi.runpp_droop(meshed, init="results")
    assert len(meshed.res_droop_history) <= 2
    np.testing.assert_allclose(meshed.res_bus.vm_pu, vm_flat, atol=1e-9)
    ppi.runpp_droop(meshed, trafo_model="pi")
    assert np.abs(meshed.res_bus.vm_pu - vm_flat).max() < 1e-3  # close, but another model
    assert np.abs(meshed.res_bus.vm_pu - vm_flat).max() > 1e-9


def test_two_islands_have_their_own_frequency(two_islands):
    ppi.runpp_droop(two_islands)
    res = two_islands.res_island
    assert len(res) == 2 and res.f_hz.iloc[0] != pytest.approx(res.f_hz.iloc[1])
    assert res.n_droop.tolist() == [2, 1]
    # island 1 has one unit: it alone balances its load and losses
    p1 = res.p_load_mw.iloc[1] + res.p_loss_mw.iloc[1]
    assert two_islands.res_droop.p_mw.iloc[2] == pytest.approx(p1, abs=1e-9)
    assert res.f_hz.iloc[1] == pytest.approx(50.4 - 25.0 * p1, abs=1e-8)


def test_island_without_droop_unit_is_de_energised_with_warning(two_islands):
    two_islands.droop.loc[2, "in_service"] = False
    dead = [4, 5, 6, 7]
    # the buses as plain numbers (no numpy reprs such as np.int64(4))
    with pytest.warns(UserWarning, match=r"de-energised \(NaN results\): \[4, 5, 6, 7\]$"):
        ppi.runpp_droop(two_islands)
    assert len(two_islands.res_island) == 1
    assert two_islands.res_bus.vm_pu.loc[dead].isna().all()
    assert (two_islands.res_load.p_mw[two_islands.load.bus.isin(dead)] == 0).all()
    assert two_islands.res_droop.p_mw.at[2] == 0 and two_islands.res_droop.island.at[2] == -1


def test_no_convergence_raises_and_leaves_no_results(cigre):
    ppi.runpp_droop(cigre)
    before = input_tables_json(cigre)
    with pytest.raises(ppi.IslandedNotConverged) as info:
        ppi.runpp_droop(cigre, max_iteration=1, init="flat")
    err = info.value
    assert isinstance(err, LoadflowNotConverged)
    assert err.iterations == 1 and err.max_mismatch_mva > 1e-8 and len(err.f_hz) == 1
    assert err.worst_bus in cigre.bus.index and err.hint
    assert not cigre.converged
    assert cigre.res_bus.vm_pu.isna().all() and len(cigre.res_droop) == 0
    assert len(cigre.res_island) == 0 and cigre.res_line.p_from_mw.isna().all()
    assert input_tables_json(cigre) == before
    ppi.runpp_droop(cigre)  # a call after a failed one is unaffected by it
    assert_psim(cigre, 2e-4, 0.01, 0.01)


def test_net_is_unchanged_and_results_deterministic(meshed):
    before = input_tables_json(meshed)
    ppi.runpp_droop(meshed)
    first = copy.deepcopy(meshed.res_bus)
    ppi.runpp_droop(meshed)
    assert input_tables_json(meshed) == before
    pd_equal = first.equals(meshed.res_bus)
    assert pd_equal


@pytest.mark.parametrize("table", ["ext_grid", "gen"])
def test_slack_elements_make_the_island_grid_connected(cigre, table):
    """(Refused before grid-connected operation existed; see tests/test_grid_connected.py.)"""
    bus = cigre.bus.index[0]
    if table == "ext_grid":
        pp.create_ext_grid(cigre, bus)
    else:
        pp.create_gen(cigre, bus, p_mw=0.01, slack=True)
    ppi.runpp_droop(cigre)
    assert cigre.res_island.grid_connected.iloc[0]
    assert cigre.res_island.f_hz.iloc[0] == cigre.f_hz
    cigre[table].in_service = False
    ppi.runpp_droop(cigre)
    assert cigre.converged and not cigre.res_island.grid_connected.iloc[0]


def test_results_tables_mean_what_pandapower_means(meshed):
    ppi.runpp_droop(meshed)
    lf = meshed.res_line
    # current from the power flow and the from-bus voltage
    vm = meshed.res_bus.vm_pu.loc[meshed.line.from_bus].values
    vn = meshed.bus.vn_kv.loc[meshed.line.from_bus].values
    s = np.hypot(lf.p_from_mw, lf.q_from_mvar).values
    np.testing.assert_allclose(lf.i_from_ka, s / (np.sqrt(3) * vm * vn), rtol=1e-9)
    # shunts follow their frequency law: capacitor ~ f, reactor ~ 1/f
    f = meshed.res_island.f_hz.iloc[0]
    vm_sh = meshed.res_bus.vm_pu.loc[meshed.shunt.bus].values
    expected = (
        meshed.shunt.q_mvar.values
        * vm_sh**2
        * np.where(meshed.shunt.q_mvar.values < 0, f / 50.0, 50.0 / f)
    )
    np.testing.assert_allclose(meshed.res_shunt.q_mvar, expected, rtol=1e-12)
    # the droop units appear in res_bus like sgens
    bus0 = meshed.droop.bus.iloc[0]
    load_p = meshed.res_load.p_mw[meshed.load.bus == bus0].sum()
    assert meshed.res_bus.p_mw.at[bus0] == pytest.approx(
        load_p
        + meshed.res_shunt.p_mw[meshed.shunt.bus == bus0].sum()
        - meshed.res_droop.p_mw.iloc[0],
        abs=1e-12,
    )


def test_the_slot_map_names_every_unknown():
    """The isochronous unit's P takes its island's f slot, the nq = 0 unit's Q its bus's
    |V| slot; one slot per angle (all but the reference), |V| and f."""
    from pp_islanded.newton.solve import start_state
    from pp_islanded.newton.unknowns import Unknowns

    net = ppi.networks.cigre_lv_residential_island()
    net.droop.loc[2, "mp_hz_per_mw"] = 0.0
    net.droop.loc[4, "nq_pu_per_mvar"] = 0.0
    model = ppi.build_model(net)
    slots = Unknowns(model)
    names = slots.names(start_state(model, slots, "auto", None, 1e-10))
    nb = model.n_bus
    assert len(names) == (nb - 1) + nb + 1
    assert names[-1] == "P_droop[2]"
    held = model.units.bus[4]
    assert names[(nb - 1) + held] == "Q_droop[4]"
    assert sum(n.startswith("va[") for n in names) == nb - 1
