"""Cost of the study's nested loops against the coupled Newton method, side by side.

On the CIGRE island: the median time of ``runpp_droop(algorithm="nested")`` for k = 1 and
k = 10 (default tolerances), their number of inner ``pandapower.runpp`` calls, and the ratio
nested / newton, all measured in one process after a warm-up, the algorithms interleaved so
that machine load affects them alike. Run: ``python benchmarks/bench_nested.py
[--repeat N] [--k 1 10] [--study-tolerances]``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

import pp_islanded as ppi

#: The study's tolerances: 0.01 kW, 0.01 kVAr on the slack, 1e-4 pu between two passes.
STUDY_TOL = {"tol_p_mw": 1e-5, "tol_q_mvar": 1e-5, "tol_vm_pu": 1e-4}


def one_time(func) -> float:
    t0 = time.perf_counter()
    func()
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeat", type=int, default=5, help="timed runs per algorithm")
    parser.add_argument("--k", type=float, nargs="+", default=[1.0, 10.0])
    parser.add_argument(
        "--study-tolerances",
        action="store_true",
        help="tol_p_mw = tol_q_mvar = 1e-5, tol_vm_pu = 1e-4 (the study's)",
    )
    args = parser.parse_args()
    extra = STUDY_TOL if args.study_tolerances else {}

    nets = {"newton": ppi.networks.cigre_lv_residential_island()}
    runs = {"newton": lambda: ppi.runpp_droop(nets["newton"])}
    for k in args.k:
        name = f"nested k={k:g}"
        nets[name] = ppi.networks.cigre_lv_residential_island()
        runs[name] = lambda n=nets[name], k=k: ppi.runpp_droop(n, algorithm="nested", k=k, **extra)
    for func in runs.values():  # warm-up: imports, numba compilation, caches
        func()
    times: dict[str, list[float]] = {name: [] for name in runs}
    newton_reps = max(1, 20 // max(1, args.repeat))
    for _ in range(args.repeat):  # interleaved; Newton is short, so time it more often
        for name, func in runs.items():
            reps = newton_reps if name == "newton" else 1
            times[name].extend(one_time(func) for _ in range(reps))
    med = {name: statistics.median(t) for name, t in times.items()}

    ref = nets["newton"]
    print(
        f"CIGRE LV residential island ({len(ref.bus)} buses, {len(ref.droop)} droop units); "
        f"median of {args.repeat} runs ({args.repeat * newton_reps} for newton) after a "
        f"warm-up"
        f"{'; study tolerances' if extra else '; default tolerances'}"
    )
    print(
        f"{'algorithm':<14} {'time [ms]':>10} {'iterations':>11} {'ratio':>8} "
        f"{'|df| [Hz]':>10} {'max|dV| [pu]':>12}"
    )
    for name in runs:
        n = nets[name]
        df = abs(n.res_island.f_hz.iloc[0] - ref.res_island.f_hz.iloc[0])
        dv = float(np.max(np.abs(n.res_bus.vm_pu.values - ref.res_bus.vm_pu.values)))
        iterations = len(n.res_droop_history) - (1 if name == "newton" else 0)
        print(
            f"{name:<14} {med[name] * 1e3:10.1f} {iterations:11d} "
            f"{med[name] / med['newton']:8.1f} {df:10.2e} {dv:12.2e}"
        )
    print(
        "iterations: Newton steps (newton) or inner pandapower.runpp calls (nested); "
        "ratio = time / newton time"
    )


if __name__ == "__main__":
    main()
