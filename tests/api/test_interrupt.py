"""A call of ``runpp_droop`` — successful, failed or interrupted — leaves every input table
as it was, leaves no results of an earlier call behind, and a later call gives the same
result as one on a fresh net; repeated calls are bit-identical."""

from __future__ import annotations

import copy

import numpy as np
import pandapower as pp
import pandas as pd
import pytest
from conftest import input_tables_json, meshed_mv_lv_net, two_island_net

import pp_islanded as ppi
import pp_islanded.nested
import pp_islanded.newton.loop

NETS = {"meshed": meshed_mv_lv_net, "two_islands": two_island_net}
#: (net, algorithm) cases; nested on the meshed net takes ~8 s a call, so it runs only in
#: the interrupt test.
CASES = [("meshed", "newton"), ("two_islands", "newton"), ("two_islands", "nested")]


def result_tables(net) -> dict[str, pd.DataFrame]:
    return {k: net[k].copy() for k in ("res_bus", "res_droop", "res_island")}


def assert_results_equal(got: dict, want: dict) -> None:
    for key in want:
        pd.testing.assert_frame_equal(got[key], want[key], check_exact=True, obj=key)


def assert_no_stale_results(net) -> None:
    assert net.converged is False or net.converged == np.False_
    assert len(net.res_bus) == 0 or net.res_bus.vm_pu.isna().all()
    assert len(net.res_droop) == 0
    assert len(net.res_island) == 0


def fresh_result(make, algorithm: str) -> dict:
    net = make()
    ppi.runpp_droop(net, algorithm=algorithm)
    return result_tables(net)


def interrupt_on_call(n: int, func):
    """``func`` that raises KeyboardInterrupt on its n-th call; ``.calls`` counts calls."""

    def wrapper(*args, **kwargs):
        wrapper.calls += 1
        if wrapper.calls == n:
            raise KeyboardInterrupt
        return func(*args, **kwargs)

    wrapper.calls = 0
    return wrapper


def check_interrupted(net, make, algorithm, monkeypatch, target, name, n):
    """Solve, interrupt a second call at the n-th call of target.name, check the net."""
    ppi.runpp_droop(net, algorithm=algorithm)  # results of an earlier successful call
    assert net.converged
    before = input_tables_json(net)
    patched = interrupt_on_call(n, getattr(target, name))
    monkeypatch.setattr(target, name, patched)
    with pytest.raises(KeyboardInterrupt):
        ppi.runpp_droop(net, algorithm=algorithm)
    assert patched.calls == n  # the interrupt came from inside the solver
    monkeypatch.undo()
    assert input_tables_json(net) == before
    assert_no_stale_results(net)
    ppi.runpp_droop(net, algorithm=algorithm)  # a later call works, as on a fresh net
    assert net.converged
    assert_results_equal(result_tables(net), fresh_result(make, algorithm))
    assert input_tables_json(net) == before


@pytest.mark.parametrize(
    # meshed: three nested solves of ~3 s; two_islands takes the same path
    "name",
    [pytest.param("meshed", marks=pytest.mark.slow), "two_islands"],
)
def test_keyboard_interrupt_in_nested_inner_power_flow(name, monkeypatch):
    # the nested working copy calls pandapower.runpp as ``pp.runpp`` (``import pandapower
    # as pp`` in pp_islanded/nested/working.py)
    assert pp_islanded.nested.working.pp is pp
    make = NETS[name]
    check_interrupted(make(), make, "nested", monkeypatch, pp, "runpp", 3)


@pytest.mark.parametrize("name", list(NETS))
def test_keyboard_interrupt_in_newton_loop(name, monkeypatch):
    # the Newton loop's linear solve (dense or sparse; the DC start has its own, in
    # newton.start): call 1 is the first Newton step
    make = NETS[name]
    check_interrupted(make(), make, "newton", monkeypatch, pp_islanded.newton.loop, "_step", 1)


@pytest.mark.parametrize(("name", "algorithm"), CASES)
def test_failed_call_leaves_inputs_and_no_results(name, algorithm):
    make = NETS[name]
    net = make()
    ppi.runpp_droop(net, algorithm=algorithm)
    before = input_tables_json(net)
    with pytest.raises(ppi.IslandedNotConverged):
        ppi.runpp_droop(net, algorithm=algorithm, max_iteration=1, max_outer_iteration=1)
    assert input_tables_json(net) == before
    assert_no_stale_results(net)
    with pytest.raises(ppi.DroopInputError):
        ppi.runpp_droop(net, algorithm=algorithm, tolerance_mva=-1.0)
    assert input_tables_json(net) == before
    assert_no_stale_results(net)
    ppi.runpp_droop(net, algorithm=algorithm)
    assert_results_equal(result_tables(net), fresh_result(make, algorithm))


@pytest.mark.parametrize(("name", "algorithm"), CASES)
def test_successful_calls_leave_inputs_and_are_bit_identical(name, algorithm):
    make = NETS[name]
    net = make()
    before = input_tables_json(net)
    ppi.runpp_droop(net, algorithm=algorithm)
    first = result_tables(net)
    assert input_tables_json(net) == before
    for _ in range(2):
        ppi.runpp_droop(net, algorithm=algorithm)
        assert_results_equal(result_tables(net), first)
    other = copy.deepcopy(make())
    ppi.runpp_droop(other, algorithm=algorithm)
    assert_results_equal(result_tables(other), first)
    assert input_tables_json(net) == before
