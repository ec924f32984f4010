"""Repeated solves: ``run_batch`` and pandapower's time series against power-grid-model.

Side by side in one process, one thread (issue 13, item 3):

* ``cigre``: the CIGRE island, hourly load and droop set-point profiles (8,760 steps),
  ``run_batch`` vs power-grid-model's batch power flow (Newton-Raphson, a source as slack)
  on the grid-connected version of the same feeder (target >= 0.25x PGM's steps/s);
* ``radial``: a 1,001-node radial feeder (100 feeders x 10 nodes), islanded with six
  droop units, 1,000 steps, vs PGM on the grid-connected feeder (target >= 0.2x);
* ``case33bw``: ``run_timeseries(run=runpp_droop)`` vs ``run_timeseries(run=pp.runpp)``
  on MATPOWER's case33bw (ConstControl on load p and q, the same OutputWriter), with
  runpp_droop on the grid-connected net and on an island with four units (target >= 1.5x);
* ``dask`` (not run by default): the 1,001-node island, 1,500 steps, serial vs a 2-worker
  LocalCluster (target speed-up >= 1.4x), workers with the net's model from the batch before
  and without it (a first batch of a net);
* ``memory``: peak memory of a real ``run_batch`` of 8,760 steps x 1,001 buses (the block
  path's chunks and the result arrays).

Equality checks: run_batch against separate runpp_droop solves, PGM against pp.runpp.
Run: ``python benchmarks/bench_batch.py [--steps N] [--repeat R] [--cases cigre radial]``
(``--steps`` caps every case's step count: keep runs short on a shared machine).
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time
import tracemalloc
import warnings

import numpy as np
import pandapower as pp
import pandapower.networks as pn
import pandas as pd

import pp_islanded as ppi
from pp_islanded.batch import DEFAULT_OUTPUT

warnings.simplefilter("ignore", FutureWarning)


def daily_profiles(net, steps: int, seed: int = 0, units=()) -> dict[str, pd.DataFrame]:
    """Hourly load p/q (daily shape x noise) and droop p_ref of ``units`` [MW]."""
    rng = np.random.default_rng(seed)
    hours = np.arange(steps)
    shape = (
        0.65
        + 0.35 * np.sin(np.pi * ((hours % 24) - 6) / 12).clip(0)
        + 0.05 * np.cos(2 * np.pi * hours / 8760)
    )
    scale = shape[:, None] * (0.9 + 0.2 * rng.random((steps, len(net.load))))
    out = {
        "load.p_mw": pd.DataFrame(scale * net.load.p_mw.values, columns=net.load.index),
        "load.q_mvar": pd.DataFrame(scale * net.load.q_mvar.values, columns=net.load.index),
    }
    if len(units):
        rating = net.droop.loc[list(units), "sn_mva"].values
        p_ref = 0.1 * rating * (1 + np.sin(2 * np.pi * hours / 24))[:, None]
        out["droop.p_ref_mw"] = pd.DataFrame(p_ref, columns=list(units))
    return out


def case33bw(islanded: bool):
    net = pn.case33bw()
    if islanded:
        net.ext_grid["in_service"] = False
        rating = np.array([2.0, 1.0, 1.0, 1.0])
        ppi.create_droops(
            net,
            [0, 17, 21, 32],
            mp_hz_per_mw=0.5 / rating,
            nq_pu_per_mvar=0.05 / rating,
            sn_mva=rating,
        )
    return net


def pgm_model(net, source_bus: int):
    """power-grid-model input of a net with lines and constant-power loads only."""
    from power_grid_model import LoadGenType, PowerGridModel, initialize_array

    node = initialize_array("input", "node", len(net.bus))
    node["id"] = net.bus.index.values
    node["u_rated"] = net.bus.vn_kv.values * 1e3
    off = int(net.bus.index.max()) + 1
    line = initialize_array("input", "line", len(net.line))
    ln = net.line
    line["id"] = off + ln.index.values
    line["from_node"], line["to_node"] = ln.from_bus.values, ln.to_bus.values
    line["from_status"] = line["to_status"] = ln.in_service.values.astype(np.int8)
    line["r1"] = ln.r_ohm_per_km.values * ln.length_km.values / ln.parallel.values
    line["x1"] = ln.x_ohm_per_km.values * ln.length_km.values / ln.parallel.values
    line["c1"] = ln.c_nf_per_km.values * 1e-9 * ln.length_km.values * ln.parallel.values
    line["tan1"] = 0.0
    line["i_n"] = ln.max_i_ka.values * 1e3
    off += int(ln.index.max()) + 1
    load = initialize_array("input", "sym_load", len(net.load))
    load["id"] = off + net.load.index.values
    load["node"] = net.load.bus.values
    load["status"] = 1
    load["type"] = LoadGenType.const_power
    load["p_specified"] = net.load.p_mw.values * 1e6
    load["q_specified"] = net.load.q_mvar.values * 1e6
    source = initialize_array("input", "source", 1)
    source["id"], source["node"], source["status"], source["u_ref"] = off + 10**6, source_bus, 1, 1
    source["sk"] = 1e15  # a stiff slack, as pandapower's ext_grid in a power flow
    data = {"node": node, "line": line, "sym_load": load, "source": source}
    return PowerGridModel(data, system_frequency=net.f_hz), load["id"]


def pgm_batch(model, load_ids, profiles):
    from power_grid_model import initialize_array

    p, q = profiles["load.p_mw"].values, profiles["load.q_mvar"].values
    upd = initialize_array("update", "sym_load", p.shape)
    upd["id"] = load_ids[None, :]
    upd["status"] = 1
    upd["p_specified"], upd["q_specified"] = p * 1e6, q * 1e6
    return model.calculate_power_flow(
        update_data={"sym_load": upd}, threading=-1, output_component_types=["node", "line"]
    )


def timed(func, repeat: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = func()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def median_interval(values, level: float = 0.95) -> tuple[float, float]:
    """A distribution-free interval for the median: the order statistics k and n + 1 - k,
    k the largest with P(Binomial(n, 1/2) < k) <= (1 - level) / 2 (the first and the
    last value where n is too small for ``level``)."""
    from scipy.stats import binom

    ordered, n = sorted(values), len(values)
    k = max(1, int(binom.ppf((1 - level) / 2, n, 0.5)))
    while k > 1 and binom.cdf(k - 1, n, 0.5) > (1 - level) / 2:
        k -= 1
    return ordered[k - 1], ordered[n - k]


def check_batch(net, profiles, res, steps, keys=None, **options) -> float:
    """Largest difference of run_batch to separate runpp_droop solves (pu, deg, Hz, MW;
    loading as a fraction) of ``keys`` (default: the default columns but the loading);
    ``options``: the runpp_droop keywords of the batch."""
    keys = DEFAULT_OUTPUT[:-1] if keys is None else keys
    worst = 0.0
    for step in steps:
        one = copy.deepcopy(net)
        for key, df in profiles.items():
            table, column = key.split(".")
            one[table].loc[df.columns, column] = df.loc[step].values
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ppi.runpp_droop(one, **options)
        for key in keys:
            table, column = key.split(".")
            got = res[key].loc[step, one[table].index].to_numpy(float)
            scale = 1e-2 if column == "loading_percent" else 1.0
            diff = np.abs(got - one[table][column].to_numpy(float))
            if diff.size:  # an empty table (e.g. res_trafo of a net without trafos)
                worst = max(worst, float(np.nanmax(diff)) * scale)
    return worst


def check_pgm(net_grid, profiles, out, source_bus) -> float:
    """Largest |vm| difference [pu] of PGM to pp.runpp at the first step."""
    ref = copy.deepcopy(net_grid)
    ref.load["p_mw"] = profiles["load.p_mw"].iloc[0].values
    ref.load["q_mvar"] = profiles["load.q_mvar"].iloc[0].values
    pp.runpp(ref)
    u = out["node"]["u_pu"][0]
    return float(np.abs(u - ref.res_bus.vm_pu.values).max())


def vs_pgm(name, island, grid, source_bus, steps, repeat, units, pgm_steps) -> None:
    """run_batch on ``steps`` steps vs PGM on all ``pgm_steps`` (PGM is cheap; its
    steps/s grow with the batch size, so it always runs the full batch)."""
    profiles = daily_profiles(island, pgm_steps, units=units)
    ours = {k: v.iloc[:steps] for k, v in profiles.items()}
    model, ids = pgm_model(grid, source_bus)
    pgm_batch(model, ids, profiles)  # warm-up
    ppi.run_batch(island, {k: v.iloc[:3] for k, v in profiles.items()}, progress=False)
    t_pgm, out = timed(lambda: pgm_batch(model, ids, profiles), repeat)
    t_ours, res = timed(lambda: ppi.run_batch(island, ours, progress=False), repeat)
    ok = bool(res["converged"].all())
    err = check_batch(island, ours, res, ours["load.p_mw"].index[[0, steps // 2, -1]])
    r_ours, r_pgm = steps / t_ours, pgm_steps / t_pgm
    print(
        f"{name}: run_batch {steps} steps {r_ours:9.1f} steps/s (all converged: {ok}; paths "
        f"{res['converged'].attrs.get('paths')}; "
        f"vs separate runpp_droop {err:.1e})  PGM {pgm_steps} steps {r_pgm:9.1f} steps/s "
        f"(vs pp.runpp {check_pgm(grid, profiles, out, source_bus):.1e} pu)  "
        f"ratio {r_ours / r_pgm:.4f}"
    )


def timeseries_net(islanded: bool, steps: int, tmp: str):
    """case33bw with ConstControls on load p and q and the OutputWriter of the issue's
    comparison (res_bus.vm_pu, res_line.loading_percent); returns (net, profiles)."""
    from pandapower.control import ConstControl
    from pandapower.timeseries import DFData, OutputWriter

    net = case33bw(islanded)
    prof = daily_profiles(net, steps)
    for key, df in prof.items():
        t, c = key.split(".")
        ConstControl(
            net, t, c, element_index=df.columns, data_source=DFData(df), profile_name=df.columns
        )
    OutputWriter(
        net,
        range(steps),
        output_path=tmp,
        log_variables=[("res_bus", "vm_pu"), ("res_line", "loading_percent")],
    )
    return net, prof


def bench_case33bw(steps: int, repeat: int, tmp: str) -> None:
    from pandapower.timeseries import run_timeseries

    def prepared(islanded):
        return timeseries_net(islanded, steps, tmp)

    cases = {
        "pp.runpp, grid-connected": (prepared(False)[0], pp.runpp),
        "runpp_droop, grid-connected": (prepared(False)[0], ppi.runpp_droop),
        "runpp_droop, island 4 units": (prepared(True)[0], ppi.runpp_droop),
    }
    rates = {}
    for name, (net, run) in cases.items():
        run_timeseries(net, time_steps=range(3), run=run, verbose=False)  # warm-up
        t, _ = timed(
            lambda n=net, r=run: run_timeseries(n, time_steps=range(steps), run=r, verbose=False),
            repeat,
        )
        rates[name] = steps / t
    island, prof = prepared(True)
    t, _ = timed(lambda: ppi.run_batch(island, prof, progress=False), repeat)
    rates["run_batch, island 4 units"] = steps / t
    base = rates["pp.runpp, grid-connected"]
    for name, rate in rates.items():
        print(f"case33bw {steps} steps  {name:30s} {rate:8.1f} steps/s  ratio {rate / base:.2f}")


def bench_memory(steps: int) -> None:
    """Peak traced memory of a real run_batch of ``steps`` x 1,001 buses (the block path:
    chunks of a few hundred steps, results written into preallocated arrays)."""
    net = ppi.networks.radial_feeders()
    profiles = daily_profiles(net, steps)
    ppi.run_batch(net, {k: v.iloc[:3] for k, v in profiles.items()}, progress=False)
    tracemalloc.start()
    base = tracemalloc.get_traced_memory()[0]
    t0 = time.perf_counter()
    res = ppi.run_batch(net, profiles, progress=False)
    elapsed = time.perf_counter() - t0
    peak = tracemalloc.get_traced_memory()[1] - base
    tracemalloc.stop()
    size = sum(df.values.nbytes for k, df in res.items() if k != "converged")
    cols = sum(df.shape[1] for k, df in res.items() if k != "converged")
    print(
        f"memory: {steps} steps x {len(net.bus)} buses ({cols} logged columns, paths "
        f"{res['converged'].attrs.get('paths')}, {elapsed:.1f} s traced): results "
        f"{size / 2**20:.0f} MiB, peak traced during run_batch {peak / 2**20:.0f} MiB "
        f"(profiles {sum(v.values.nbytes for v in profiles.values()) / 2**20:.0f} MiB)"
    )


def bench_dask(steps: int, repeat: int) -> None:
    """run_batch on the 1,001-node island: serial vs a 2-worker LocalCluster (processes)."""
    from dask.distributed import Client, LocalCluster

    net = ppi.networks.radial_feeders()
    profiles = daily_profiles(net, steps, units=[1, 2, 3])
    with LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None) as cluster:
        with Client(cluster) as client:
            # enough steps that every worker runs the block path once (numba, imports)
            warm = {k: v.iloc[:200] for k, v in profiles.items()}
            ppi.run_batch(net, warm, progress=False, client=client)  # imports, JIT on workers
            ppi.run_batch(net, warm, progress=False)
            # serial and Dask runs interleaved: a shared machine's speed drifts between them;
            # the workers keep their model from the batch before (the same net)
            t_s, t_d = [], []
            for _ in range(repeat):
                t, serial = timed(lambda: ppi.run_batch(net, profiles, progress=False), 1)
                t_s.append(t)
                t, par = timed(
                    lambda: ppi.run_batch(net, profiles, progress=False, client=client), 1
                )
                t_d.append(t)
            # a net changed in the 9th digit of one line's length: a first batch to them
            first = []
            for i in range(repeat):
                other = copy.deepcopy(net)
                other.line.loc[0, "length_km"] *= 1 + 1e-9 * (i + 1)
                t, _ = timed(lambda o=other: ppi.run_batch(o, profiles, progress=False), 1)
                t_c, _ = timed(
                    lambda o=other: ppi.run_batch(o, profiles, progress=False, client=client), 1
                )
                first.append(t / t_c)
    t_serial, t_dask = statistics.median(t_s), statistics.median(t_d)
    pairs = [s / d for s, d in zip(t_s, t_d, strict=True)]
    paired, (low, high) = statistics.median(pairs), median_interval(pairs)
    first = statistics.median(first)
    diff = {
        k.split(".", 1)[1]: float(np.nanmax(np.abs(par[k].values - serial[k].values)))
        for k in DEFAULT_OUTPUT[:-1]
    }
    diff = ", ".join(f"{k} {v:.0e}" for k, v in diff.items())
    print(
        f"dask radial 1,001 nodes {steps} steps: serial {steps / t_serial:.1f} steps/s, "
        f"2-worker LocalCluster {steps / t_dask:.1f} steps/s, speed-up {t_serial / t_dask:.2f} "
        f"(median of the {repeat} interleaved pairs {paired:.2f}, 95% interval "
        f"{low:.2f}-{high:.2f}; a first batch of a net, workers without its model: "
        f"{first:.2f}; max difference to serial: {diff})"
    )


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=None, help="cap on every case's steps")
    parser.add_argument("--repeat", type=int, default=1)
    parser.add_argument(
        "--cases",
        nargs="+",
        default=["cigre", "radial", "case33bw", "memory"],
        choices=["cigre", "radial", "case33bw", "memory", "dask"],
    )
    args = parser.parse_args()

    def n(default):
        return min(default, args.steps) if args.steps else default

    if "cigre" in args.cases:
        island = ppi.networks.cigre_lv_residential_island()
        island.droop["sn_mva"] = 0.05
        grid = ppi.networks.cigre_lv_residential_island()
        del grid["droop"]
        r1 = int(grid.bus.index[grid.bus.name == "Bus R1"][0])
        pp.create_ext_grid(grid, r1)
        vs_pgm("CIGRE island", island, grid, r1, n(8760), args.repeat, [1, 3, 5], 8760)
    if "radial" in args.cases:
        vs_pgm(
            "radial 1,001 nodes",
            ppi.networks.radial_feeders(),
            ppi.networks.radial_feeders(islanded=False),
            0,
            n(1000),
            args.repeat,
            [1, 2, 3],
            1000,
        )
    if "case33bw" in args.cases:
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:
            bench_case33bw(n(1000), args.repeat, tmp)
    if "memory" in args.cases:
        bench_memory(8760)  # always the full size, whatever --steps says
    if "dask" in args.cases:
        bench_dask(n(1500), args.repeat)


if __name__ == "__main__":
    main()
