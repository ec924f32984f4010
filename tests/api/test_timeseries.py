"""pandapower time series with run=pp_islanded.runpp_droop."""

import numpy as np
from helpers import control_load_p
from pandapower.timeseries import OutputWriter, run_timeseries

import pp_islanded as ppi


def test_run_timeseries_with_const_control_and_output_writer(cigre, tmp_path):
    steps = 24
    hours = np.arange(steps)
    profile = 0.6 + 0.4 * np.sin(np.pi * hours / (steps - 1))  # a daily load shape
    p = control_load_p(cigre, profile)
    ow = OutputWriter(
        cigre,
        time_steps=range(steps),
        output_path=str(tmp_path),
        output_file_type=".json",
        log_variables=[],
    )
    ow.log_variable("res_island", "f_hz", index=[0])  # islands have no input table
    ow.log_variable("res_droop", "p_mw")
    run_timeseries(cigre, time_steps=range(steps), run=ppi.runpp_droop, verbose=False)

    f = ow.output["res_island.f_hz"][0].values
    p_units = ow.output["res_droop.p_mw"]
    assert len(f) == steps and np.isfinite(f).all()
    # more load, lower frequency: f follows the profile in reverse
    assert np.all(np.diff(f[: steps // 2]) < 0) and np.all(np.diff(f[steps // 2 + 1 :]) > 0)
    # every step obeys the P-f law of DG1: f = 51 - 50 * P
    np.testing.assert_allclose(f, 51.0 - 50.0 * p_units[0].values, atol=1e-9)
    # the units deliver the load plus losses at every step
    total_load = p.sum(axis=1).values
    assert np.all(p_units.sum(axis=1).values > total_load)
    assert np.all(p_units.sum(axis=1).values < total_load * 1.02)
