"""convert_to_droop: the generators a pandapower net has become droop units."""

import copy
import functools
import warnings

import numpy as np
import pandapower as pp
import pandapower.networks as pn
import pandas as pd
import pytest
from helpers import empty_network, fresh

import pp_islanded as ppi


def small_net() -> pp.pandapowerNet:
    """A 20 kV feeder (cable capacitance) with an sgen, a gen, a storage and two loads."""
    net = empty_network(f_hz=50.0)
    b = [pp.create_bus(net, 20.0) for _ in range(4)]
    for i in range(3):
        pp.create_line_from_parameters(
            net,
            b[i],
            b[i + 1],
            2.0,
            r_ohm_per_km=0.16,
            x_ohm_per_km=0.12,
            c_nf_per_km=270.0,
            max_i_ka=0.4,
        )
    pp.create_load(net, b[2], p_mw=1.2, q_mvar=0.4)
    pp.create_load(net, b[3], p_mw=0.8, q_mvar=0.3)
    pp.create_sgen(net, b[0], p_mw=0.6, q_mvar=0.1, sn_mva=1.5, scaling=0.5, name="pv")
    pp.create_gen(
        net,
        b[1],
        p_mw=0.5,
        vm_pu=1.01,
        sn_mva=2.0,
        max_p_mw=1.8,
        min_p_mw=0.0,
        max_q_mvar=1.0,
        min_q_mvar=-1.0,
    )
    pp.create_storage(
        net, b[3], p_mw=-0.3, q_mvar=-0.05, max_e_mwh=2.0, sn_mva=1.0, max_p_mw=0.8, min_p_mw=-0.9
    )
    return net


def test_sgen():
    net = small_net()
    idx = ppi.convert_to_droop(net, "sgen")
    assert list(idx) == [0]
    d = net.droop.loc[0]
    assert d.bus == 0 and d["name"] == "pv"
    assert d.mp_hz_per_mw == pytest.approx(0.04 * 50.0 / 1.5)
    assert d.nq_pu_per_mvar == pytest.approx(0.04 / 1.5)
    assert d.p_ref_mw == pytest.approx(0.3) and d.q_ref_mvar == pytest.approx(0.05)
    assert d.f_ref_hz == 50.0 and d.vm_ref_pu == 1.0
    assert d.sn_mva == 1.5 and np.isnan(d.p_max_mw)
    assert d.element == "sgen" and d.element_index == 0
    assert not net.sgen.in_service.at[0]


def test_gen_takes_its_voltage_and_limits():
    net = small_net()
    ppi.convert_to_droop(net, "gen", p_droop_percent=5.0, q_droop_percent=2.0)
    d = net.droop.iloc[0]
    assert d.mp_hz_per_mw == pytest.approx(0.05 * 50.0 / 2.0)
    assert d.nq_pu_per_mvar == pytest.approx(0.02 / 2.0)
    assert d.vm_ref_pu == 1.01 and d.q_ref_mvar == 0.0 and d.p_ref_mw == 0.5
    assert (d.p_min_mw, d.p_max_mw, d.q_min_mvar, d.q_max_mvar) == (0.0, 1.8, -1.0, 1.0)
    assert d.element == "gen" and not net.gen.in_service.at[0]


def test_storage_in_generator_sign():
    net = small_net()
    ppi.convert_to_droop(net, "storage")
    d = net.droop.iloc[0]
    assert d.p_ref_mw == pytest.approx(0.3) and d.q_ref_mvar == pytest.approx(0.05)
    # charging limit 0.8 MW (load sign) is -0.8 MW generator sign; discharging 0.9 MW
    assert (d.p_min_mw, d.p_max_mw) == (-0.8, 0.9)
    assert d.mp_hz_per_mw == pytest.approx(0.04 * 50.0 / 1.0)


def test_ext_grid_from_a_previous_runpp():
    net = small_net()
    pp.create_ext_grid(net, 0, vm_pu=1.02)
    pp.runpp(net)
    p = float(net.res_ext_grid.p_mw.at[0])
    ppi.convert_to_droop(net, "ext_grid", sn_mva=5.0)
    d = net.droop.iloc[0]
    assert d.p_ref_mw == pytest.approx(p) and d.q_ref_mvar == 0.0 and d.vm_ref_pu == 1.02
    assert d.mp_hz_per_mw == pytest.approx(0.04 * 50.0 / 5.0)
    assert not net.ext_grid.in_service.at[0]


def test_ext_grid_without_results_starts_at_zero():
    net = small_net()
    pp.create_ext_grid(net, 0)
    with pytest.warns(UserWarning) as record:
        ppi.convert_to_droop(net, "ext_grid", sn_mva=5.0)
    assert net.droop.p_ref_mw.iloc[0] == 0.0
    said = [str(w.message) for w in record]
    assert len(said) == 1 and "p_ref_mw = 0 for row 0: no res_ext_grid.p_mw" in said[0]
    assert "the rating sn_mva of" not in said[0]  # sn_mva was given


def test_ext_grid_says_what_it_assumed():
    """MATPOWER's case9: the ext_grid's max_p_mw (250 MW, a generator's Pmax in the case
    file) becomes the rating, and p_ref_mw is 0 without a previous runpp."""
    net = fresh(pn.case9)
    with pytest.warns(UserWarning) as record:
        ppi.convert_to_droop(net, "ext_grid")
    said = [str(w.message) for w in record if "convert_to_droop" in str(w.message)]
    assert len(said) == 1
    assert "the rating sn_mva of row 0 is its max_p_mw (250 MVA)" in said[0]
    assert "p_ref_mw = 0 for row 0" in said[0]
    assert net.droop.mp_hz_per_mw.iloc[0] == pytest.approx(0.04 * 60.0 / 250.0)
    # with a rating and a previous runpp nothing is assumed
    net = fresh(pn.case9)
    pp.runpp(net)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ppi.convert_to_droop(net, "ext_grid", sn_mva=300.0)


def test_rating_fallbacks():
    net = small_net()
    pp.create_sgen(net, 1, p_mw=0.4, max_p_mw=0.7)  # no sn_mva: max_p_mw
    pp.create_sgen(net, 2, p_mw=-0.25)  # neither: |p_mw|
    idx = ppi.convert_to_droop(net, "sgen", index=[1, 2])
    np.testing.assert_allclose(
        net.droop.loc[idx, "mp_hz_per_mw"], 0.04 * 50 / np.array([0.7, 0.25])
    )
    # the argument wins, scalar or per element
    net = small_net()
    idx = ppi.convert_to_droop(net, "sgen", sn_mva=[3.0])
    assert net.droop.mp_hz_per_mw.at[idx[0]] == pytest.approx(0.04 * 50 / 3.0)


def _snapshot(net):
    return {t: copy.deepcopy(net[t]) for t in ("sgen", "gen", "storage", "ext_grid")}, (
        copy.deepcopy(net.droop) if "droop" in net else None
    )


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda n: ppi.convert_to_droop(n, "sgen"), r"net\.sgen row 1, column 'sn_mva': no rating"),
        (lambda n: ppi.convert_to_droop(n, "load"), r"'load' cannot be converted"),
        (lambda n: ppi.convert_to_droop(n, "sgen", index=[7]), r"net\.sgen row \[7\]: no such"),
        (lambda n: ppi.convert_to_droop(n, "sgen", sn_mva=[1, 2, 3]), r"3 values for 2"),
        (lambda n: ppi.convert_to_droop(n, "sgen", p_droop_percent=-1), r"p_droop_percent"),
    ],
)
def test_refusals_leave_the_net_unchanged(call, match):
    net = small_net()
    pp.create_sgen(net, 2, p_mw=0.0)  # no rating at all
    before, droop = _snapshot(net)
    with pytest.raises(ppi.DroopInputError, match=match):
        call(net)
    after, droop_after = _snapshot(net)
    for t in before:
        assert before[t].equals(after[t])
    assert droop is None and droop_after is None


def test_limits_off():
    net = small_net()
    ppi.convert_to_droop(net, "gen", limits=False)
    d = net.droop.iloc[0]
    assert np.isnan([d.p_min_mw, d.p_max_mw, d.q_min_mvar, d.q_max_mvar, d.sn_mva]).all()


def test_origin_columns_survive_json_and_validation():
    net = small_net()
    ppi.convert_to_droop(net, "sgen")
    ppi.create_droop(net, 2, 0.5, 0.05)  # created directly: no origin
    loaded = pp.from_json_string(pp.to_json(net))
    assert (loaded.droop.dtypes == net.droop.dtypes).all()
    assert loaded.droop.element.tolist()[0] == "sgen" and loaded.droop.element_index.isna().iloc[1]
    empty = ppi.create.empty_droop_table()
    assert {"element", "element_index"} <= set(empty.columns)


def frozen(net):
    """Plain pandapower: units as sgens at their solved P/Q, reactances scaled by f, the
    reference bus as ext_grid at its solved voltage."""
    k = float(net.res_island.f_hz.iloc[0]) / net.f_hz
    work = copy.deepcopy(net)
    work.line["x_ohm_per_km"] *= k
    work.line["c_nf_per_km"] *= k
    for d in net.droop.index:
        pp.create_sgen(
            work,
            net.droop.bus.at[d],
            p_mw=net.res_droop.p_mw.at[d],
            q_mvar=net.res_droop.q_mvar.at[d],
        )
    ref = int(net.res_island.ref_bus.iloc[0])
    pp.create_ext_grid(work, ref, vm_pu=net.res_bus.vm_pu.at[ref], va_degree=0.0)
    del work["droop"]
    return work


def test_converted_net_solves_and_pandapower_agrees():
    net = small_net()
    for element in ("sgen", "gen", "storage"):
        ppi.convert_to_droop(net, element)
    ppi.runpp_droop(net, tolerance_mva=1e-11)
    assert net.converged
    f = float(net.res_island.f_hz.iloc[0])
    # every unit on its law with the gains of the 4 % rule: f = 50 - 0.04*50/S (P - p_ref)
    s = np.array([1.5, 2.0, 1.0])
    p_ref = np.array([0.3, 0.5, 0.3])
    np.testing.assert_allclose(f, 50.0 - 2.0 / s * (net.res_droop.p_mw.values - p_ref), atol=1e-9)
    work = frozen(net)
    pp.runpp(work, tolerance_mva=1e-11)
    np.testing.assert_allclose(work.res_bus.vm_pu, net.res_bus.vm_pu, atol=1e-8)
    np.testing.assert_allclose(work.res_bus.va_degree, net.res_bus.va_degree, atol=1e-6)
    assert abs(work.res_ext_grid.p_mw.iloc[0]) < 1e-8


# ----------------------------------------------------------------------------- revert_droop
RESULTS = ("res_bus", "res_line", "res_trafo", "res_load", "res_sgen", "res_gen", "res_ext_grid")


def grid_connected():
    net = small_net()
    pp.create_ext_grid(net, 0)
    return net


def assert_reverted(original, net) -> None:
    """``net`` has every table of ``original`` as it was, and runpp gives its result."""
    new = {k for k in set(net.keys()) - set(original.keys()) if not k.startswith("_")}
    assert new <= {"droop", "island"}
    assert pp.toolbox.nets_equal(
        original, net, check_without_results=True, exclude_elms=["droop", "island"]
    )
    assert len(net.droop) == 0 and "droop_origin" not in net
    want = copy.deepcopy(original)
    pp.runpp(want)
    pp.runpp(net)
    for table in RESULTS:
        if len(want[table]):
            pd.testing.assert_frame_equal(net[table], want[table], rtol=0, atol=1e-10)


@pytest.mark.parametrize(
    "make, element",
    [
        (functools.partial(fresh, pn.case9), "ext_grid"),
        (functools.partial(fresh, pn.case9), "gen"),
        # 153 sgens: the case9 rows on a large net, in the full suite
        pytest.param(functools.partial(fresh, pn.mv_oberrhein), "sgen", marks=pytest.mark.slow),
        (grid_connected, "storage"),
    ],
    ids=["case9-ext_grid", "case9-gen", "mv_oberrhein-sgen", "grid_connected-storage"],
)
def test_revert_gives_the_original_net_and_result(make, element):
    net = make()
    original = copy.deepcopy(net)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # ext_grid: its assumptions
        idx = ppi.convert_to_droop(net, element)
    assert len(idx) and not net[element].in_service.any()
    removed = ppi.revert_droop(net)
    assert list(removed) == list(idx)
    assert_reverted(original, net)


def test_revert_restores_the_former_service_state_and_one_kind():
    net = grid_connected()
    pp.create_sgen(net, 2, p_mw=0.2, sn_mva=0.5, in_service=False)
    original = copy.deepcopy(net)
    sgens = ppi.convert_to_droop(net, "sgen", index=[0, 1])  # the second is out of service
    gens = ppi.convert_to_droop(net, "gen")
    net = pp.from_json_string(pp.to_json(net))  # the record travels with the net
    ppi.runpp_droop(net)
    assert list(ppi.revert_droop(net, "gen")) == list(gens)
    assert net.gen.in_service.tolist() == [True]
    assert net.droop.index.tolist() == list(sgens) and net.res_droop.index.tolist() == list(sgens)
    assert net.droop_origin.index.tolist() == list(sgens)
    assert list(ppi.revert_droop(net)) == list(sgens)
    assert net.sgen.in_service.tolist() == [True, False]
    assert len(net.res_droop) == 0
    del net["res_droop"], net["res_island"], net["res_droop_history"]  # runpp_droop's
    net["converged"] = False
    assert_reverted(original, net)


def test_revert_keeps_units_created_directly():
    net = small_net()
    ppi.create_droop(net, 2, 0.5, 0.05)
    ppi.convert_to_droop(net, "sgen")
    assert ppi.revert_droop(net).tolist() == [1]
    assert net.droop.index.tolist() == [0] and net.sgen.in_service.all()
    assert ppi.revert_droop(net).tolist() == []


def test_revert_refusals_leave_the_net_unchanged():
    net = small_net()
    ppi.convert_to_droop(net, "sgen")
    with pytest.raises(ppi.DroopInputError, match=r"'load' cannot be converted"):
        ppi.revert_droop(net, "load")
    net.sgen = net.sgen.drop(0)
    before = copy.deepcopy(net.droop), copy.deepcopy(net.droop_origin)
    with pytest.raises(ppi.DroopInputError, match=r"net\.droop row 0, column 'element_index'"):
        ppi.revert_droop(net)
    assert net.droop.equals(before[0]) and net.droop_origin.equals(before[1])


# -------------------------------------------------------- profiles of converted elements
def converted_net():
    """small_net with a second (kept) sgen; sgen 0, the gen and the storage converted."""
    net = small_net()
    pp.create_sgen(net, 2, p_mw=0.2, q_mvar=0.0, sn_mva=0.5)
    ppi.convert_to_droop(net, "sgen", index=[0])
    ppi.convert_to_droop(net, "gen")
    ppi.convert_to_droop(net, "storage")
    return net


@pytest.mark.parametrize(
    "key, element, match",
    [
        (
            "sgen.p_mw",
            0,
            r"net\.sgen row \[0\], column 'p_mw': profile 'sgen\.p_mw' drives sgens 0 that "
            r"convert_to_droop replaced by droop units 0.*'droop\.p_ref_mw' instead.*"
            r"profiles\['droop\.p_ref_mw'\] = profiles\.pop\('sgen\.p_mw'\)\[\[0\]\]"
            r"\.set_axis\(\[0\], axis=1\)",
        ),
        ("sgen.scaling", 0, r"'droop\.p_ref_mw' and 'droop\.q_ref_mvar' instead"),
        ("gen.vm_pu", 0, r"drives gens 0 .* droop units 1.*'droop\.vm_ref_pu'"),
        ("storage.p_mw", 0, r"droop units 2.*= -profiles\.pop\('storage\.p_mw'\)"),
    ],
)
def test_a_profile_of_converted_elements_is_refused(key, element, match):
    net = converted_net()
    profiles = {key: pd.DataFrame({element: [0.1, 0.2]})}
    with pytest.raises(ppi.DroopInputError, match=match):
        ppi.run_batch(net, profiles, progress=False)


def test_const_controls_of_kept_sgens_run_of_converted_ones_are_refused():
    from pandapower.control import ConstControl
    from pandapower.timeseries import DFData

    net = converted_net()
    data = DFData(pd.DataFrame({"pv": [0.1, 0.2], "other": [0.2, 0.1]}))
    ConstControl(net, "sgen", "p_mw", element_index=[1], data_source=data, profile_name=["other"])
    profiles = ppi.profiles_from_controllers(net)  # sgen 1 is kept: its profile still runs
    res = ppi.run_batch(net, profiles, progress=False)
    assert res["converged"].all()
    for step, p in enumerate([0.2, 0.1]):
        one = copy.deepcopy(net)
        one.sgen.loc[1, "p_mw"] = p
        ppi.runpp_droop(one)
        np.testing.assert_allclose(res["res_droop.p_mw"].loc[step], one.res_droop.p_mw, atol=1e-9)
    ConstControl(net, "sgen", "p_mw", element_index=[0], data_source=data, profile_name=["pv"])
    with pytest.raises(
        ppi.DroopInputError,
        match=r"net\.controller row 1, column 'object': a ConstControl's profile 'sgen\.p_mw' "
        r"drives sgens 0 .*'droop\.p_ref_mw'",
    ):
        ppi.profiles_from_controllers(net)
