"""The topology fingerprint changes with every model parameter and not with injections."""

from __future__ import annotations

import copy

import pytest

import pp_islanded as ppi
from pp_islanded.batch import fingerprint, only_injections_changed


@pytest.fixture(scope="module")
def base():
    net = ppi.networks.cigre_lv_residential_grid_connected()
    ppi.create_load_dependency(net, int(net.load.index[0]), kpf=1.5)
    return net


TOPOLOGY_CHANGES = {
    "line length": lambda n: n.line.__setitem__("length_km", n.line.length_km * 1.01),
    "switch": lambda n: n.switch.__setitem__("closed", ~n.switch.closed),
    "droop gain": lambda n: n.droop.loc.__setitem__((2, "mp_hz_per_mw"), 30.0),
    "droop q gain": lambda n: n.droop.loc.__setitem__((2, "nq_pu_per_mvar"), 0.3),
    "droop limit": lambda n: n.droop.loc.__setitem__((0, "p_max_mw"), 0.04),
    "virtual impedance": lambda n: n.droop.__setitem__("x_virtual_ohm", 0.01),
    "load in service": lambda n: n.load.loc.__setitem__((n.load.index[0], "in_service"), False),
    "droop in service": lambda n: n.droop.loc.__setitem__((1, "in_service"), False),
    "load ZIP": lambda n: n.load.__setitem__("const_z_p_percent", 30.0),
    "load dependency": lambda n: n.load_dependency.__setitem__("kpf", 2.0),
    "bus": lambda n: n.bus.loc.__setitem__((n.bus.index[2], "vn_kv"), 0.41),
    "net.f_hz": lambda n: setattr(n, "f_hz", 60.0),
    "sn_mva": lambda n: setattr(n, "sn_mva", 10.0),
    "ext_grid in service": lambda n: n.ext_grid.__setitem__("in_service", False),
    "new shunt": lambda n: __import__("pandapower").create_shunt(n, 3, q_mvar=0.01),
}

INJECTION_CHANGES = {
    "load p": lambda n: n.load.__setitem__("p_mw", n.load.p_mw * 1.1),
    "load q": lambda n: n.load.__setitem__("q_mvar", n.load.q_mvar * 0.9),
    "load scaling": lambda n: n.load.__setitem__("scaling", 0.5),
    "droop p_ref": lambda n: n.droop.loc.__setitem__((3, "p_ref_mw"), 0.01),
    "droop q_ref": lambda n: n.droop.loc.__setitem__((3, "q_ref_mvar"), 0.002),
    "droop f_ref": lambda n: n.droop.__setitem__("f_ref_hz", 50.5),
    "droop vm_ref": lambda n: n.droop.loc.__setitem__((0, "vm_ref_pu"), 1.02),
    "ext_grid vm": lambda n: n.ext_grid.__setitem__("vm_pu", 1.01),
}


def test_fingerprint_is_stable(base):
    assert fingerprint(base) == fingerprint(copy.deepcopy(base))
    net = copy.deepcopy(base)
    ppi.runpp_droop(net)  # results and private keys do not count
    assert fingerprint(net) == fingerprint(base)
    net.bus["name"] = "renamed"
    assert fingerprint(net) == fingerprint(base)
    # a column written anew with the same values (pandas moves it to a block of its own)
    net.line["length_km"] = net.line.length_km.to_numpy().copy()
    net.load["p_mw"] = net.load.p_mw.to_numpy().copy()
    assert fingerprint(net) == fingerprint(base)


@pytest.mark.parametrize("change", TOPOLOGY_CHANGES.values(), ids=TOPOLOGY_CHANGES.keys())
def test_topology_changes_change_the_topology_fingerprint(base, change):
    net = copy.deepcopy(base)
    change(net)
    assert fingerprint(net).topology != fingerprint(base).topology
    assert not only_injections_changed(fingerprint(base), fingerprint(net))


@pytest.mark.parametrize("change", INJECTION_CHANGES.values(), ids=INJECTION_CHANGES.keys())
def test_injection_changes_keep_the_topology_fingerprint(base, change):
    net = copy.deepcopy(base)
    change(net)
    old, new = fingerprint(base), fingerprint(net)
    assert new.topology == old.topology and only_injections_changed(old, new)
    assert new.injections != old.injections
