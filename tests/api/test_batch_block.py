"""The block path of run_batch: every step equals a separate cold runpp_droop of it (set up
here on a deepcopy of the net), on droop and apparent-power limits, with faulty steps
inside a block, and for models the block does not cover (the per-step path)."""

from __future__ import annotations

import copy

import numpy as np
import pandapower as pp
import pandas as pd
import pytest
from conftest import meshed_mv_lv_net, two_island_net
from helpers import solve_step

import pp_islanded as ppi
from pp_islanded.batch import DEFAULT_OUTPUT

STEPS = 12
#: the solves' tolerance [MVA]: a cold solve stops at its first iterate below it, so its
#: own error must lie well below the 1e-9 compared (the block iterates far below it)
TOL = {"tolerance_mva": 1e-10}
#: absolute tolerance per logged column (pu, degree, Hz, MW, MVAr; percent for loading)
ATOL = {"res_line.loading_percent": 1e-7}


def load_profiles(net, steps: int = STEPS, seed: int = 1, spread=(0.5, 1.3)) -> dict:
    """Load p and q scaled per step and load by a factor in ``spread`` (labels 10, 11...)."""
    rng = np.random.default_rng(seed)
    index = pd.RangeIndex(10, 10 + steps)
    lo, hi = spread
    scale = lo + (hi - lo) * rng.random((steps, len(net.load)))
    return {
        "load.p_mw": pd.DataFrame(scale * net.load.p_mw.values, index, net.load.index),
        "load.q_mvar": pd.DataFrame(scale * net.load.q_mvar.values, index, net.load.index),
    }


def assert_steps_equal(net, profiles, res, steps=None, atol=1e-9, **kwargs) -> list:
    """Every step of ``res`` equals a separate solve (``atol``; loading 100x that);
    returns those solved nets."""
    steps = res["converged"].index if steps is None else steps
    solved = []
    for step in steps:
        one = solve_step(net, profiles, step, **kwargs)
        for key in DEFAULT_OUTPUT:
            table, column = key.split(".")
            want = one[table][column]
            got = res[key].loc[step, want.index]
            np.testing.assert_allclose(
                got.values, want.values, atol=ATOL.get(key, atol), err_msg=f"{key} {step}"
            )
        solved.append(one)
    return solved


def small_radial() -> pp.pandapowerNet:
    """Four 10 kV feeders of five nodes, ZIP loads, three droop units with limits."""
    net = pp.create_empty_network(sn_mva=1.0)
    root = pp.create_bus(net, 10.0)
    ends = []
    for _ in range(4):
        prev = root
        for node in range(5):
            b = pp.create_bus(net, 10.0)
            pp.create_line_from_parameters(net, prev, b, 0.5, 0.2, 0.1, 250.0, 0.3)
            zip_ = {"const_z_p_percent": 30.0, "const_i_q_percent": 20.0} if node % 2 else {}
            pp.create_load(net, b, p_mw=0.05, q_mvar=0.015, **zip_)
            prev = b
        ends.append(prev)
    ppi.create_droops(
        net,
        [root, ends[1], ends[3]],
        mp_hz_per_mw=[0.2, 1.0, 1.0],
        nq_pu_per_mvar=[0.02, 0.1, 0.1],
        sn_mva=[2.0, 0.3, 0.3],
    )
    return net


def paths(res) -> dict:
    return res["converged"].attrs["paths"]


@pytest.mark.parametrize("name", ["cigre", "radial", "meshed", "two_islands"])
def test_block_steps_equal_separate_solves(cigre, name):
    net = {
        "cigre": cigre,
        "radial": small_radial(),
        "meshed": meshed_mv_lv_net(),  # a trafo (T circuit), shunts, ZIP loads, an sgen
        "two_islands": two_island_net(),
    }[name]
    profiles = load_profiles(net)
    rng = np.random.default_rng(5)
    units = net.droop.index[:2]
    profiles["droop.p_ref_mw"] = pd.DataFrame(
        0.02 * rng.random((STEPS, 2)), profiles["load.p_mw"].index, units
    )
    profiles["droop.vm_ref_pu"] = pd.DataFrame(
        1.0 + 0.01 * rng.random((STEPS, 1)), profiles["load.p_mw"].index, units[1:]
    )
    if len(net.sgen):
        profiles["sgen.p_mw"] = pd.DataFrame(
            0.1 * rng.random((STEPS, len(net.sgen))), profiles["load.p_mw"].index, net.sgen.index
        )
    res = ppi.run_batch(net, profiles, progress=False, **TOL)
    assert res["converged"].all()
    assert paths(res) == {"block": STEPS - 1, "single": 1}
    assert_steps_equal(net, profiles, res, **TOL)


def test_block_steps_on_p_q_and_rating_limits(cigre):
    """Loads from 40 % to 170 %: DG1 reaches its P limit, DG2 its Q limit and DG3 its
    rating (Q within the circle at its P) in some steps and not in others."""
    cigre.droop.loc[0, "p_max_mw"] = 0.035
    cigre.droop.loc[1, "q_max_mvar"] = 0.008
    cigre.droop.loc[2, "sn_mva"] = 0.036
    profiles = load_profiles(cigre, 16, seed=2, spread=(0.4, 1.7))
    res = ppi.run_batch(cigre, profiles, progress=False, **TOL)
    assert res["converged"].all()
    assert paths(res)["block"] == 15
    solved = assert_steps_equal(cigre, profiles, res, **TOL)
    p0 = np.array([one.res_droop.p_mw[0] for one in solved])
    q1 = np.array([one.res_droop.q_mvar[1] for one in solved])
    s2 = np.array([np.hypot(one.res_droop.p_mw[2], one.res_droop.q_mvar[2]) for one in solved])
    for values, limit in ((p0, 0.035), (q1, 0.008), (s2, 0.036)):
        at = np.isclose(values, limit, rtol=0, atol=1e-9)
        assert at.any() and (values < limit - 1e-6).any()


def test_a_failed_step_inside_a_block(cigre):
    """An infeasible step (limits) and a divergent one (a load far beyond the net) fall
    back to the per-step path, fail there and leave the block's other steps unchanged."""
    cigre.droop["p_max_mw"] = 0.05
    profiles = load_profiles(cigre, STEPS, seed=3, spread=(0.5, 1.0))
    infeasible, divergent = 13, 17
    profiles["load.p_mw"].loc[infeasible] *= 2.5  # beyond the units' 300 kW
    profiles["load.p_mw"].loc[divergent, cigre.load.index[0]] = 50.0
    with pytest.warns(UserWarning, match=r"2 of 12 time steps did not converge.*: 13, 17\. "):
        res = ppi.run_batch(cigre, profiles, progress=False)
    assert res["converged"][[infeasible, divergent]].tolist() == [False, False]
    assert paths(res) == {
        "block": STEPS - 3,
        "single": 3,
    }  # the failed steps counted where they failed
    for key in DEFAULT_OUTPUT:
        assert res[key].loc[[infeasible, divergent]].isna().all().all(), key
    others = [s for s in res["converged"].index if s not in (infeasible, divergent)]
    clean = ppi.run_batch(cigre, profiles, time_steps=others, progress=False)
    for key in DEFAULT_OUTPUT:
        np.testing.assert_allclose(
            res[key].loc[others].values, clean[key].values, atol=ATOL.get(key, 1e-9), err_msg=key
        )
    assert_steps_equal(cigre, profiles, res, steps=[12, 14, 16, 18])
    with pytest.raises(ppi.IslandedNotConverged, match="time step 13") as info:
        ppi.run_batch(cigre, profiles, raise_on_divergence=True, progress=False)
    assert info.value.time_step == infeasible


def test_dependent_loads_take_the_block_path(cigre):
    """Loads with a voltage and frequency law (net.load_dependency, the profiles moving
    their p0 and q0): the block solves them through the model's law of the loads, every
    step equal to a separate solve; a step whose load without losses exceeds the limits
    (the dependent loads' p0 included) is refused and left to the per-step path."""
    ppi.create_load_dependencies(
        cigre, cigre.load.index[::2], vm_exponent_p=1.5, vm_exponent_q=2.0, kpf=1.2, kqf=-0.5
    )
    cigre.droop["p_max_mw"] = 0.05
    profiles = load_profiles(cigre, STEPS, seed=4, spread=(0.5, 1.0))
    infeasible = 15
    profiles["load.p_mw"].loc[infeasible] *= 2.5  # beyond the units' 300 kW
    with pytest.warns(UserWarning, match=r"1 of 12 time steps did not converge.*: 15\. "):
        res = ppi.run_batch(cigre, profiles, progress=False)
    assert paths(res) == {"block": STEPS - 2, "single": 2}
    assert not res["converged"][infeasible]
    assert_steps_equal(cigre, profiles, res, steps=[10, 12, 14, 16, 20, 21])


def test_series_rl_loads_take_the_block_path(cigre):
    """load_z_model="series_rl": the loads' impedance shares are series R-L branches whose
    reactance follows f, their impedance set by each step's p and q; a step where a load
    draws nothing (p = q = 0: no impedance) included. Every step equals a separate solve."""
    cigre.load["const_z_p_percent"] = 50.0
    cigre.load["const_z_q_percent"] = 60.0
    cigre.load["const_i_p_percent"] = 20.0
    profiles = load_profiles(cigre, STEPS, seed=5, spread=(0.5, 1.2))
    first = cigre.load.index[0]
    for key in ("load.p_mw", "load.q_mvar"):
        profiles[key].loc[14, first] = 0.0
    res = ppi.run_batch(cigre, profiles, progress=False, load_z_model="series_rl")
    assert res["converged"].all()
    assert paths(res) == {"block": STEPS - 1, "single": 1}
    assert_steps_equal(cigre, profiles, res, load_z_model="series_rl")


def test_a_series_rl_load_without_impedance_at_the_first_step_goes_step_by_step(cigre):
    """A load that draws nothing at the first step has no R-L branch in the model: the
    block does not take such a batch (the per-step path rebuilds nothing and stays exact)."""
    cigre.load["const_z_p_percent"] = 50.0
    profiles = load_profiles(cigre, 4, seed=6)
    profiles["load.p_mw"].loc[10, cigre.load.index[1]] = 0.0
    profiles["load.q_mvar"].loc[10, cigre.load.index[1]] = 0.0
    with pytest.warns(UserWarning, match="without an impedance share at the first step"):
        res = ppi.run_batch(cigre, profiles, progress=False, load_z_model="series_rl")
    assert res["converged"].all() and paths(res) == {"block": 0, "single": 4}
    assert_steps_equal(cigre, profiles, res, load_z_model="series_rl")


def test_virtual_impedances_take_the_block_path(cigre):
    """Units behind a virtual impedance (its reactance at each step's f): the block's
    res_droop P, Q are the power at the terminal bus, as runpp_droop writes them."""
    cigre.droop.loc[2, ["r_virtual_ohm", "x_virtual_ohm"]] = [0.01, 0.05]
    cigre.droop.loc[4, ["r_virtual_ohm", "x_virtual_ohm"]] = [0.02, 0.08]
    profiles = load_profiles(cigre, STEPS, seed=7)
    res = ppi.run_batch(cigre, profiles, progress=False)
    assert res["converged"].all()
    assert paths(res) == {"block": STEPS - 1, "single": 1}
    solved = assert_steps_equal(cigre, profiles, res)
    internal = np.array([one.res_droop.p_internal_mw[2] for one in solved])
    terminal = res["res_droop.p_mw"][2].to_numpy()
    assert np.all(internal - terminal > 1e-6)  # the virtual impedance's losses


def test_a_model_the_block_does_not_cover_takes_the_per_step_path(cigre):
    profiles = load_profiles(cigre, 4)
    res = ppi.run_batch(cigre, profiles, progress=False, enforce_q_lims=True)
    assert res["converged"].all()
    assert paths(res) == {"block": 0, "single": 4}
    assert_steps_equal(cigre, profiles, res)


def test_block_reason_names_what_is_not_covered(cigre):
    from pp_islanded.batch.block_model import unsupported
    from pp_islanded.engine import Engine

    cigre.droop.loc[1, "nq_pu_per_mvar"] = 0.0
    cigre.droop.loc[2, "mp_hz_per_mw"] = 0.0
    ppi.runpp_droop(cigre)
    model = Engine.of(cigre).entry.model
    assert unsupported(model, {}) is None  # held slots are covered
    assert unsupported(model, {"enforce_q_lims": True}) == "enforce_q_lims"


def block_model_of(net, profiles, numba: bool):
    """The BlockModel of ``net`` after a runpp_droop of a deepcopy, its steps and targets."""
    from pp_islanded.batch import block_kernel
    from pp_islanded.batch.block_model import BlockModel
    from pp_islanded.batch.fast import FastPath
    from pp_islanded.batch.profiles import validate_profiles
    from pp_islanded.batch.solver import parse_output
    from pp_islanded.engine import Engine

    steps, targets = validate_profiles(net, profiles, None)
    work = copy.deepcopy(net)
    ppi.runpp_droop(work)
    entry = Engine.of(work).entry
    specs = parse_output(None)
    fast = FastPath(Engine.of(work), work, specs, {s.key: work[s.table].index for s in specs}, {})
    bm = BlockModel(entry.model, work, entry.private, targets, fast, numba=numba)
    assert bm.kernel == (numba and block_kernel.AVAILABLE)
    return bm, steps, targets, entry.model.ppci_to_pp_bus()


def solved_states(net, profiles, steps, bm, pp_bus) -> tuple:
    """|V|, angle [rad] (bus x step) and f (island x step) of separate solves."""
    vm, va = np.empty((bm.nb, len(steps))), np.empty((bm.nb, len(steps)))
    f = np.empty((bm.ni, len(steps)))
    for j, step in enumerate(steps):
        one = solve_step(net, profiles, step)
        vm[:, j] = one.res_bus.vm_pu.loc[pp_bus].values
        va[:, j] = np.deg2rad(one.res_bus.va_degree.loc[pp_bus].values)
        f[:, j] = one.res_island.f_hz.values
    return vm, va, f


@pytest.mark.parametrize(("numba", "trafo"), [(True, False), (False, True)])
def test_block_residual_vanishes_at_separate_solutions(numba, trafo):
    """The block residual at the states of separate solves of three steps of the meshed
    net (ZIP loads, shunts, an sgen; the numba kernel on its lines, the NumPy path with its
    T-circuit trafo) is below their tolerance."""
    net = meshed_mv_lv_net()
    if not trafo:  # two islands: the MV ring and the LV feeder
        net.trafo = net.trafo.iloc[0:0]
    profiles = load_profiles(net, 3)
    bm, steps, targets, pp_bus = block_model_of(net, profiles, numba)
    assert bool(len(bm.tm)) == trafo
    vm, va, f = solved_states(net, profiles, steps, bm, pp_bus)
    F = bm.residual(vm, va, f, bm.chunk([t.values for t in targets]))[0]
    assert np.abs(F).max() * bm.base < 1e-7
    unsolved = bm.residual(
        vm[:, ::-1], va[:, ::-1], f[:, ::-1], bm.chunk([t.values for t in targets])
    )[0]
    assert np.abs(unsolved).max() * bm.base > 1e-4  # the states belong to their own steps


@pytest.mark.parametrize("numba", [True, False])
def test_block_residual_rounds_as_the_flows_not_the_admittances(numba):
    """Turning every angle by the same 1e-3 rad is the same state: the residual changes by
    rounding only, of the order of eps x the flows (about 1e-15 pu here), not eps x |Y|
    (about 1e-10 pu at the root of the radial feeders, where the rounded phasors of its
    ends would cancel). The two evaluations then agree far below the block's target."""
    net = ppi.networks.radial_feeders(100, 3)
    profiles = load_profiles(net, 2)
    bm, steps, targets, pp_bus = block_model_of(net, profiles, numba)
    vm, va, f = solved_states(net, profiles, steps, bm, pp_bus)
    ch = bm.chunk([t.values for t in targets])
    F, *_, (s_f, s_t) = bm.residual(vm, va, f, ch, flows=True)
    flows = (bm.Af @ np.abs(s_f) + bm.At @ np.abs(s_t)).max()
    y_abs = abs(bm.model.ybus(f[:, 0])).sum(axis=1).max()
    assert y_abs > 1e4 * flows  # the setting where the phasor form loses digits
    turned = bm.residual(vm, va + 1e-3, f, ch)[0]
    assert np.abs(turned - F).max() < 100 * np.finfo(float).eps * flows


def test_a_chunk_of_other_composition_equals_the_serial_run():
    """The second half of a batch run on its own, from the step before it (as a Dask
    worker runs its chunk: other start, other Jacobian refreshes), equals the whole
    batch's steps to rounding (1e-12 Hz, pu, degree, MW, MVAr) on the radial feeders,
    where the units' Q sharing barely shows in the bus mismatch."""
    net = ppi.networks.radial_feeders(100, 3)
    profiles = load_profiles(net, 200, spread=(0.5, 1.3))
    whole = ppi.run_batch(net, profiles, progress=False)
    tail = ppi.run_batch(net, {k: v.iloc[99:] for k, v in profiles.items()}, progress=False)
    assert paths(whole) == {"block": 199, "single": 1}
    assert paths(tail) == {"block": 100, "single": 1}
    for key in DEFAULT_OUTPUT[:-1]:
        np.testing.assert_allclose(
            tail[key].values[1:], whole[key].values[100:], rtol=0, atol=1e-12, err_msg=key
        )


def test_a_restarted_solver_equals_a_new_one(cigre):
    """A Dask worker's next batch of the same net: the solver keeps its model (the network
    part is shared, not rebuilt) and solves as a new solver would."""
    from pp_islanded.batch.profiles import validate_profiles
    from pp_islanded.batch.solver import StepSolver, parse_output, working_copy
    from pp_islanded.batch.steps import run_steps
    from pp_islanded.engine import Engine

    outputs = parse_output(None)
    steps, first = validate_profiles(cigre, load_profiles(cigre, seed=1), None)
    _, second = validate_profiles(cigre, load_profiles(cigre, seed=2, spread=(0.7, 1.1)), None)
    kept = StepSolver(working_copy(cigre), first, outputs)
    run_steps(kept, first, steps)
    network = Engine.of(kept.net).entry.model.network
    kept.restart(second)
    got = run_steps(kept, second, steps)
    assert Engine.of(kept.net).entry.model.network is network
    new = run_steps(StepSolver(working_copy(cigre), second, outputs), second, steps)
    assert got.paths == new.paths == {"block": STEPS - 1, "single": 1}
    for g, w in zip(got.values, new.values, strict=True):  # the model's loads are updated
        np.testing.assert_allclose(g, w, rtol=1e-11, atol=1e-13)  # by differences: rounding


def test_rotation_minus_one_is_exact_to_rounding_on_both_sides_of_the_series():
    """(cos d - 1, sin d) of the kernel against -2 sin^2(d/2) and sin d from NumPy, from
    1e-12 rad to a 150 degree phase shift: within 2 units in the last place."""
    from pp_islanded.batch.block_kernel import SERIES_MAX, rotation_minus_one

    d = np.concatenate([np.geomspace(1e-12, 2.7, 4000), -np.geomspace(1e-12, 2.7, 4000)])
    assert (np.abs(d) < SERIES_MAX).any() and (np.abs(d) > SERIES_MAX).any()
    got = np.array([rotation_minus_one(x) for x in d])
    want = np.stack([-2.0 * np.sin(0.5 * d) ** 2, np.sin(d)], axis=1)
    np.testing.assert_allclose(got, want, rtol=4.5e-16, atol=0)


# --------------------------------------------------------------------- logged columns
#: The result tables the writer computes on the block path (every column of each is logged)
LOGGED_TABLES = (
    "res_bus",
    "res_line",
    "res_trafo",
    "res_trafo3w",
    "res_switch",
    "res_impedance",
    "res_load",
    "res_sgen",
    "res_storage",
    "res_shunt",
    "res_gen",
    "res_ext_grid",
    "res_droop",
    "res_island",
)


def every_column(net, **kwargs) -> list[str]:
    """Every column of every non-empty result table of LOGGED_TABLES after a runpp_droop of
    a deepcopy of ``net``."""
    one = copy.deepcopy(net)
    ppi.runpp_droop(one, **kwargs)
    return [
        f"{t}.{c}"
        for t in LOGGED_TABLES
        if isinstance(one.get(t), pd.DataFrame) and len(one[t])
        for c in one[t].columns
    ]


def varied_profiles(net, steps: int, seed: int) -> dict:
    """Loads (50 ... 130 %), droop p_ref and vm_ref of two units, sgens' p (0 ... 0.1 MW)
    and storages' p (-5 ... 5 kW)."""
    profiles = load_profiles(net, steps, seed=seed)
    index = profiles["load.p_mw"].index
    rng = np.random.default_rng(seed)
    units = net.droop.index[:2]
    profiles["droop.p_ref_mw"] = pd.DataFrame(0.02 * rng.random((steps, 2)), index, units)
    profiles["droop.vm_ref_pu"] = pd.DataFrame(
        1.0 + 0.01 * rng.random((steps, 1)), index, units[1:]
    )
    if len(net.sgen):
        profiles["sgen.p_mw"] = pd.DataFrame(
            0.1 * rng.random((steps, len(net.sgen))), index, net.sgen.index
        )
    if len(net.storage):  # charging (+) and discharging (-) [MW]
        profiles["storage.p_mw"] = pd.DataFrame(
            0.01 * (rng.random((steps, len(net.storage))) - 0.5), index, net.storage.index
        )
    return profiles


def trafo3w_net() -> pp.pandapowerNet:
    """A 20/10/0.4 kV three-winding transformer feeding a 10 kV and a 0.4 kV feeder (a
    closed line switch on each, a load behind an impedance element), loads on all three
    levels, a unit on each level."""
    net = pp.create_empty_network(sn_mva=1.0, f_hz=50.0)
    hv = [pp.create_bus(net, 20.0) for _ in range(2)]
    mv = [pp.create_bus(net, 10.0) for _ in range(2)]
    lv = [pp.create_bus(net, 0.4) for _ in range(3)]
    pp.create_transformer3w_from_parameters(
        net, hv[1], mv[0], lv[0], vn_hv_kv=20.0, vn_mv_kv=10.0, vn_lv_kv=0.4, sn_hv_mva=1.0,
        sn_mv_mva=0.6, sn_lv_mva=0.4, vk_hv_percent=6.0, vk_mv_percent=5.0, vk_lv_percent=5.5,
        vkr_hv_percent=0.5, vkr_mv_percent=0.4, vkr_lv_percent=0.6, pfe_kw=1.0, i0_percent=0.2,
    )  # fmt: skip
    for buses, r, x, c, i_max in (
        (hv, 0.161, 0.117, 273.0, 0.36),
        (mv, 0.206, 0.1, 250.0, 0.3),
        (lv[:2], 0.206, 0.08, 210.0, 0.27),
        (lv[1:], 0.206, 0.08, 210.0, 0.27),
    ):
        line = pp.create_line_from_parameters(net, buses[0], buses[1], 0.5, r, x, c, i_max)
        if buses is mv or buses[0] == lv[1]:
            pp.create_switch(net, buses[1], line, et="l", closed=True)
    for bus, p in ((hv[0], 0.2), (mv[1], 0.15), (lv[1], 0.05), (lv[2], 0.04)):
        pp.create_load(net, bus, p_mw=p, q_mvar=0.3 * p, const_z_p_percent=30.0)
    pp.create_sgen(net, lv[2], p_mw=0.02)
    far = pp.create_bus(net, 10.0)  # behind an impedance element
    pp.create_impedance(net, mv[1], far, rft_pu=0.01, xft_pu=0.03, sn_mva=1.0)
    pp.create_load(net, far, p_mw=0.05, q_mvar=0.01)
    ppi.create_droops(
        net, [hv[0], mv[1], lv[2]], mp_hz_per_mw=[0.5, 1.0, 4.0], nq_pu_per_mvar=[0.05, 0.1, 0.5]
    )
    return net


def cigre_with_limits_and_a_virtual_impedance(cigre) -> pp.pandapowerNet:
    """The CIGRE island with P, Q and rating limits that bind in some steps, a unit behind a
    virtual impedance and an sgen."""
    cigre.droop.loc[0, "p_max_mw"] = 0.035
    cigre.droop.loc[1, "q_max_mvar"] = 0.008
    cigre.droop.loc[2, "sn_mva"] = 0.036
    cigre.droop.loc[4, ["r_virtual_ohm", "x_virtual_ohm"]] = [0.02, 0.08]
    pp.create_sgen(cigre, cigre.load.bus.iloc[2], p_mw=0.01, q_mvar=0.002)
    pp.create_storage(cigre, cigre.load.bus.iloc[3], p_mw=0.005, max_e_mwh=0.1, q_mvar=0.001)
    return cigre


def assert_every_column_equal(net, profiles, res, keys, **kwargs) -> None:
    """Every logged column of every step equals a separate runpp_droop of the step (1e-8;
    loading 1e-6 percent), NaNs alike."""
    for step in res["converged"].index:
        one = solve_step(net, profiles, step, **kwargs)
        for key in keys:
            table, column = key.split(".")
            want = one[table][column].astype(float)
            got = res[key].loc[step, want.index].to_numpy(float)
            atol = 1e-6 if column == "loading_percent" else 1e-8
            np.testing.assert_allclose(
                got, want.to_numpy(), rtol=0, atol=atol, equal_nan=True, err_msg=f"{key} {step}"
            )


@pytest.mark.parametrize(
    ("name", "options"),
    [
        ("cigre", {}),
        ("meshed", {}),
        # the angle behind its impedance element moves 1e-8 degree per 1e-10 MVA of
        # mismatch: the separate solves iterate to 1e-12 MVA (the block far below it)
        ("trafo3w", {"tolerance_mva": 1e-12}),
        ("series_rl", {"load_z_model": "series_rl"}),
        ("dependent", {}),
        ("grid", {}),
        ("pv_gen", {}),
    ],
)
def test_every_logged_column_takes_the_block_path(cigre, name, options):
    """Every column of every covered result table logged over 30 varied steps: the block
    solves all but the first and each equals a separate runpp_droop of its step (limits
    binding in some steps, a virtual impedance, sgens and a storage, a trafo with shunts, a
    trafo3w with line switches and an impedance element, series R-L and dependent loads, an
    ext_grid, a PV gen)."""
    if name in ("series_rl", "dependent"):
        cigre.load["const_z_p_percent"] = 50.0
        cigre.load["const_i_q_percent"] = 30.0
        if name == "dependent":
            ppi.create_load_dependencies(
                cigre, cigre.load.index[::2], vm_exponent_p=1.5, vm_exponent_q=2.0, kpf=1.2
            )
    net = {
        "cigre": lambda: cigre_with_limits_and_a_virtual_impedance(cigre),
        "meshed": meshed_mv_lv_net,
        "trafo3w": trafo3w_net,
        "series_rl": lambda: cigre,
        "dependent": lambda: cigre,
        "grid": ppi.networks.cigre_lv_residential_grid_connected,  # res_ext_grid, p_grid_mw
        "pv_gen": lambda: cigre,
    }[name]()
    if name == "pv_gen":  # res_gen: a PV gen beside the droop units, one isochronous
        pp.create_gen(net, net.droop.bus[4], p_mw=0.02, vm_pu=0.97)
        net.droop.loc[net.droop.index[0], "mp_hz_per_mw"] = 0.0
    steps = 30
    profiles = varied_profiles(net, steps, seed=11)
    if name == "cigre":  # the limits bind in some steps and not in others
        profiles = {**profiles, **load_profiles(net, steps, seed=2, spread=(0.4, 1.7))}
    options = {**TOL, **options}
    keys = every_column(net, **options)
    if not len(net.trafo):  # a logged column of an empty table logs nothing
        keys.append("res_trafo.loading_percent")
    res = ppi.run_batch(net, profiles, output=keys, progress=False, **options)
    assert res["converged"].all()
    assert paths(res) == {"block": steps - 1, "single": 1}
    assert_every_column_equal(net, profiles, res, keys, **options)
    if name == "cigre":  # the limit states and the virtual impedance's losses showed
        for column in ("at_p_max", "at_q_max"):
            assert 0 < res[f"res_droop.{column}"].to_numpy().sum() < steps * len(net.droop)
        loss = res["res_droop.p_internal_mw"][4] - res["res_droop.p_mw"][4]
        assert (loss > 1e-6).all()


def test_a_chunk_computes_only_the_logged_tables(meshed, monkeypatch):
    """The block's writer computes the tables of the logged columns (and what they are
    summed from), never every table."""
    from pp_islanded.results.writer import FastWriter

    computed = []
    step_values = FastWriter.step_values

    def spy(self, net, st, want=None):
        out = step_values(self, net, st, want)
        computed.append((st.vm.shape[1], set(out)))
        return out

    monkeypatch.setattr(FastWriter, "step_values", spy)
    profiles = load_profiles(meshed, 8)
    res = ppi.run_batch(meshed, profiles, progress=False)
    assert paths(res) == {"block": 7, "single": 1}
    chunks = [tables for s, tables in computed if s > 1]
    assert chunks and all(t == {"res_bus", "res_line", "res_droop", "res_island"} for t in chunks)
    computed.clear()
    output = ["res_bus.p_mw", "res_trafo.loading_percent", "res_island.p_load_mw"]
    res = ppi.run_batch(meshed, profiles, output=output, progress=False)
    assert paths(res) == {"block": 7, "single": 1}
    chunks = [tables for s, tables in computed if s > 1]
    summed = {"res_load", "res_sgen", "res_shunt"}  # res_bus and res_island sum these
    assert chunks and all(t == {"res_bus", "res_trafo", "res_island"} | summed for t in chunks)
