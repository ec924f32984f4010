"""One UserWarning after a converged solve at an implausible frequency or voltage."""

import warnings

import pytest

import pp_islanded as ppi


def solve(net, **kwargs) -> list[str]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ppi.runpp_droop(net, **kwargs)
    assert net.converged
    return [str(w.message) for w in caught if issubclass(w.category, UserWarning)]


def test_plausible_cigre_is_silent():
    assert solve(ppi.networks.cigre_lv_residential_island()) == []


def test_gains_in_the_wrong_unit_warn_once():
    net = ppi.networks.cigre_lv_residential_island()
    net.droop["mp_hz_per_mw"] *= 30  # the case: converges at about 2 Hz
    messages = solve(net)
    assert len(messages) == 1
    f = float(net.res_island.f_hz.iloc[0])
    assert f < 0.05 * 50.0  # the state really is absurd (independent of the message)
    assert "island 0" in messages[0] and "mp_hz_per_mw" in messages[0]
    assert f"{f:.4g} Hz" in messages[0]


def test_overload_warns_with_the_buses():
    net = ppi.networks.cigre_lv_residential_island()
    net.load["p_mw"] *= 4.5
    net.load["q_mvar"] *= 4.5
    messages = solve(net)
    assert len(messages) == 1
    low = net.res_bus.index[net.res_bus.vm_pu < 0.85]
    assert len(low) > 0 and net.res_bus.vm_pu.min() < 0.75
    assert "overload" in messages[0]
    assert str([int(b) for b in low[:10]]) in messages[0]
    assert "island 0" in messages[0]  # 43 Hz is outside the +-5 % band too


@pytest.mark.parametrize("algorithm", ["newton", "nested"])
def test_the_option_turns_it_off(algorithm):
    net = ppi.networks.cigre_lv_residential_island()
    net.droop["mp_hz_per_mw"] *= 30
    assert solve(net, algorithm=algorithm, check_plausibility=False) == []
    assert ppi.default_options["check_plausibility"] is True
