"""A net belongs to one thread at a time: a second thread's solve of a net being solved is
refused before it touches the net; other nets solve in parallel undisturbed."""

from __future__ import annotations

import copy
import threading

import numpy as np
import pytest

import pp_islanded as ppi
import pp_islanded.engine.engine as run_mod
from pp_islanded.exceptions import NetInUseError


@pytest.fixture
def held(monkeypatch, cigre):
    """Make the model build of ``cigre`` (inside runpp_droop, by its engine) wait until released."""
    inside, go = threading.Event(), threading.Event()
    build = run_mod.build_model

    def waiting_build(net, **options):
        if net is cigre:
            inside.set()
            assert go.wait(20)
        return build(net, **options)

    monkeypatch.setattr(run_mod, "build_model", waiting_build)
    return inside, go


def _solve_in_thread(net, errors: list) -> threading.Thread:
    def target():
        try:
            ppi.runpp_droop(net)
        except BaseException as err:  # noqa: BLE001 - handed to the test
            errors.append(err)

    thread = threading.Thread(target=target)
    thread.start()
    return thread


def test_a_second_thread_solving_the_same_net_is_refused(cigre, held):
    inside, go = held
    reference = copy.deepcopy(cigre)
    errors: list = []
    first = _solve_in_thread(cigre, errors)
    assert inside.wait(60)
    before = cigre.res_bus.copy()
    with pytest.raises(NetInUseError, match="being solved by another thread"):
        ppi.runpp_droop(cigre)
    untouched = before.equals(cigre.res_bus)  # the refused call touched nothing
    go.set()
    first.join(60)
    assert not errors and untouched
    assert cigre.converged
    cigre.load.copy()  # the tables are intact
    ppi.runpp_droop(reference)
    np.testing.assert_allclose(cigre.res_bus.vm_pu, reference.res_bus.vm_pu, atol=1e-10)
    ppi.runpp_droop(cigre)  # and the net is free again
    assert cigre.converged


def test_other_nets_solve_while_one_is_held(cigre, held):
    inside, go = held
    other = copy.deepcopy(cigre)
    errors: list = []
    first = _solve_in_thread(cigre, errors)
    assert inside.wait(60)
    ppi.runpp_droop(other)  # while the first thread holds its net
    assert not cigre.converged and other.converged
    go.set()
    first.join(60)
    assert not errors and cigre.converged and other.converged


def test_two_threads_changing_and_solving_one_net_leave_it_intact(cigre):
    """The reported race: each thread scales the loads and solves the shared net. Every
    call either solves or is refused with NetInUseError; the net's tables stay usable."""
    base = cigre.load.p_mw.to_numpy().copy()
    errors: list = []

    def worker(factor: float) -> None:
        for _ in range(15):
            cigre.load["p_mw"] = base * factor
            try:
                ppi.runpp_droop(cigre)
            except NetInUseError:
                pass
            except BaseException as err:  # noqa: BLE001 - handed to the test
                errors.append(err)

    threads = [threading.Thread(target=worker, args=(f,)) for f in (0.9, 1.1)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert not errors
    cigre.load.copy()
    cigre.load["p_mw"] = base
    ppi.runpp_droop(cigre)
    fresh = copy.deepcopy(cigre)
    ppi.runpp_droop(fresh, recycle=False)
    np.testing.assert_allclose(cigre.res_bus.vm_pu, fresh.res_bus.vm_pu, atol=1e-9)


def test_a_write_from_another_thread_during_a_solve_leaves_no_stale_model(cigre, monkeypatch):
    """Another thread scales the loads while a solve is between its model build and the
    cache's store (the model holds the old loads, the cached injections the new ones):
    the solve drops its cached model, so the next call solves the loads the net holds."""
    import pp_islanded.engine.cache as recycle_mod

    at_store, go = threading.Event(), threading.Event()
    store = recycle_mod.store

    def waiting_store(*args, **kwargs):
        at_store.set()
        assert go.wait(20)
        return store(*args, **kwargs)

    monkeypatch.setattr(recycle_mod, "store", waiting_store)
    errors: list = []
    first = _solve_in_thread(cigre, errors)
    assert at_store.wait(20)
    cigre.load["p_mw"] = cigre.load.p_mw * 1.2  # a write the guard cannot see
    go.set()
    first.join(60)
    monkeypatch.undo()
    assert not errors
    ppi.runpp_droop(cigre)
    fresh = copy.deepcopy(cigre)
    ppi.runpp_droop(fresh, recycle=False)
    np.testing.assert_allclose(cigre.res_bus.vm_pu, fresh.res_bus.vm_pu, atol=1e-10)
    np.testing.assert_allclose(cigre.res_island.f_hz, fresh.res_island.f_hz, atol=1e-10)
