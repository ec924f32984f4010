"""Cost of the study's nested loops in plain ``pandapower.runpp`` calls, side by side.

For each case: the median time of ``runpp_droop(algorithm="nested")`` for each k, its number
of inner pandapower flows (recycled ones and loop steps, ``res_droop_history`` rows, in
brackets) and the ratio
to one plain ``pandapower.runpp`` of the same net (its own ext_grid back in service, else a
temporary one at its first droop bus), measured in one process after a warm-up,
interleaved so that machine load affects them alike. Targets (issue 10): CIGRE k = 1 <= 40,
k = 10 <= 300. Run:
``python benchmarks/bench_nested.py [--repeat N] [--k 1 2 10 auto] [--cases cigre case33bw]
[--random N]`` (``--random N``: N seeded random islands of tests/solvers, totals only;
"bw38" is the 38-bus Baran-Wu microgrid with dependent loads).
"""

from __future__ import annotations

import argparse
import copy
import statistics
import sys
import time
import warnings
from pathlib import Path

import pandapower as pp

import pp_islanded as ppi
import pp_islanded.nested.working as working

sys.path.insert(0, str(Path(__file__).parents[1] / "tests" / "solvers"))
from nested_cases import baran_wu_38_microgrid, case33bw_island, random_island_net  # noqa: E402

CASES = {
    "cigre": ppi.networks.cigre_lv_residential_island,
    "case33bw": case33bw_island,
    "bw38": baran_wu_38_microgrid,
}


def _plain(net: pp.pandapowerNet) -> pp.pandapowerNet:
    slack = copy.deepcopy(net)
    if len(slack.ext_grid):  # a net cut from its grid: its own ext_grid back in service
        slack.ext_grid["in_service"] = False
        slack.ext_grid.loc[slack.ext_grid.index[0], "in_service"] = True
    else:
        pp.create_ext_grid(slack, int(net.droop.bus.iloc[0]))
    del slack["droop"]
    return slack


def _timed(func) -> float:
    t0 = time.perf_counter()
    func()
    return time.perf_counter() - t0


def _counting():
    """Count the inner pandapower flows of each solve (every ``WorkingNet`` built records
    its ``n_pf`` and ``n_recycled``; patched for the benchmark only)."""
    counts = {"flows": 0, "recycled": 0, "nets": []}
    orig = working.WorkingNet.__init__

    def init(self, *args, **kwargs):
        orig(self, *args, **kwargs)
        counts["nets"].append(self)

    working.WorkingNet.__init__ = init
    return counts


def _take(counts: dict) -> tuple[int, int]:
    """(inner flows, recycled) since the last call."""
    nets, counts["nets"] = counts["nets"], []
    return sum(w.n_pf for w in nets), sum(w.n_recycled for w in nets)


def bench_case(name: str, ks: list, repeat: int, counts: dict) -> None:
    make = CASES[name]
    plain = _plain(make())
    runs = {"plain runpp": lambda: pp.runpp(plain)}
    nets = {}
    for k in ks:
        nets[k] = make()
        runs[f"nested k={k}"] = lambda n=nets[k], k=k: ppi.runpp_droop(n, algorithm="nested", k=k)
    for func in runs.values():  # warm-up
        func()
    times: dict[str, list[float]] = {label: [] for label in runs}
    for _ in range(repeat):
        for label, func in runs.items():
            times[label].extend(_timed(func) for _ in range(5 if label == "plain runpp" else 1))
    med = {label: statistics.median(t) for label, t in times.items()}
    print(f"{name}: plain pandapower.runpp {med['plain runpp'] * 1e3:.1f} ms")
    for k in ks:
        label = f"nested k={k}"
        _take(counts)
        ppi.runpp_droop(nets[k], algorithm="nested", k=k)
        flows, recycled = _take(counts)
        rows = len(nets[k].res_droop_history)
        print(
            f"  {label:<16} {med[label] * 1e3:9.1f} ms  {flows:5d} inner flows "
            f"({recycled} recycled, {rows} loop steps)  "
            f"ratio {med[label] / med['plain runpp']:7.1f}"
        )


def bench_random(n: int, k, counts: dict) -> None:
    total = {"cases": 0, "newton_fail": 0, "nested_fail": 0, "rows": 0, "t": 0.0, "plain": 0.0}
    paired = 0.0  # nested time [s] of the cases whose plain runpp converged (the ratio's)
    for seed in range(n):
        net = random_island_net(seed)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                ppi.runpp_droop(copy.deepcopy(net))
            except ppi.IslandedNotConverged:
                total["newton_fail"] += 1
                continue
            total["cases"] += 1
            nested = copy.deepcopy(net)
            _take(counts)
            try:
                t_nested = _timed(lambda n=nested: ppi.runpp_droop(n, algorithm="nested", k=k))
                total["t"] += t_nested
            except ppi.IslandedNotConverged:
                total["nested_fail"] += 1
                continue
        total["rows"] += _take(counts)[0]
        plain = _plain(net)
        try:
            total["plain"] += statistics.median(
                _timed(lambda n=plain: pp.runpp(n)) for _ in range(3)
            )
            paired += t_nested
        except pp.LoadflowNotConverged:
            pass  # (a temporary slack at the first unit's bus may not converge alone)
    print(
        f"random islands (seeds 0..{n - 1}), k={k}: {total['cases']} solved by newton "
        f"({total['newton_fail']} not), nested failed on {total['nested_fail']}; "
        f"{total['rows']} inner flows, {total['t']:.1f} s, "
        f"ratio to plain runpp {paired / total['plain']:.1f} (where that converged)"
    )


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeat", type=int, default=3, help="timed runs per variant")
    parser.add_argument("--k", nargs="+", default=["1", "2", "10", "auto"])
    parser.add_argument("--cases", nargs="+", default=["cigre", "case33bw", "bw38"])
    parser.add_argument("--random", type=int, default=0)
    args = parser.parse_args()
    ks = [k if k == "auto" else float(k) for k in args.k]
    counts = _counting()
    for name in args.cases:
        try:
            bench_case(name, ks if name == "cigre" else ["auto"], args.repeat, counts)
        except ppi.IslandedNotConverged as err:
            print(f"{name}: {str(err)[:200]}")
    if args.random:
        bench_random(args.random, "auto", counts)


if __name__ == "__main__":
    main()
