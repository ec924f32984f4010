"""Scaling: runpp_droop against pandapower.runpp on larger networks, side by side.

Each pandapower case is turned into an island: its ext_grids and gens are taken out of
service and replaced by droop units at the same buses (mp = 0.5 Hz and nq = 0.05 pu per
rating, rating = max(|dispatch|, 5 % of the largest + 1 MW); f_ref = net.f_hz at p_ref = the
unit's dispatch, vm_ref = its voltage set-point). The ordinary power flow runs on the
original case (ext_grid and gens), so the ratio compares an islanded solve with one
conventional power flow of the same network size.
Run: ``python benchmarks/bench_large.py [--repeat N] [--case case1354pegase ...]``.
"""

from __future__ import annotations

import argparse
import copy

import numpy as np
import pandapower as pp
import pandapower.networks as pn
from bench_runpp import median_time  # same folder: run as a script

import pp_islanded as ppi


def islanded(case) -> pp.pandapowerNet:
    """The case with its slack and generators replaced by droop units."""
    net = copy.deepcopy(case)
    gens = net.gen[net.gen.in_service]
    ext = net.ext_grid[net.ext_grid.in_service]
    buses = np.concatenate([ext.bus.values, gens.bus.values])
    p0 = np.concatenate([case.res_ext_grid.p_mw.values, gens.p_mw.values])
    rating = np.maximum(np.abs(p0), 0.05 * np.abs(p0).max() + 1.0)
    net.gen["in_service"] = False
    net.ext_grid["in_service"] = False
    ppi.create_droops(
        net,
        buses,
        mp_hz_per_mw=0.5 / rating,
        nq_pu_per_mvar=0.05 / rating,
        p_ref_mw=p0,
        f_ref_hz=net.f_hz,
        vm_ref_pu=np.concatenate([ext.vm_pu.values, gens.vm_pu.values]),
    )
    return net


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument(
        "--case", nargs="+", default=["case118", "case1354pegase", "case2869pegase"]
    )
    args = parser.parse_args()
    print(
        f"{'case':<16}{'buses':>7}{'units':>7}{'droop ms':>10}{'iter':>6}{'runpp ms':>10}"
        f"{'ratio':>7}{'f Hz':>10}"
    )
    for name in args.case:
        case = getattr(pn, name)()
        pp.runpp(case)
        net = islanded(case)
        ppi.runpp_droop(net)
        pp.runpp(case)
        t_d = median_time(lambda n=net: ppi.runpp_droop(n), args.repeat)
        t_p = median_time(lambda c=case: pp.runpp(c), args.repeat)
        print(
            f"{name:<16}{len(net.bus):7d}{int(net.droop.in_service.sum()):7d}"
            f"{t_d * 1e3:10.1f}{len(net.res_droop_history) - 1:6d}{t_p * 1e3:10.1f}"
            f"{t_d / t_p:7.2f}{net.res_island.f_hz.iloc[0]:10.4f}"
        )


if __name__ == "__main__":
    main()
