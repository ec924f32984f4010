"""The block path of run_batch with held slots: isochronous units (their P the unknown of the
island's f slot), voltage-holding units (their Q that of the bus's |V| slot), secondary
control (the signal that of f), on and off their limits, and ext_grids and PV gens (their
P and Q those of the slack's and gens' slots). Every step equals a separate cold
runpp_droop of it on a deepcopy of the net (expected values from runpp_droop only)."""

from __future__ import annotations

import numpy as np
import pandapower as pp
import pandas as pd
from test_batch_block import TOL, assert_steps_equal, load_profiles, paths

import pp_islanded as ppi

STEPS = 30
DG1, DG3, DG4 = 0, 2, 3  # net.droop rows of the CIGRE island


def run(net, profiles, **kwargs):
    res = ppi.run_batch(net, profiles, progress=False, **TOL, **kwargs)
    assert res["converged"].all()
    return res


def test_an_isochronous_unit_takes_the_block_path(cigre):
    """DG4 isochronous, its f_ref moved per step by a profile: every island frequency is
    that step's f_ref exactly, DG4 carries the rest."""
    cigre.droop.loc[DG4, "mp_hz_per_mw"] = 0.0
    profiles = load_profiles(cigre, STEPS, seed=11)
    f_ref = 50.0 + 0.02 * np.random.default_rng(3).random(STEPS)
    profiles["droop.f_ref_hz"] = pd.DataFrame(f_ref[:, None], profiles["load.p_mw"].index, [DG4])
    res = run(cigre, profiles)
    assert paths(res) == {"block": STEPS - 1, "single": 1}
    np.testing.assert_array_equal(res["res_island.f_hz"][0].to_numpy(), f_ref)
    solved = assert_steps_equal(cigre, profiles, res, **TOL)
    p4 = np.array([one.res_droop.p_mw[DG4] for one in solved])
    assert np.ptp(p4) > 0.05  # the isochronous unit takes the load changes


def test_an_isochronous_unit_at_its_p_limit_in_some_steps(cigre):
    """DG4 isochronous with p_max_mw = 0.09: in the heavier steps it holds its limit and the
    island's f drops below f_ref (the f slot is f again), in the others it holds f."""
    cigre.droop.loc[DG4, "mp_hz_per_mw"] = 0.0
    cigre.droop.loc[DG4, "f_ref_hz"] = 50.0
    cigre.droop.loc[DG4, "p_max_mw"] = 0.09
    profiles = load_profiles(cigre, STEPS, seed=12, spread=(0.5, 1.5))
    res = run(cigre, profiles)
    assert paths(res) == {"block": STEPS - 1, "single": 1}
    solved = assert_steps_equal(cigre, profiles, res, **TOL)
    f = res["res_island.f_hz"][0].to_numpy()
    p4 = np.array([one.res_droop.p_mw[DG4] for one in solved])
    limited = f < 50.0 - 1e-6
    assert limited.sum() >= 3 and (~limited).sum() >= 3
    np.testing.assert_allclose(p4[limited], 0.09, rtol=0, atol=1e-9)
    assert np.all(p4[~limited] < 0.09 + 1e-9) and np.all(f[~limited] == 50.0)


def test_a_voltage_holding_unit_takes_the_block_path_on_and_off_its_q_limit(cigre):
    """DG3 holds |V| at its vm_ref (moved per step) while its Q stays below q_max_mvar,
    and holds q_max with its |V| free in the steps that need more."""
    cigre.droop.loc[DG3, "nq_pu_per_mvar"] = 0.0
    cigre.droop.loc[DG3, "q_max_mvar"] = 0.03
    profiles = load_profiles(cigre, STEPS, seed=13, spread=(0.5, 1.5))
    vm_ref = 0.96 + 0.01 * np.random.default_rng(4).random(STEPS)
    profiles["droop.vm_ref_pu"] = pd.DataFrame(vm_ref[:, None], profiles["load.p_mw"].index, [DG3])
    res = run(cigre, profiles)
    assert paths(res) == {"block": STEPS - 1, "single": 1}
    solved = assert_steps_equal(cigre, profiles, res, **TOL)
    q3 = np.array([one.res_droop.q_mvar[DG3] for one in solved])
    vm3 = np.array([one.res_droop.vm_pu[DG3] for one in solved])
    limited = np.isclose(q3, 0.03, rtol=0, atol=1e-9)
    assert limited.sum() >= 3 and (~limited).sum() >= 3
    np.testing.assert_allclose(vm3[~limited], vm_ref[~limited], rtol=0, atol=1e-12)
    assert np.all(vm3[limited] < vm_ref[limited])


def test_secondary_control_takes_the_block_path_with_a_participant_at_its_limit(cigre):
    """secondary="frequency": f held at 50 Hz by the signal; DG1 (a participant) reaches
    its p_max_mw in the heavier steps and the others take its share."""
    cigre.droop.loc[DG1, "p_max_mw"] = 0.035
    profiles = load_profiles(cigre, STEPS, seed=14, spread=(0.5, 1.5))
    res = run(cigre, profiles, secondary="frequency")
    assert paths(res) == {"block": STEPS - 1, "single": 1}
    solved = assert_steps_equal(cigre, profiles, res, secondary="frequency", **TOL)
    np.testing.assert_allclose(res["res_island.f_hz"][0], 50.0, rtol=0, atol=1e-9)
    p1 = np.array([one.res_droop.p_mw[DG1] for one in solved])
    limited = np.isclose(p1, 0.035, rtol=0, atol=1e-9)
    assert limited.sum() >= 3 and (~limited).sum() >= 3


def test_secondary_control_released_where_its_participants_are_at_their_limits(cigre):
    """Participants DG1 and DG2 only, both with a p_max_mw: in the heavier steps both sit at
    their limits, secondary control lets f go and the other units droop below 50 Hz."""
    cigre.droop["participation"] = [1.0, 1.0, 0.0, 0.0, 0.0, 0.0]
    cigre.droop.loc[[DG1, 1], "p_max_mw"] = [0.06, 0.06]
    profiles = load_profiles(cigre, STEPS, seed=15, spread=(0.5, 1.5))
    res = run(cigre, profiles, secondary="frequency")
    assert paths(res) == {"block": STEPS - 1, "single": 1}
    assert_steps_equal(cigre, profiles, res, secondary="frequency", **TOL)
    f = res["res_island.f_hz"][0].to_numpy()
    released = f < 50.0 - 1e-6
    assert released.sum() >= 3 and (~released).sum() >= 3


def test_held_slots_in_two_islands(two_islands):
    """An isochronous unit in one island, secondary control in the other."""
    net = two_islands
    first = net.droop.index[0]
    net.droop.loc[first, ["mp_hz_per_mw", "f_ref_hz"]] = [0.0, 50.0]
    profiles = load_profiles(net, STEPS, seed=16)
    res = run(net, profiles, secondary="frequency")
    assert paths(res) == {"block": STEPS - 1, "single": 1}
    assert_steps_equal(net, profiles, res, secondary="frequency", **TOL)


def test_a_grid_connected_island_takes_the_block_path():
    """The CIGRE feeder behind its ext_grid (f held at f_nom, the slack's P the f slot's
    unknown), DG4 on base load (mp = 0 in a grid-connected island: P = p_ref)."""
    net = ppi.networks.cigre_lv_residential_grid_connected()
    net.droop.loc[DG4, ["mp_hz_per_mw", "p_ref_mw"]] = [0.0, 0.02]
    profiles = load_profiles(net, STEPS, seed=17)
    res = run(net, profiles)
    assert paths(res) == {"block": STEPS - 1, "single": 1}
    solved = assert_steps_equal(net, profiles, res, **TOL)
    p_grid = np.array([one.res_ext_grid.p_mw.sum() for one in solved])
    assert np.ptp(p_grid) > 0.05  # the grid takes the load changes
    np.testing.assert_allclose(res["res_droop.p_mw"][DG4], 0.02, rtol=0, atol=1e-9)


def test_a_pv_gen_in_a_droop_island_takes_the_block_path(cigre):
    """A PV gen holds |V| at its bus (its Q the |V| slot's unknown) beside the droop units;
    an isochronous unit holds f."""
    pp.create_gen(cigre, cigre.droop.bus[4], p_mw=0.02, vm_pu=0.97)
    cigre.droop.loc[DG4, "mp_hz_per_mw"] = 0.0
    profiles = load_profiles(cigre, STEPS, seed=18)
    res = run(cigre, profiles)
    assert paths(res) == {"block": STEPS - 1, "single": 1}
    assert_steps_equal(cigre, profiles, res, **TOL)
    bus = cigre.droop.bus[4]
    np.testing.assert_allclose(res["res_bus.vm_pu"][bus], 0.97, rtol=0, atol=1e-12)
