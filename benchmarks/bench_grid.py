"""Grid-connected nets: ``runpp_droop`` against ``pandapower.runpp``, side by side.

Plain pandapower nets (no droop unit: the ext_grid island is solved like ``pp.runpp``)
and the CIGRE feeder behind its PCC (droop units + ext_grid) against ``pp.runpp`` of the
same feeder with the units frozen as sgens. Run: ``python benchmarks/bench_grid.py
[--repeat N]``.
"""

from __future__ import annotations

import argparse
import copy
import statistics

import pandapower as pp
import pandapower.networks as pn
from bench_runpp import median_time  # same folder: run as a script

import pp_islanded as ppi


def compare(name: str, net, ref, repeat: int) -> None:
    def ours():
        ppi.runpp_droop(net)

    def theirs():
        pp.runpp(ref)

    for func in (ours, theirs, ours, theirs):  # warm up
        func()
    t_ours, t_pp = [], []
    for _ in range(3):  # interleaved, so that machine load affects both alike
        t_ours.append(median_time(ours, repeat))
        t_pp.append(median_time(theirs, repeat))
    t_ours, t_pp = statistics.median(t_ours), statistics.median(t_pp)
    print(
        f"{name:28s} runpp_droop {t_ours * 1e3:7.2f} ms ({len(net.res_droop_history) - 1} "
        f"it)  pp.runpp {t_pp * 1e3:7.2f} ms ({ref._ppc['iterations']} it)  "
        f"ratio {t_ours / t_pp:.2f}"
    )


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeat", type=int, default=20)
    args = parser.parse_args()
    for name in ("case14", "case118", "mv_oberrhein"):
        net = getattr(pn, name)()
        compare(name, net, copy.deepcopy(net), args.repeat)
    net = ppi.networks.cigre_lv_residential_grid_connected()
    ppi.runpp_droop(net)
    frozen = copy.deepcopy(net)
    pp.create_sgens(
        frozen,
        net.droop.bus.values,
        p_mw=net.res_droop.p_mw.values,
        q_mvar=net.res_droop.q_mvar.values,
    )
    del frozen["droop"]
    compare("CIGRE behind PCC (droop)", net, frozen, args.repeat)


if __name__ == "__main__":
    main()
