"""The per-call cost of ``runpp_droop`` on its recycle path (issue 13, item 1).

Side by side in one process, on MATPOWER's case33bw (islanded with four units, and
grid-connected) and the CIGRE LV island:

* single calls: ``runpp_droop`` cold (``recycle=False``) and recycled (load p, q changed
  between calls), ``pp.runpp`` cold and recycled (``recycle=dict(trafo=False, gen=False,
  bus_pq=True)``) on the grid-connected net;
* ``run_timeseries`` with ConstControl on load p and q and the same OutputWriter as
  ``bench_batch.bench_case33bw``: ``run=pp.runpp`` (grid-connected) against
  ``run=runpp_droop`` (island), and the loop with a no-op run function.

Each figure is the median of ``--repeat`` runs (the machine is shared: medians, not means).
Run: ``python benchmarks/bench_recycle.py [--steps 1000] [--calls 200] [--repeat 5]``.
"""

from __future__ import annotations

import argparse
import copy
import statistics
import tempfile
import time
import warnings

import numpy as np
import pandapower as pp
from bench_batch import case33bw, timeseries_net

import pp_islanded as ppi

warnings.simplefilter("ignore")


def _median_ms(func, calls: int, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        for i in range(calls):
            func(i)
        times.append((time.perf_counter() - t) / calls * 1e3)
    return statistics.median(times)


def single_calls(name: str, island, grid, calls: int, repeat: int) -> None:
    """Cold and recycled single-call times [ms] of runpp_droop and pp.runpp."""
    rng = np.random.default_rng(0)
    p0, q0 = island.load.p_mw.values.copy(), island.load.q_mvar.values.copy()
    scale = 0.9 + 0.2 * rng.random((calls, len(p0)))

    def vary(net, i):
        net.load.loc[:, "p_mw"] = p0 * scale[i]
        net.load.loc[:, "q_mvar"] = q0 * scale[i]

    ppi.runpp_droop(island)
    cold = _median_ms(
        lambda i: (vary(island, i), ppi.runpp_droop(island, recycle=False)), calls // 4, repeat
    )
    ppi.runpp_droop(island)
    warm = _median_ms(lambda i: (vary(island, i), ppi.runpp_droop(island)), calls, repeat)
    assert ppi.engine.Engine.of(island).last_fast_write, "the recycle path was not taken"
    rec = {"trafo": False, "gen": False, "bus_pq": True}
    pp.runpp(grid)
    pp_cold = _median_ms(lambda i: (vary(grid, i), pp.runpp(grid)), calls // 4, repeat)
    pp.runpp(grid, recycle=rec)
    pp_warm = _median_ms(lambda i: (vary(grid, i), pp.runpp(grid, recycle=rec)), calls, repeat)
    print(
        f"{name:10s} single call [ms]: runpp_droop cold {cold:6.2f}  recycled {warm:6.2f}   "
        f"pp.runpp cold {pp_cold:6.2f}  recycled {pp_warm:6.2f}"
    )


def timeseries(steps: int, repeat: int) -> None:
    """run_timeseries steps/s: pp.runpp (grid) vs runpp_droop (island), one process."""
    from pandapower.timeseries import run_timeseries

    def prepared(islanded: bool, tmp: str):
        return timeseries_net(islanded, steps, tmp)[0]

    def noop(net, **kwargs):
        pass

    rates: dict[str, list[float]] = {"loop (no-op run)": [], "pp.runpp": [], "runpp_droop": []}
    with tempfile.TemporaryDirectory() as tmp:
        nets = {
            "loop (no-op run)": (prepared(False, tmp), noop),
            "pp.runpp": (prepared(False, tmp), pp.runpp),
            "runpp_droop": (prepared(True, tmp), ppi.runpp_droop),
        }
        pp.runpp(nets["loop (no-op run)"][0])  # results for its OutputWriter to log
        for net, run in nets.values():
            run_timeseries(net, time_steps=range(3), run=run, verbose=False)
        for _ in range(repeat):  # interleaved: the machine's load hits all alike
            for name, (net, run) in nets.items():
                t = time.perf_counter()
                run_timeseries(net, time_steps=range(steps), run=run, verbose=False)
                rates[name].append(steps / (time.perf_counter() - t))
        ratios = [a / b for a, b in zip(rates["runpp_droop"], rates["pp.runpp"], strict=True)]
    for name, r in rates.items():
        med = statistics.median(r)
        print(
            f"case33bw run_timeseries {steps} steps  {name:18s} {med:8.1f} steps/s "
            f"({1e3 / med:5.2f} ms/step)"
        )
    print(
        f"case33bw run_timeseries ratio runpp_droop (island) / pp.runpp (grid): median "
        f"{statistics.median(ratios):.2f} (runs: {', '.join(f'{x:.2f}' for x in ratios)})"
    )


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--calls", type=int, default=200)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--cases", nargs="+", default=["single", "timeseries"])
    args = parser.parse_args()
    if "single" in args.cases:
        single_calls("case33bw", case33bw(True), case33bw(False), args.calls, args.repeat)
        island = ppi.networks.cigre_lv_residential_island()
        grid = copy.deepcopy(island)
        del grid["droop"]
        r1 = int(grid.bus.index[grid.bus.name == "Bus R1"][0])
        pp.create_ext_grid(grid, r1)
        single_calls("CIGRE", island, grid, args.calls, args.repeat)
    if "timeseries" in args.cases:
        timeseries(args.steps, args.repeat)


if __name__ == "__main__":
    main()
