"""Voltage- and frequency-dependent loads (``net.load_dependency``), both algorithms."""

import copy

import numpy as np
import pytest
from conftest import solve_each_algorithm

import pp_islanded as ppi

ALGORITHMS = ["newton", "nested"]
EP, EQ, KPF, KQF = 1.5, 2.5, 1.0, -0.5


def dependent_cigre(net, kpf: float = KPF, kqf: float = KQF) -> np.ndarray:
    loads = net.load.index.values[:2]
    ppi.create_load_dependencies(net, loads, vm_exponent_p=EP, vm_exponent_q=EQ, kpf=kpf, kqf=kqf)
    return loads


def expected_draw(net, loads, ep=EP, eq=EQ, kpf=KPF, kqf=KQF):
    f = net.res_island.f_hz.iloc[0]
    df = (f - net.f_hz) / net.f_hz
    vm = net.res_bus.vm_pu.loc[net.load.bus.loc[loads]].values
    s = net.load.scaling.loc[loads].values
    p = net.load.p_mw.loc[loads].values * s * vm**ep * (1 + kpf * df)
    q = net.load.q_mvar.loc[loads].values * s * vm**eq * (1 + kqf * df)
    return p, q


@pytest.fixture(scope="module")
def solved(_cigre_base):
    return solve_each_algorithm(_cigre_base, dependent_cigre)


def test_create_table_dtypes_and_index(cigre):
    i = ppi.create_load_dependency(cigre, cigre.load.index[0], vm_exponent_p=2.0, kqf=0.3)
    idx = ppi.create_load_dependencies(cigre, cigre.load.index[1:3], kpf=[1.0, 2.0])
    assert i == 0 and list(idx) == [1, 2]
    dep = cigre.load_dependency
    assert dict(dep.dtypes.astype(str)) == {
        "load": "uint32",
        "vm_exponent_p": "float64",
        "vm_exponent_q": "float64",
        "kpf": "float64",
        "kqf": "float64",
        "in_service": "bool",
    }
    assert dep.kpf.tolist() == [0.0, 1.0, 2.0] and dep.vm_exponent_p.iloc[0] == 2.0


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_res_load_is_the_formula_at_solved_state(solved, algorithm):
    net, loads = solved[algorithm]
    assert net.converged
    p, q = expected_draw(net, loads)
    np.testing.assert_allclose(net.res_load.p_mw.loc[loads].values, p, rtol=0, atol=1e-10)
    np.testing.assert_allclose(net.res_load.q_mvar.loc[loads].values, q, rtol=0, atol=1e-10)
    # the frequency moved off f_nom and |V| off 1 pu, so the dependency is really active
    assert abs(p[0] - net.load.p_mw.loc[loads[0]]) > 1e-5
    # res_bus sums res_load (consumption) at the load's bus
    bus = net.load.bus.loc[loads[0]]
    at_bus = net.load.index[net.load.bus == bus]
    other = 0.0
    if len(net.sgen):
        other -= net.res_sgen.p_mw[net.sgen.bus == bus].sum()
    droop = net.res_droop.p_mw[net.droop.bus == bus].sum()
    assert net.res_bus.p_mw.at[bus] == pytest.approx(
        net.res_load.p_mw.loc[at_bus].sum() + other - droop, abs=1e-12
    )


def test_newton_and_nested_agree(solved):
    a, _ = solved["newton"]
    b, _ = solved["nested"]
    assert np.abs(a.res_bus.vm_pu - b.res_bus.vm_pu).max() < 1e-6
    assert np.abs(a.res_island.f_hz - b.res_island.f_hz).max() < 1e-5
    assert np.abs(a.res_droop.p_mw - b.res_droop.p_mw).max() < 1e-5
    assert np.abs(a.res_droop.q_mvar - b.res_droop.q_mvar).max() < 1e-5
    assert np.abs(a.res_load.p_mw - b.res_load.p_mw).max() < 1e-5


def test_newton_converges_quickly_with_analytic_jacobian(solved):
    net, _ = solved["newton"]
    mis = net.res_droop_history.max_mismatch_mva.values
    assert len(mis) - 1 <= 5


def test_exponent_two_equals_constant_impedance(cigre):
    ref = copy.deepcopy(cigre)
    load = cigre.load.index[0]
    ref.load.loc[load, ["const_z_p_percent", "const_z_q_percent"]] = 100.0
    ppi.create_load_dependency(cigre, load, vm_exponent_p=2.0, vm_exponent_q=2.0)
    # the dependency replaces the load's own ZIP fractions
    cigre.load.loc[load, ["const_i_p_percent", "const_i_q_percent"]] = 50.0
    ppi.runpp_droop(ref)
    ppi.runpp_droop(cigre)
    assert np.abs(ref.res_bus.vm_pu - cigre.res_bus.vm_pu).max() < 1e-10
    assert abs(ref.res_island.f_hz.iloc[0] - cigre.res_island.f_hz.iloc[0]) < 1e-9
    assert np.abs(ref.res_load.p_mw - cigre.res_load.p_mw).max() < 1e-10
    assert np.abs(ref.res_load.q_mvar - cigre.res_load.q_mvar).max() < 1e-10


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_frequency_relief_raises_frequency(cigre, algorithm):
    base = copy.deepcopy(cigre)
    ppi.create_load_dependencies(base, base.load.index, kpf=0.0)
    ppi.create_load_dependencies(cigre, cigre.load.index, kpf=2.0)
    ppi.runpp_droop(base, algorithm=algorithm)
    ppi.runpp_droop(cigre, algorithm=algorithm)
    f0, f1 = base.res_island.f_hz.iloc[0], cigre.res_island.f_hz.iloc[0]
    assert f0 < base.f_hz  # loaded island runs below f_nom ...
    assert f1 > f0 + 1e-4  # ... so kpf > 0 sheds load and the frequency rises
    assert cigre.res_load.p_mw.sum() < base.res_load.p_mw.sum()


def test_out_of_service_row_and_missing_table_leave_loads_unchanged(cigre):
    ref = copy.deepcopy(cigre)
    ppi.runpp_droop(ref)
    ppi.create_load_dependency(
        cigre, cigre.load.index[0], vm_exponent_p=2.0, kpf=3.0, in_service=False
    )
    ppi.runpp_droop(cigre)
    assert np.abs(ref.res_bus.vm_pu - cigre.res_bus.vm_pu).max() < 1e-12
    assert abs(ref.res_island.f_hz.iloc[0] - cigre.res_island.f_hz.iloc[0]) < 1e-12


def test_constant_power_dependency_equals_plain_load(cigre):
    ref = copy.deepcopy(cigre)
    ppi.runpp_droop(ref)
    ppi.create_load_dependencies(cigre, cigre.load.index)  # all zero: constant P, Q
    ppi.runpp_droop(cigre, algorithm="nested")
    assert np.abs(ref.res_bus.vm_pu - cigre.res_bus.vm_pu).max() < 1e-6
    assert abs(ref.res_island.f_hz.iloc[0] - cigre.res_island.f_hz.iloc[0]) < 1e-5


@pytest.mark.slow
def test_dependent_load_at_zip_bus_nested(meshed):
    # MV3 mixes a ZIP load with a plain load: make the plain one dependent
    ppi.create_load_dependency(meshed, 2, vm_exponent_p=1.2, vm_exponent_q=3.0, kpf=0.8, kqf=1.5)
    ppi.create_load_dependency(meshed, 0, vm_exponent_p=2.0, kpf=-0.5)
    nets = {}
    for algorithm in ALGORITHMS:
        net = copy.deepcopy(meshed)
        ppi.runpp_droop(net, algorithm=algorithm)
        nets[algorithm] = net
    a, b = nets["newton"], nets["nested"]
    assert np.abs(a.res_bus.vm_pu - b.res_bus.vm_pu).max() < 1e-6
    assert np.abs(a.res_island.f_hz - b.res_island.f_hz).max() < 1e-5
    assert np.abs(a.res_load.p_mw - b.res_load.p_mw).max() < 1e-5
    f = a.res_island.f_hz.iloc[0]
    vm = a.res_bus.vm_pu.at[a.load.bus.at[2]]
    assert a.res_load.p_mw.at[2] == pytest.approx(
        a.load.p_mw.at[2] * vm**1.2 * (1 + 0.8 * (f - 50) / 50), abs=1e-10
    )


def test_pandapower_zip_reference_for_exponent_one(cigre):
    """Exponent 1 is pandapower's constant current (checked against const_i_p_percent)."""
    ref = copy.deepcopy(cigre)
    load = cigre.load.index[1]
    ref.load.loc[load, ["const_i_p_percent", "const_i_q_percent"]] = 100.0
    ppi.create_load_dependency(cigre, load, vm_exponent_p=1.0, vm_exponent_q=1.0)
    ppi.runpp_droop(ref)
    ppi.runpp_droop(cigre)
    assert np.abs(ref.res_bus.vm_pu - cigre.res_bus.vm_pu).max() < 1e-10
