"""Virtual impedance of droop units (``r_virtual_ohm``, ``x_virtual_ohm``).

The reference is the same unit modelled explicitly by the user: an extra bus at the same
vn_kv joined to the unit's bus by a pandapower impedance carrying exactly Z_v, the droop unit
(without virtual impedance) at that extra bus, solved by this package. The virtual impedance
must give the same frequency, bus voltages, terminal P/Q (the explicit impedance's flow into
the bus) and internal voltage E (the explicit extra bus's voltage).
"""

import copy

import numpy as np
import pandapower as pp
import pandapower.topology as top
import pandas as pd
import pytest
from conftest import input_tables_json, meshed_mv_lv_net, two_island_net
from helpers import assert_reference

import pp_islanded as ppi
from pp_islanded.create import DROOP_COLUMNS
from pp_islanded.engine import build_island_model
from pp_islanded.validate import validate_net

ALGORITHMS = ["newton", "nested"]
VI = ["r_virtual_ohm", "x_virtual_ohm"]
TOL = 1e-8


def with_virtual(net, units: dict) -> pp.pandapowerNet:
    """``net`` with the virtual impedances ``{droop index: (r_ohm, x_ohm)}``."""
    assert set(units) <= set(net.droop.index)
    for d, (r, x) in units.items():
        net.droop.loc[d, "r_virtual_ohm"] = r
        net.droop.loc[d, "x_virtual_ohm"] = x
    return net


def explicit(net) -> tuple[pp.pandapowerNet, dict]:
    """The same net with every virtual impedance modelled explicitly.

    Returns the explicit net and, per unit with a virtual impedance, (internal bus,
    impedance index); the impedance runs internal bus -> the unit's bus.
    """
    ex = copy.deepcopy(net)
    where = {}
    for d in net.droop.index:
        r = np.nan_to_num(float(net.droop.at[d, "r_virtual_ohm"]))
        x = np.nan_to_num(float(net.droop.at[d, "x_virtual_ohm"]))
        if r == 0 and x == 0:
            continue
        bus = int(net.droop.at[d, "bus"])
        vn = float(net.bus.at[bus, "vn_kv"])
        z_base = vn**2 / net.sn_mva
        internal = pp.create_bus(ex, vn, name=f"internal {d}")
        imp = pp.create_impedance(
            ex, internal, bus, rft_pu=r / z_base, xft_pu=x / z_base, sn_mva=net.sn_mva
        )
        ex.droop.loc[d, "bus"] = internal
        where[d] = (internal, imp)
    ex.droop[VI] = np.nan
    return ex, where


def relative_angles(net, res_bus: pd.DataFrame) -> np.ndarray:
    """Angles [deg] of ``net``'s buses relative to their island's reference bus (the bus
    of its first droop unit, which both nets have; ``res_bus`` may be the explicit net's).
    """
    va = res_bus.va_degree
    out = np.full(len(net.bus), np.nan)
    graph = top.create_nxgraph(net)
    for ref in net.res_island.ref_bus:
        island = list(top.connected_component(graph, int(ref)))
        pos = net.bus.index.get_indexer(island)
        out[pos] = va.loc[island].values - va.loc[int(ref)]
    return out


def assert_matches_explicit(net, ex, where, tol=TOL):
    """Frequency, voltages, terminal P/Q, internal E and internal P/Q agree to ``tol``."""
    buses = net.bus.index
    ref_of_unit = dict(
        zip(net.res_droop.index, net.res_island.ref_bus[net.res_droop.island], strict=True)
    )
    np.testing.assert_allclose(net.res_island.f_hz, ex.res_island.f_hz, rtol=0, atol=tol)
    np.testing.assert_allclose(net.res_bus.vm_pu, ex.res_bus.vm_pu.loc[buses], rtol=0, atol=tol)
    np.testing.assert_allclose(
        relative_angles(net, net.res_bus), relative_angles(net, ex.res_bus), rtol=0, atol=1e3 * tol
    )
    # res_bus: the unit injects at its bus (like an sgen), explicitly the impedance feeds it
    p_bus, q_bus = ex.res_bus.p_mw.loc[buses].copy(), ex.res_bus.q_mvar.loc[buses].copy()
    for d, (_, imp) in where.items():
        bus = int(net.droop.at[d, "bus"])
        p_bus[bus] += ex.res_impedance.at[imp, "p_to_mw"]
        q_bus[bus] += ex.res_impedance.at[imp, "q_to_mvar"]
    np.testing.assert_allclose(net.res_bus.p_mw, p_bus, rtol=0, atol=tol)
    np.testing.assert_allclose(net.res_bus.q_mvar, q_bus, rtol=0, atol=tol)
    rd, xd = net.res_droop, ex.res_droop
    for d in net.droop.index:
        if d in where:
            internal, imp = where[d]
            terminal = -ex.res_impedance.loc[imp, ["p_to_mw", "q_to_mvar"]].values
            e_vm = ex.res_bus.at[internal, "vm_pu"]
        else:
            internal = int(net.droop.at[d, "bus"])
            terminal = xd.loc[d, ["p_mw", "q_mvar"]].values
        ref = int(ref_of_unit[d])
        e_vm = ex.res_bus.at[internal, "vm_pu"]
        e_va = ex.res_bus.at[internal, "va_degree"] - ex.res_bus.at[ref, "va_degree"]
        np.testing.assert_allclose(
            rd.loc[d, ["p_mw", "q_mvar"]].values.astype(float),
            terminal.astype(float),
            rtol=0,
            atol=tol,
        )
        np.testing.assert_allclose(
            rd.loc[d, ["p_internal_mw", "q_internal_mvar"]].values.astype(float),
            xd.loc[d, ["p_mw", "q_mvar"]].values.astype(float),
            rtol=0,
            atol=tol,
        )
        assert rd.at[d, "vm_internal_pu"] == pytest.approx(e_vm, abs=tol)
        va_e = rd.at[d, "va_internal_degree"] - net.res_bus.at[ref, "va_degree"]
        assert va_e == pytest.approx(e_va, abs=1e3 * tol)
        for flag in ("at_p_min", "at_p_max", "at_q_min", "at_q_max"):
            assert rd.at[d, flag] == xd.at[d, flag]


def cigre_vi(cigre):
    # DG2: purely reactive, DG4: r + jx (realistic: ~0.1-0.3 pu on a ~30 kVA unit)
    return with_virtual(cigre, {1: (0.0, 0.1), 3: (0.02, 0.08)})


def meshed_vi():
    # G1 at an MV bus, G2 behind the transformer at an LV bus with a ZIP load (kept small:
    # the nested Q loop slows down as a virtual reactance grows, 0.03 ohm: 1700 flows)
    return with_virtual(meshed_mv_lv_net(), {1: (0.5, 4.0), 2: (0.002, 0.006)})


def two_islands_vi():
    return with_virtual(two_island_net(), {1: (0.0, 0.05), 2: (0.02, 0.06)})


NETS = {"cigre": None, "meshed": meshed_vi, "two_islands": two_islands_vi}


@pytest.mark.parametrize(
    "case, algorithm",
    [
        # meshed by nested: two nested solves of the meshed net (~2 s each), in the full
        # suite; the meshed net by Newton and nested on the other two stay
        pytest.param(c, a, marks=pytest.mark.slow) if (c, a) == ("meshed", "nested") else (c, a)
        for c in NETS
        for a in ALGORITHMS
    ],
)
def test_matches_explicit_model(cigre, case, algorithm):
    net = cigre_vi(cigre) if case == "cigre" else NETS[case]()
    ex, where = explicit(net)
    ppi.runpp_droop(net, algorithm=algorithm)
    # nested: the same temporary slack buses (the explicit net's default would be the
    # internal bus of an island's first unit), so both follow the same loops
    ppi.runpp_droop(ex, algorithm=algorithm, slack_bus=[int(b) for b in net.res_island.ref_bus])
    assert_matches_explicit(net, ex, where)
    # the independent reference: the test's own z_v(f) on the frozen pandapower re-solve
    assert_reference(net, algorithm)
    # the internal buses stay out of res_bus; the terminal P/Q differ from the internal
    pd.testing.assert_index_equal(net.res_bus.index, net.bus.index)
    assert net.res_island.n_bus.sum() == len(net.bus)
    d = list(where)[0]
    assert net.res_droop.at[d, "q_mvar"] < net.res_droop.at[d, "q_internal_mvar"]
    assert net.res_droop.at[d, "vm_internal_pu"] > net.res_droop.at[d, "vm_pu"]


def test_first_unit_with_virtual_impedance_keeps_reference_at_its_bus(cigre):
    net = with_virtual(cigre, {0: (0.01, 0.1), 4: (0.0, 0.05)})
    ex, where = explicit(net)
    for algorithm in ALGORITHMS:
        ppi.runpp_droop(net, algorithm=algorithm)
        ppi.runpp_droop(ex, algorithm="newton")
        assert_matches_explicit(net, ex, where, tol=TOL if algorithm == "newton" else 1e-6)
        ref = int(net.droop.bus.iloc[0])
        assert net.res_island.ref_bus[0] == ref
        assert net.res_bus.at[ref, "va_degree"] == 0.0
        assert net.res_droop.at[0, "va_internal_degree"] > 0.0  # E leads its terminal


def test_newton_and_nested_agree(cigre):
    net = with_virtual(cigre, {d: (0.01 * d, 0.05 + 0.02 * d) for d in cigre.droop.index})
    ppi.runpp_droop(net)
    newton = {k: copy.deepcopy(net[k]) for k in ("res_bus", "res_droop", "res_island")}
    ppi.runpp_droop(net, algorithm="nested")
    assert net.res_island.f_hz[0] == pytest.approx(newton["res_island"].f_hz[0], abs=1e-6)
    np.testing.assert_allclose(net.res_bus.vm_pu, newton["res_bus"].vm_pu, atol=3e-7)
    np.testing.assert_allclose(net.res_bus.va_degree, newton["res_bus"].va_degree, atol=1e-5)
    cols = ["p_mw", "q_mvar", "p_internal_mw", "q_internal_mvar", "vm_internal_pu"]
    np.testing.assert_allclose(
        net.res_droop[cols].values.astype(float),
        newton["res_droop"][cols].values.astype(float),
        atol=1e-7,
    )


def test_reactance_scales_with_frequency(cigre):
    """Far off f_nom (f_ref = 54 Hz on a 50 Hz net, f > 52 Hz): the terminal power follows
    S_t = V_t conj((E - V_t) / (r + j x f/f_nom)), not the f_nom reactance; and the
    explicit model (whose impedance the package rescales too) still agrees."""
    cigre.droop["f_ref_hz"] = 54.0
    net = with_virtual(cigre, {1: (0.01, 0.2), 3: (0.0, 0.15)})
    ex, where = explicit(net)
    for algorithm in ALGORITHMS:
        ppi.runpp_droop(net, algorithm=algorithm)
        f = net.res_island.f_hz[0]
        assert f > 52.0
        z_base = 0.4**2 / net.sn_mva
        for d in (1, 3):
            row = net.res_droop.loc[d]
            e = row.vm_internal_pu * np.exp(1j * np.deg2rad(row.va_internal_degree))
            v = row.vm_pu * np.exp(1j * np.deg2rad(row.va_degree))
            r, x = net.droop.at[d, "r_virtual_ohm"], net.droop.at[d, "x_virtual_ohm"]
            s_t = {
                ff: v * np.conj((e - v) / ((r + 1j * x * ff / 50.0) / z_base)) * net.sn_mva
                for ff in (f, 50.0)
            }
            s_int = e * np.conj((e - v) / ((r + 1j * x * f / 50.0) / z_base)) * net.sn_mva
            assert row.p_mw + 1j * row.q_mvar == pytest.approx(s_t[f], abs=1e-9)
            # (the droop law's value; the bus balance holds to tolerance_mva = 1e-8)
            assert row.p_internal_mw + 1j * row.q_internal_mvar == pytest.approx(s_int, abs=2e-8)
            assert abs(row.q_mvar - s_t[50.0].imag) > 1e-4  # the f_nom reactance is wrong
        ppi.runpp_droop(ex, algorithm=algorithm)
        assert_matches_explicit(net, ex, where)


def test_newton_converges_in_few_iterations(cigre):
    net = with_virtual(cigre, {d: (0.0, 0.1) for d in cigre.droop.index})
    ppi.runpp_droop(net)
    iterations = len(net.res_droop_history) - 1
    assert iterations <= 4  # 3 without virtual impedance
    assert net.res_droop_history.max_mismatch_mva.iloc[-1] < 1e-8


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_limits_apply_at_the_internal_source(cigre, algorithm):
    net = cigre_vi(cigre)
    net.droop.loc[3, "q_max_mvar"] = 0.009
    net.droop.loc[1, "p_max_mw"] = 0.02
    ex, where = explicit(net)
    ppi.runpp_droop(net, algorithm=algorithm)
    ppi.runpp_droop(ex, algorithm=algorithm)
    tol = TOL if algorithm == "newton" else 1e-6
    assert_matches_explicit(net, ex, where, tol=tol)
    rd = net.res_droop
    assert rd.at[3, "at_q_max"] and rd.at[1, "at_p_max"]
    assert rd.at[3, "q_internal_mvar"] == pytest.approx(0.009, abs=1e-9)
    assert rd.at[3, "q_mvar"] < 0.009 - 1e-5  # the terminal gets less (I^2 x_v)
    assert rd.at[1, "p_internal_mw"] == pytest.approx(0.02, abs=1e-9)
    assert rd.at[1, "p_mw"] == pytest.approx(0.02, abs=1e-9)  # r_v = 0: no P loss


def test_rating_limit_with_virtual_impedance(cigre):
    net = cigre_vi(cigre)
    net.droop.loc[3, "sn_mva"] = 0.042
    ex, where = explicit(net)
    ppi.runpp_droop(net)
    ppi.runpp_droop(ex)
    assert_matches_explicit(net, ex, where)
    row = net.res_droop.loc[3]
    assert row.at_q_max
    assert np.hypot(row.p_internal_mw, row.q_internal_mvar) == pytest.approx(0.042, abs=1e-9)


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_voltage_holding_unit_holds_its_internal_voltage(cigre, algorithm):
    cigre.droop.loc[2, ["nq_pu_per_mvar", "vm_ref_pu"]] = [0.0, 1.01]
    net = with_virtual(cigre, {2: (0.0, 0.1), 4: (0.01, 0.05)})
    ex, where = explicit(net)
    ppi.runpp_droop(net, algorithm=algorithm)
    ppi.runpp_droop(ex, algorithm=algorithm)
    assert net.res_droop.at[2, "vm_internal_pu"] == pytest.approx(1.01, abs=1e-9)
    assert net.res_droop.at[2, "vm_pu"] < 1.01 - 1e-3
    assert_matches_explicit(net, ex, where, tol=TOL if algorithm == "newton" else 1e-6)


def test_two_voltage_holding_units_at_one_bus_with_virtual_impedances(cigre):
    """Each holds its own |E|: their Q split is set by the impedances (allowed; without
    virtual impedances two such units at one bus are refused)."""
    bus = int(cigre.droop.at[2, "bus"])
    cigre.droop.loc[2, ["nq_pu_per_mvar", "vm_ref_pu"]] = [0.0, 1.0]
    ppi.create_droop(cigre, bus, 50.0, 0.0, f_ref_hz=51.0, vm_ref_pu=1.01)
    net = with_virtual(cigre, {2: (0.0, 0.1), 6: (0.0, 0.2)})
    ex, where = explicit(net)
    ppi.runpp_droop(net)
    ppi.runpp_droop(ex)
    assert_matches_explicit(net, ex, where)
    np.testing.assert_allclose(net.res_droop.vm_internal_pu.loc[[2, 6]], [1.0, 1.01], atol=1e-9)


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_isochronous_unit_with_virtual_impedance(cigre, algorithm):
    cigre.droop.loc[0, ["mp_hz_per_mw", "f_ref_hz"]] = [0.0, 50.0]
    net = with_virtual(cigre, {0: (0.0, 0.1), 3: (0.02, 0.05)})
    ex, where = explicit(net)
    ppi.runpp_droop(net, algorithm=algorithm)
    ppi.runpp_droop(ex, algorithm="newton")
    assert net.res_island.f_hz[0] == 50.0
    assert_matches_explicit(net, ex, where, tol=TOL if algorithm == "newton" else 1e-6)


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_purely_resistive_virtual_impedance(cigre, algorithm):
    """x_v = 0: the DC start (Newton) and pandapower's (nested) cannot divide by x."""
    net = with_virtual(cigre, {1: (0.05, 0.0)})
    ex, where = explicit(net)
    ppi.runpp_droop(net, algorithm=algorithm)
    ppi.runpp_droop(ex, algorithm=algorithm, slack_bus=[int(net.res_island.ref_bus[0])])
    assert_matches_explicit(net, ex, where)
    rd = net.res_droop.loc[1]
    assert rd.p_mw < rd.p_internal_mw - 1e-6  # I^2 r_v


def test_zero_nan_or_missing_columns_mean_no_virtual_impedance(cigre):
    ppi.runpp_droop(cigre)
    plain = cigre.res_bus.copy(), cigre.res_droop.copy()
    for fill in (0.0, np.nan, None):
        net = copy.deepcopy(cigre)
        if fill is None:
            net.droop = net.droop.drop(columns=VI)  # a net saved before the columns existed
        else:
            net.droop[VI] = fill
        ppi.runpp_droop(net)
        pd.testing.assert_frame_equal(net.res_bus, plain[0], rtol=0, atol=0)
        pd.testing.assert_frame_equal(net.res_droop, plain[1], rtol=0, atol=0)
    rd = plain[1]
    np.testing.assert_array_equal(rd.p_internal_mw, rd.p_mw)
    np.testing.assert_array_equal(rd.vm_internal_pu, rd.vm_pu)


def test_results_balance_at_the_terminals(cigre):
    net = cigre_vi(cigre)
    ppi.runpp_droop(net)
    isl = net.res_island.loc[0]
    # the units' total from pandapower's element results: loads' draw plus line losses
    supplied = net.res_load.p_mw.sum() + net.res_line.pl_mw.sum()
    assert isl.p_droop_mw == pytest.approx(supplied, abs=1e-9)
    assert isl.p_droop_mw == pytest.approx(isl.p_load_mw + isl.p_loss_mw, abs=1e-9)
    assert isl.q_droop_mvar == pytest.approx(isl.q_load_mvar + isl.q_loss_mvar, abs=1e-9)
    p_line_loss = net.res_line.pl_mw.sum()
    assert isl.p_loss_mw == pytest.approx(p_line_loss, abs=1e-9)  # no virtual impedance loss
    bus = int(net.droop.at[3, "bus"])
    load = net.res_load.p_mw[net.load.bus == bus].sum()
    assert net.res_bus.at[bus, "p_mw"] == pytest.approx(
        load - net.res_droop.at[3, "p_mw"], abs=1e-12
    )


def test_restart_from_results_uses_the_internal_voltages(cigre):
    net = cigre_vi(cigre)
    ppi.runpp_droop(net)
    first = net.res_bus.copy()
    ppi.runpp_droop(net, init="results")
    assert len(net.res_droop_history) - 1 <= 1
    np.testing.assert_allclose(net.res_bus.vm_pu, first.vm_pu, atol=1e-10)


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_user_net_unchanged(cigre, algorithm):
    net = cigre_vi(cigre)
    before = input_tables_json(net)
    n_bus, n_imp = len(net.bus), len(net.impedance)
    ppi.runpp_droop(net, algorithm=algorithm)
    assert input_tables_json(net) == before
    assert (len(net.bus), len(net.impedance)) == (n_bus, n_imp)


def test_json_round_trip(cigre, tmp_path):
    net = cigre_vi(cigre)
    ppi.runpp_droop(net)
    path = tmp_path / "net.json"
    pp.to_json(net, str(path))
    loaded = pp.from_json(str(path))
    pd.testing.assert_frame_equal(loaded.droop, net.droop)
    ppi.runpp_droop(loaded)
    pd.testing.assert_frame_equal(loaded.res_droop, net.res_droop, rtol=0, atol=1e-12)
    pd.testing.assert_frame_equal(loaded.res_bus, net.res_bus, rtol=0, atol=1e-12)


def test_create_keywords(cigre):
    idx = ppi.create_droop(cigre, 5, 50.0, 4.0, r_virtual_ohm=0.01, x_virtual_ohm=0.1)
    assert cigre.droop.loc[idx, VI].tolist() == [0.01, 0.1]
    assert cigre.droop.loc[0, VI].isna().all()
    assert {c: str(t) for c, t in cigre.droop.dtypes.items()} == DROOP_COLUMNS
    idx = ppi.create_droops(cigre, [5, 6], 50.0, 4.0, x_virtual_ohm=[0.1, 0.2])
    assert cigre.droop.loc[idx, "x_virtual_ohm"].tolist() == [0.1, 0.2]
    assert cigre.droop.loc[idx, "r_virtual_ohm"].isna().all()
    idx = ppi.create_droop_from_limits(
        cigre, 5, 0.03, 0.02, 51.0, 49.0, 1.05, 0.95, x_virtual_ohm=0.3
    )
    assert cigre.droop.at[idx, "x_virtual_ohm"] == 0.3


@pytest.mark.parametrize("column", VI)
@pytest.mark.parametrize("value", [-0.01, np.inf, -np.inf, "big", True])
def test_bad_values_are_refused(cigre, column, value):
    if isinstance(value, (str, bool)):
        cigre.droop[column] = cigre.droop[column].astype(object)
    cigre.droop.loc[2, column] = value
    before = input_tables_json(cigre)
    match = (
        rf"net\.droop row 2, column '{column}': must be >= 0 ohm"
        if value == -0.01
        else rf"net\.droop row 2, column '{column}': must be a finite number >= 0"
    )
    with pytest.raises(ppi.DroopInputError, match=match):
        ppi.runpp_droop(cigre)
    assert not cigre.converged
    assert input_tables_json(cigre) == before


def test_out_of_service_unit_with_bad_value_is_ignored(cigre):
    """The unit out of service, its bad value is not read: the result is the one of the
    same net without that row."""
    without = copy.deepcopy(cigre)
    without.droop = without.droop.drop(index=2)
    ppi.runpp_droop(without)
    cigre.droop.loc[2, "x_virtual_ohm"] = -1.0
    cigre.droop.loc[2, "in_service"] = False
    ppi.runpp_droop(cigre)
    assert cigre.converged
    np.testing.assert_allclose(cigre.res_bus.vm_pu, without.res_bus.vm_pu, rtol=0, atol=1e-12)
    np.testing.assert_allclose(cigre.res_island.f_hz, without.res_island.f_hz, rtol=0, atol=1e-12)


def test_model_branch_follows_the_frequency_law():
    """The internal bus and its branch in the model: y = 1/(r + j x f/f_nom) between the
    internal and the terminal bus, and dY_bus/df equals finite differences."""
    net = meshed_vi()
    options = dict(ppi.default_options)
    model = build_island_model(net, validate_net(net), options)
    vi = model.units.virtual
    assert len(vi) == 2 and model.n_bus == len(net.bus) + 2
    np.testing.assert_array_equal(model.units.bus[vi.unit], vi.bus)
    np.testing.assert_array_equal(
        model.units.term_bus[vi.unit], model.topology.bus_lookup[net.droop.bus.values[vi.unit]]
    )
    f = np.array([51.7])
    y = model.ybus(f).toarray()
    z_base = net.bus.vn_kv.loc[net.droop.bus.values[vi.unit]].values ** 2 / net.sn_mva
    r = net.droop.r_virtual_ohm.values[vi.unit] / z_base
    x = net.droop.x_virtual_ohm.values[vi.unit] / z_base
    y_v = 1.0 / (r + 1j * x * f[0] / net.f_hz)
    term = model.units.term_bus[vi.unit]
    np.testing.assert_allclose(y[vi.bus, vi.bus], y_v, rtol=1e-12)
    np.testing.assert_allclose(y[vi.bus, term], -y_v, rtol=1e-12)
    h = 1e-4
    _, dy = model.ybus_and_derivative(f)
    fd = (model.ybus(f + h) - model.ybus(f - h)).toarray() / (2 * h)
    np.testing.assert_allclose(dy.toarray(), fd, rtol=1e-6, atol=1e-8 * np.abs(fd).max())
    assert np.abs(dy.toarray()[vi.bus, vi.bus]).min() > 0  # the virtual branch is in dY/df
