"""``python -m pp_islanded``: solve the study's 18-bus island and compare with PSIM."""

from __future__ import annotations

import argparse
import sys
import time

import pp_islanded as ppi


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m pp_islanded",
        description="Solve the islanded 18-bus CIGRE LV residential feeder (six droop units) "
        "and compare with the published PSIM steady state.",
    )
    parser.add_argument("--algorithm", default="newton", choices=["newton", "nested"])
    parser.add_argument("--k", type=float, default=1.0, help="damping factor (nested)")
    args = parser.parse_args(argv)

    net = ppi.networks.cigre_lv_residential_island()
    ref = ppi.networks.cigre_lv_psim_reference()
    t0 = time.perf_counter()
    ppi.runpp_droop(net, algorithm=args.algorithm, k=args.k)
    elapsed = time.perf_counter() - t0
    iterations = len(net.res_droop_history) - (1 if args.algorithm == "newton" else 0)
    f = float(net.res_island.f_hz.iloc[0])

    print(
        f"Islanded CIGRE LV residential feeder: {len(net.bus)} buses, {len(net.line)} lines, "
        f"{len(net.load)} loads ({net.load.p_mw.sum() * 1e3:.1f} kW), {len(net.droop)} droop "
        f"units"
    )
    print(
        f"algorithm={args.algorithm}: converged in {iterations} iterations, {elapsed * 1e3:.1f} ms"
    )
    print()
    print(f"frequency  {f:.6f} Hz   PSIM {ref['f_hz']:.6f} Hz   diff {f - ref['f_hz']:+.2e} Hz")
    print()
    print(
        f"{'unit':<5}{'bus':<9}{'P kW':>11}{'PSIM':>11}{'diff':>10}"
        f"{'Q kVAr':>11}{'PSIM':>11}{'diff':>10}"
    )
    for idx, unit in zip(net.droop.index, ref["units"], strict=True):
        p = net.res_droop.p_mw.at[idx] * 1e3
        q = net.res_droop.q_mvar.at[idx] * 1e3
        print(
            f"{net.droop.name.at[idx]:<5}{unit['bus_name'][4:]:<9}{p:11.6f}{unit['p_kw']:11.6f}"
            f"{p - unit['p_kw']:+10.1e}{q:11.6f}{unit['q_kvar']:11.6f}"
            f"{q - unit['q_kvar']:+10.1e}"
        )
    print()
    print("bus voltages")
    print(
        net.res_bus.assign(name=net.bus.name)[
            ["name", "vm_pu", "va_degree", "p_mw", "q_mvar"]
        ].to_string(float_format="%.6f")
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
