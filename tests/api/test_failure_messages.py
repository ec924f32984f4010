"""Failure messages that say what failed: the voltage collapse at the loadability limit
and a load spike whose lossless frequency is <= 0 (neither blamed on mp_hz_per_mw)."""

import copy

import pytest

import pp_islanded as ppi
from pp_islanded.exceptions import not_converged, not_converged_hint
from pp_islanded.newton import solve_newton
from pp_islanded.run import build_model


def failed_solve(net, **kwargs):
    model = build_model(net)
    sol = solve_newton(model, **kwargs)
    assert not sol.converged
    return model, sol


@pytest.mark.parametrize(
    ("column", "factor"), [("scaling", 10.0), ("nq", 30.0)], ids=["load_spike", "nq_x30"]
)
def test_voltage_collapse_named(cigre, column, factor):
    if column == "scaling":
        cigre.load["scaling"] = factor  # ten times the load: past the nose
    else:
        cigre.droop["nq_pu_per_mvar"] *= factor
    model, sol = failed_solve(copy.deepcopy(cigre))
    with pytest.raises(ppi.IslandedNotConverged) as info:
        ppi.runpp_droop(cigre)  # what the user sees is the model's message
    err = info.value
    assert str(err) == str(not_converged(model, sol, "newton"))
    text = str(err)
    assert "probably past its loadability limit (voltage collapse" in text
    assert "mp_hz_per_mw" not in text  # the frequency side did not fail
    assert "load spike" in err.hint and "nq_pu_per_mvar" in err.hint


def test_ordinary_non_convergence_unchanged(cigre):
    # one Newton step at the normal load: stops short, voltages near 1 pu
    with pytest.raises(ppi.IslandedNotConverged) as info:
        ppi.runpp_droop(cigre, max_iteration=1)
    model, sol = failed_solve(cigre, max_iteration=1)
    err = not_converged(model, sol, "newton")
    assert str(err) == str(info.value)  # the message run.py builds today
    assert "loadability" not in str(err)
    assert err.hint == not_converged_hint("newton") and "max_iteration" in err.hint


def test_load_spike_lossless_frequency_not_blamed_on_gains(cigre):
    cigre.load["scaling"] = 40.0  # no frequency > 0 supplies it
    with pytest.raises(ppi.DroopInputError) as info:
        ppi.runpp_droop(cigre)
    text = str(info.value)
    assert text.startswith("net.droop row 0, column 'mp_hz_per_mw': island 0's load is more")
    assert "load spike" in text and "if the load is right" in text
    assert "load spike" in info.value.hint
