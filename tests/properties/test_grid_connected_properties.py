"""Property-based tests over random grid-connected feeders (hypothesis; ``max_examples``
from the ``ci`` / ``thorough`` profiles of tests/conftest.py via HYPOTHESIS_PROFILE).
Strict: a failed solve fails the test; the reference is the frozen pandapower re-solve of
tests/helpers.py."""

from __future__ import annotations

import copy

import numpy as np
import pandapower as pp
import pytest
from helpers import assert_algorithms_agree, assert_reference, solve
from hypothesis import given
from hypothesis import strategies as st
from strategies import empty_network

import pp_islanded as ppi


@st.composite
def grid_feeders(draw):
    """A random LV feeder (0.4 kV, radial, 4..30 buses, loads of 1..8 kW: voltages within a
    few percent, as LV feeders are operated) whose bus 0 holds an ext_grid, with
    1..6 droop units (random gains and set-points, sometimes p_max) and 0..2 PV gens (their
    vm_pu within 2e-3 pu of the bus voltage without them)."""
    n = draw(st.integers(4, 30))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    net = empty_network(50.0)
    buses = [pp.create_bus(net, 0.4) for _ in range(n)]
    for i in range(1, n):
        pp.create_line_from_parameters(
            net,
            buses[int(rng.integers(0, i))],
            buses[i],
            float(rng.uniform(0.01, 0.1)),
            float(rng.uniform(0.1, 0.8)),
            float(rng.uniform(0.05, 0.3)),
            float(rng.uniform(0.0, 300.0)),
            0.3,
        )
    pp.create_ext_grid(
        net,
        buses[0],
        vm_pu=float(rng.uniform(0.98, 1.03)),
        va_degree=float(rng.uniform(-10.0, 10.0)),
    )
    for b in buses[1:]:
        if rng.random() < 0.7:
            p = float(rng.uniform(0.001, 0.008))
            pp.create_load(net, b, p_mw=p, q_mvar=p * float(rng.uniform(0.0, 0.5)))
    k = draw(st.integers(1, min(6, n - 1)))
    units = rng.choice(np.arange(1, n), k, replace=False)
    p_max = np.where(rng.random(k) < 0.3, rng.uniform(0.002, 0.01, k), np.nan)
    ppi.create_droops(
        net,
        units,
        mp_hz_per_mw=rng.uniform(20.0, 100.0, k),
        nq_pu_per_mvar=rng.uniform(2.0, 10.0, k),
        f_ref_hz=rng.uniform(49.9, 50.6, k),
        vm_ref_pu=rng.uniform(0.98, 1.03, k),
        p_max_mw=p_max,
    )
    free = np.setdiff1d(np.arange(1, n), units)
    gen_buses = rng.choice(free, min(draw(st.integers(0, 2)), len(free)), replace=False)
    if len(gen_buses):
        # set-points near the voltage the bus has without the gen: a resistive LV cable
        # cannot lift a far-off voltage (no solution, for pandapower as for us)
        plain = copy.deepcopy(net)
        ppi.runpp_droop(plain)
        for b in gen_buses:
            pp.create_gen(
                net,
                int(b),
                p_mw=float(rng.uniform(0.0, 0.005)),
                vm_pu=float(plain.res_bus.vm_pu.at[b] + rng.uniform(-0.002, 0.002)),
            )
    return net


@given(grid_feeders())
def test_grid_connected_solution_equals_frozen_pandapower_and_laws(net):
    """f = net.f_hz, every unit on its (limited) P-f law at 50 Hz and its Q-V law on the
    injections the frozen pandapower re-solve recovers, the same voltages and ext_grid P/Q."""
    solve(net)
    assert net.res_island.grid_connected.all() and (net.res_island.f_hz == 50.0).all()
    assert_reference(net, "newton")
    if len(net.gen):  # PV gens hold their set-point (no Q limits drawn)
        vm = net.res_bus.vm_pu.loc[net.gen.bus].values
        np.testing.assert_allclose(vm, net.gen.vm_pu.values, rtol=0, atol=1e-12)


@pytest.mark.slow
@given(grid_feeders())
def test_grid_connected_newton_and_nested_agree(net):
    newton = solve(copy.deepcopy(net))
    nested = solve(copy.deepcopy(net), algorithm="nested")
    assert_algorithms_agree(newton, nested)
