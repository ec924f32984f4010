"""pandapower's run_timeseries + OutputWriter log res_island without index=, NaN when a
step fails."""

import numpy as np
import pytest
from conftest import two_island_net
from helpers import control_load_p
from pandapower.timeseries import OutputWriter, run_timeseries

import pp_islanded as ppi

PROFILE = np.array([1.0, 1.1, 40.0, 0.9])  # step 2: far beyond the units' ratings


def _run(net, continue_on_divergence=True, profile=PROFILE):
    control_load_p(net, profile)
    ow = OutputWriter(net, time_steps=range(len(profile)), log_variables=[])
    ow.log_variable("res_island", "f_hz")  # no index=
    ow.log_variable("res_island", "p_load_mw")
    ow.log_variable("res_droop", "p_mw")
    run_timeseries(
        net,
        time_steps=range(len(profile)),
        run=ppi.runpp_droop,
        verbose=False,
        continue_on_divergence=continue_on_divergence,
    )
    return ow


@pytest.fixture(scope="module")
def logged():
    net = ppi.networks.cigre_lv_residential_island()
    loads = net.load.p_mw.values.copy()
    ppi.runpp_droop(net)  # solved once: net.island exists
    assert list(net.island.index) == [0]
    return _run(net), loads


def test_res_island_logged_without_index(logged):
    ow, loads = logged
    f = ow.output["res_island.f_hz"]
    assert list(f.columns) == [0]
    ok = [0, 1, 3]
    # each logged step on DG1's law f = 51 - 50 P (the CIGRE case's published gains)
    np.testing.assert_allclose(
        f[0].values[ok], 51.0 - 50.0 * ow.output["res_droop.p_mw"][0].values[ok], atol=1e-9
    )
    np.testing.assert_allclose(
        ow.output["res_island.p_load_mw"][0].values[ok], loads.sum() * PROFILE[ok], rtol=1e-12
    )


def test_a_failed_step_is_nan_not_zero(logged):
    ow, _ = logged
    assert np.isnan(ow.output["res_island.f_hz"][0].values[2])
    assert ow.output["res_droop.p_mw"].iloc[2].isna().all()
    assert np.isfinite(ow.output["res_island.f_hz"][0].values[[0, 1, 3]]).all()


def test_logged_without_index_before_any_solve(two_islands):
    """A net that was never solved: net.island comes from create_droop, so the
    OutputWriter finds both islands; each step equals a separate solve of that step."""
    net = two_islands
    assert list(net.island.index) == [0, 1]
    scale = np.array([1.0, 1.2])
    ow = _run(net, profile=scale)  # no solve before
    f = ow.output["res_island.f_hz"]
    assert list(f.columns) == [0, 1]
    for step, k in enumerate(scale):
        alone = two_island_net()
        alone.load["p_mw"] = alone.load.p_mw * k
        ppi.runpp_droop(alone)
        np.testing.assert_allclose(f.iloc[step].values, alone.res_island.f_hz.values, atol=1e-9)
