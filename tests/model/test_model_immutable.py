"""The island model cannot be changed once built, so one model serves any number of solves."""

import dataclasses

import numpy as np
import pytest
from scipy.sparse import spmatrix

import pp_islanded as ppi
from pp_islanded.newton import solve_newton
from pp_islanded.results.solved import write_results

PARTS = ("topology", "network", "loads", "units", "secondary")


def _arrays(obj, path):
    """Every numpy array (and sparse matrix) held by a frozen part, with its path."""
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        where = f"{path}.{f.name}"
        if isinstance(value, np.ndarray):
            yield where, value
        elif isinstance(value, spmatrix):
            yield where + ".data", value.data
        elif dataclasses.is_dataclass(value):
            yield from _arrays(value, where)


@pytest.fixture(scope="module")
def model():
    net = ppi.networks.cigre_lv_residential_island()
    net.droop.loc[0, "p_max_mw"] = 0.02  # limits: the active-set loop runs too
    return ppi.build_model(net, secondary="frequency")


def test_attribute_assignment_raises(model):
    with pytest.raises(dataclasses.FrozenInstanceError):
        model.units = None
    for name in PARTS:
        with pytest.raises(dataclasses.FrozenInstanceError):
            getattr(model, name).n_bus = 0
    with pytest.raises(dataclasses.FrozenInstanceError):
        model.units.limits.p_hi = None


def test_every_array_is_read_only(model):
    arrays = [a for name in PARTS for a in _arrays(getattr(model, name), name)]
    assert len(arrays) > 50
    for where, arr in arrays:
        assert not arr.flags.writeable, where
        with pytest.raises(ValueError, match="read-only"):
            arr[...] = 0


def test_two_solves_from_one_model_are_identical(model):
    ppci_bus = model.ppci["bus"].copy()
    first = solve_newton(model)
    second = solve_newton(model)
    assert first.converged and second.converged
    assert first.iterations == second.iterations
    np.testing.assert_array_equal(first.V, second.V)
    np.testing.assert_array_equal(first.f_island, second.f_island)
    assert first.history.equals(second.history)
    # writing results works on copies: the model's ppci stays as built
    write_results(model.net, model, first)
    np.testing.assert_array_equal(model.ppci["bus"], ppci_bus)
    assert model.net.converged


def test_shifted_model_shares_the_unchanged_parts(model):
    p_ref = np.array(model.units.p_ref) + 0.01
    shifted = model.with_set_points(p_ref=p_ref)
    assert shifted is not model
    assert shifted.network is model.network and shifted.loads is model.loads
    np.testing.assert_array_equal(shifted.units.p_ref, p_ref)
    np.testing.assert_array_equal(shifted.secondary.p_ref0, p_ref)
    assert not np.array_equal(model.units.p_ref, p_ref)  # the original is unchanged
    with pytest.raises(TypeError, match="unknown set-points"):
        model.with_set_points(p_max=p_ref)
