"""The model features together: virtual impedance, secondary control, series R-L loads, PV
gens with Q limits and grid connection, in one net, both algorithms.

Each feature is tested on its own in its own file; this checks that they compose: the two
algorithms agree and each feature's defining property still holds with the others on.
"""

import copy
import warnings

import numpy as np
import pandapower as pp
import pytest
from helpers import assert_reference

import pp_islanded as ppi

GEN_BUS, GEN_VM = 9, 1.0


def combined_net(pcc_closed: bool, gen: bool) -> pp.pandapowerNet:
    net = ppi.networks.cigre_lv_residential_grid_connected(pcc_closed=pcc_closed)
    net.droop["x_virtual_ohm"] = 0.1
    net.droop["r_virtual_ohm"] = 0.01
    net.droop.loc[3, "p_max_mw"] = 0.035
    net.load["const_z_p_percent"] = 50.0
    net.load["const_z_q_percent"] = 50.0
    if gen:
        pp.create_gen(net, GEN_BUS, p_mw=0.02, vm_pu=GEN_VM, min_q_mvar=-0.01, max_q_mvar=0.01)
    return net


OPTIONS = dict(secondary="frequency", load_z_model="series_rl", enforce_q_lims=True)


@pytest.fixture(
    scope="module",
    params=[(True, True), (False, False), (False, True)],
    ids=["grid-connected+gen", "islanded", "islanded+gen"],
)
def solved(request):
    closed, gen = request.param
    out = {}
    for algorithm in ("newton", "nested"):
        net = combined_net(closed, gen)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the PCC bus alone is an island of its own
            ppi.runpp_droop(net, algorithm=algorithm, **OPTIONS)
        out[algorithm] = net
    return closed, gen, out


def test_algorithms_agree(solved):
    _, _, out = solved
    a, b = out["newton"], out["nested"]
    assert a.converged and b.converged
    np.testing.assert_allclose(b.res_island.f_hz, a.res_island.f_hz, rtol=0, atol=1e-6)
    np.testing.assert_allclose(b.res_bus.vm_pu, a.res_bus.vm_pu, rtol=0, atol=1e-6)
    for column in ("p_mw", "q_mvar", "p_internal_mw", "vm_internal_pu", "p_shift_mw"):
        np.testing.assert_allclose(b.res_droop[column], a.res_droop[column], rtol=0, atol=1e-6)
    np.testing.assert_allclose(b.res_load.q_mvar, a.res_load.q_mvar, rtol=0, atol=1e-6)


@pytest.mark.parametrize("algorithm", ["newton", "nested"])
def test_each_feature_holds(solved, algorithm):
    closed, gen, out = solved
    net = out[algorithm]
    isl = net.res_island
    main = int(net.res_droop.island.iloc[0])
    # every island at 50 Hz: grid-connected ones by the grid, the others by secondary
    # control, which shifts the units' set-points only where no grid holds f
    np.testing.assert_allclose(isl.f_hz, 50.0, rtol=0, atol=1e-9)
    assert isl.restored.all()
    assert isl.grid_connected.iloc[main] == closed
    shift = net.res_droop.p_shift_mw
    if closed:  # at 50 Hz DG4's law asks for 25 kW, within its p_max
        assert np.all(shift == 0.0)
        assert not net.res_droop.at_p_max.any()
    else:  # restoring 50 Hz takes DG4 to its p_max of 35 kW (unless the gen's 20 kW help)
        assert isl.p_shift_mw.iloc[main] > 0.03
        assert net.res_droop.at_p_max.tolist() == [False, False, False, not gen, False, False]
        # the shift follows 1/mp among the units on their laws (DG4 sits at p_max)
        free = ~net.res_droop.at_p_max
        share = (shift * net.droop.mp_hz_per_mw)[free]
        np.testing.assert_allclose(share, share.iloc[0], rtol=1e-6)
    # virtual impedance: the droop laws hold at the internal source, the terminal gets
    # S_int - |I|^2 Z_v (reactive: Q_t < Q_int)
    r = net.res_droop
    assert_reference(net, algorithm, load_z_model="series_rl")
    assert np.all(r.q_mvar < r.q_internal_mvar)
    # series R-L loads below/at f_nom: at 50 Hz they draw exactly the |V|^2 law
    vm = net.res_bus.vm_pu.loc[net.load.bus].values
    p0 = net.load.p_mw.values * net.load.scaling.values
    np.testing.assert_allclose(
        net.res_load.p_mw.values, p0 * (0.5 + 0.5 * vm**2), rtol=0, atol=1e-9
    )
    if gen:
        q = net.res_gen.q_mvar.iloc[0]
        at_limit = abs(abs(q) - 0.01) < 1e-9
        held = abs(net.res_bus.vm_pu.at[GEN_BUS] - GEN_VM) < 1e-9
        assert held or at_limit
        assert -0.01 - 1e-9 <= q <= 0.01 + 1e-9
        assert net.res_gen.p_mw.iloc[0] == pytest.approx(0.02, abs=1e-12)


def test_user_net_unchanged_by_combined_call():
    from conftest import input_tables_json

    net = combined_net(False, True)
    before = input_tables_json(net)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ppi.runpp_droop(copy.deepcopy(net), **OPTIONS)
        ppi.runpp_droop(net, **OPTIONS)
    assert input_tables_json(net) == before
