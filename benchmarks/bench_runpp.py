"""Cost of an islanded solve against one ordinary power flow, side by side in one process.

On the CIGRE island: the median time of ``runpp_droop`` (Newton) against the median time of
one plain ``pandapower.runpp`` of the same network with a temporary ext_grid at a droop bus.
Target: ratio <= 1.5. Run: ``python benchmarks/bench_runpp.py [--repeat N]``.
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time

import pandapower as pp

import pp_islanded as ppi


def median_time(func, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        func()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeat", type=int, default=50)
    args = parser.parse_args()

    net = ppi.networks.cigre_lv_residential_island()
    slack_net = copy.deepcopy(net)
    pp.create_ext_grid(slack_net, int(net.droop.bus.iloc[0]))
    del slack_net["droop"]

    def islanded():
        ppi.runpp_droop(net)

    def ordinary():
        pp.runpp(slack_net)

    for func in (islanded, ordinary):  # warm up (numba compilation, caches)
        func()
        func()
    # interleave the two so that machine load affects both alike
    t_island, t_pp = [], []
    for _ in range(3):
        t_island.append(median_time(islanded, args.repeat))
        t_pp.append(median_time(ordinary, args.repeat))
    t_island, t_pp = statistics.median(t_island), statistics.median(t_pp)
    newton_iterations = len(net.res_droop_history) - 1
    print(f"CIGRE LV residential island ({len(net.bus)} buses, {len(net.droop)} droop units)")
    print(f"runpp_droop (newton): {t_island * 1e3:8.2f} ms  ({newton_iterations} iterations)")
    print(
        f"pandapower.runpp:     {t_pp * 1e3:8.2f} ms  ({slack_net._ppc['iterations']} "
        f"iterations, temporary ext_grid)"
    )
    print(f"ratio runpp_droop / runpp = {t_island / t_pp:.2f}  (target <= 1.5)")


if __name__ == "__main__":
    main()
