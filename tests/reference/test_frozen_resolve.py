"""Every feature against the independent reference (tests/helpers.py): the solution frozen
into a frequency-scaled plain pandapower net and re-solved by ``pp.runpp`` gives the same
voltages, and the droop laws hold on the unit injections pandapower recovers.

Cases: the golden nets (primary droop, init flat, meshed MV/LV with transformer and
shunts, pi transformer model, 60 Hz, two islands, limits, isochronous and voltage-holding
units, virtual impedance, secondary control with and without limits, dependent loads with
a negative exponent, series R-L loads, a grid-connected net with a PV gen, a droop island
with a gen and everything combined) plus a mixed net (one grid-connected, one droop island)
and a 60 Hz two-island net with dependent loads and per-island secondary targets, under
both algorithms.
"""

import pandapower as pp
import pytest
from conftest import two_island_net
from helpers import assert_reference, solve

import pp_islanded as ppi
from tests.golden.cases import CASES


def _mixed():
    net = two_island_net()
    pp.create_ext_grid(net, 5, vm_pu=1.01)  # the second feeder is grid-connected
    net.droop.loc[2, "p_max_mw"] = 0.01
    return net


def _sixty_two_islands():
    net = two_island_net()
    net.f_hz = 60.0
    net.droop["f_ref_hz"] = 60.5
    net.line["c_nf_per_km"] = 250.0
    pp.create_shunt(net, 3, q_mvar=-0.01)
    ppi.create_load_dependencies(
        net, net.load.index, vm_exponent_p=-0.8, vm_exponent_q=2.2, kpf=1.5, kqf=-1.0
    )
    net.droop["x_virtual_ohm"] = 0.05
    return net


EXTRA = {
    "mixed_grid_and_droop": (_mixed, {}),
    "sixty_hz_two_islands": (
        _sixty_two_islands,
        {"secondary": "frequency", "secondary_f_hz": [59.95, 60.02]},
    ),
}
ALL = {**CASES, **EXTRA}
#: nested solves that take more than ~3 s (the rest run in the fast subset)
SLOW_NESTED = {
    "meshed", "meshed_pi", "meshed_60hz", "series_rl", "load_dependency", "sixty_hz_two_islands"
}  # fmt: skip


CASES_BY_ALGORITHM = [
    pytest.param(
        name,
        algorithm,
        marks=[pytest.mark.slow] if algorithm == "nested" and name in SLOW_NESTED else [],
        id=f"{algorithm}-{name}",
    )
    for name in sorted(ALL)
    for algorithm in ("newton", "nested")
]


@pytest.mark.parametrize(("name", "algorithm"), CASES_BY_ALGORITHM)
def test_solution_equals_its_frozen_pandapower_resolve(name, algorithm):
    make, options = ALL[name]
    net = solve(make(), algorithm=algorithm, **options)
    assert_reference(
        net,
        algorithm,
        load_z_model=options.get("load_z_model", "admittance"),
        trafo_model=options.get("trafo_model", "t"),
    )
    assert net.res_island.f_hz.notna().all()
