"""The one island finder on a net's tables (pp_islanded.ppc.islands) against pandapower's own
topology graph, and net.island before a solve against the solve's partition."""

from __future__ import annotations

import copy
import functools

import pandapower as pp
import pandapower.networks as pn
import pandapower.topology as top
import pytest
from helpers import empty_network, fresh

import pp_islanded as ppi
from pp_islanded.ppc.islands import bus_islands, bus_sets


def pandapower_sets(net) -> list[set]:
    """pandapower's connected components (switches respected, out-of-service elements
    left out), restricted to in-service buses."""
    graph = top.create_nxgraph(net, respect_switches=True, include_out_of_service=False)
    live = set(net.bus.index[net.bus.in_service.values.astype(bool)])
    return sorted(
        (c & live for c in map(set, top.connected_components(graph)) if c & live), key=min
    )


def trafo3w_net():
    """An MV ring, a 3-winding transformer to two LV feeders, a trafo with an open switch
    on its LV side, an out-of-service bus, an open line switch and a closed bus-bus switch."""
    net = empty_network()
    hv, mv, lv = pp.create_bus(net, 110.0), pp.create_bus(net, 20.0), pp.create_bus(net, 0.4)
    pp.create_transformer3w(net, hv, mv, lv, "63/25/38 MVA 110/20/10 kV")
    a, b, c = (pp.create_bus(net, 20.0) for _ in range(3))
    for f, t in ((mv, a), (a, b), (b, c)):
        pp.create_line(net, f, t, 1.0, "NA2XS2Y 1x95 RM/25 12/20 kV")
    line = pp.create_line(net, c, mv, 1.0, "NA2XS2Y 1x95 RM/25 12/20 kV")
    pp.create_switch(net, c, line, et="l", closed=False)
    d = pp.create_bus(net, 0.4)
    trafo = pp.create_transformer(net, b, d, "0.25 MVA 20/0.4 kV")
    pp.create_switch(net, d, trafo, et="t", closed=False)
    e = pp.create_bus(net, 0.4, in_service=False)
    pp.create_line(net, d, e, 0.1, "NAYY 4x50 SE")
    f = pp.create_bus(net, 0.4)
    pp.create_switch(net, lv, f, et="b", closed=True)
    return net


@pytest.mark.parametrize(
    "make",
    [trafo3w_net, functools.partial(fresh, pn.mv_oberrhein), functools.partial(fresh, pn.case33bw)],
    ids=["trafo3w_net", "mv_oberrhein", "case33bw"],
)
def test_the_islands_are_pandapowers_connected_components(make):
    net = make()
    assert bus_sets(net) == pandapower_sets(net)


def test_an_open_trafo3w_switch_cuts_its_side_off():
    net = trafo3w_net()
    pp.create_switch(net, 2, 0, et="t3", closed=False)  # the LV side of the trafo3w
    sets = bus_sets(net)
    assert sets == pandapower_sets(net)
    assert any(s == {2, 8} for s in sets)  # the LV bus and the bus switched to it
    labels = bus_islands(net)
    assert labels.at[7] == -1 and (labels.drop(7) >= 0).all()  # the out-of-service bus


def test_net_island_before_a_solve_is_the_solves_partition():
    """Two halves of the CIGRE feeder joined only through an open trafo switch: before the
    solve net.island already has the two islands the solve finds, same reference buses."""
    net = ppi.networks.cigre_lv_residential_island()
    trafo = pp.create_transformer(net, net.droop.bus.iloc[0], pp.create_bus(net, 0.4),
                                  "0.25 MVA 20/0.4 kV")  # fmt: skip
    pp.create_switch(net, net.trafo.lv_bus.at[trafo], trafo, et="t", closed=False)
    ppi.create_droop(net, bus=net.trafo.lv_bus.at[trafo], mp_hz_per_mw=50.0,
                     nq_pu_per_mvar=4.0, f_ref_hz=50.5)  # fmt: skip
    before = copy.deepcopy(net.island)
    assert len(before) == 2
    ppi.runpp_droop(net)
    assert before.ref_bus.tolist() == net.res_island.ref_bus.tolist()
