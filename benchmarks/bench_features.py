"""``run_batch`` on the CIGRE island with each model feature, against the plain island.

Side by side in one process, one thread (issue 22): the steps/s of ``run_batch`` on the
CIGRE island with one feature each (a virtual impedance, an isochronous unit, a
voltage-holding unit, dependent loads, series R-L loads, secondary control, an ext_grid, a
PV gen, one more logged column, seven more), as a ratio to the plain island's steps/s
measured in the same run (target >= 0.5x), the paths the steps took, and every feature's
steps checked against separate ``runpp_droop`` solves of a few of them (1e-8).

Run: ``python benchmarks/bench_features.py [--steps N] [--repeat R]``.
"""

from __future__ import annotations

import argparse
import copy
import time
import warnings

import numpy as np
import pandapower as pp
import pandas as pd
from bench_batch import check_batch

import pp_islanded as ppi
from pp_islanded.batch import DEFAULT_OUTPUT


def _profiles(net, steps: int, seed: int = 0) -> dict[str, pd.DataFrame]:
    rng = np.random.default_rng(seed)
    scale = 0.6 + 0.4 * rng.random((steps, len(net.load)))
    idx = pd.RangeIndex(steps)
    return {
        "load.p_mw": pd.DataFrame(scale * net.load.p_mw.values, idx, net.load.index),
        "load.q_mvar": pd.DataFrame(scale * net.load.q_mvar.values, idx, net.load.index),
    }


def _virtual(net):
    net.droop.loc[net.droop.index[1], ["r_virtual_ohm", "x_virtual_ohm"]] = [0.05, 0.1]
    return net, {}


def _isochronous(net):
    net.droop.loc[net.droop.index[0], "mp_hz_per_mw"] = 0.0
    return net, {}


def _voltage_holding(net):
    net.droop.loc[net.droop.index[0], "nq_pu_per_mvar"] = 0.0
    return net, {}


def _dependent(net):
    ppi.create_load_dependencies(net, net.load.index[:4], vm_exponent_p=1.2, kpf=1.0)
    return net, {}


def _series_rl(net):
    net.load["const_z_p_percent"] = 40.0
    net.load["const_z_q_percent"] = 40.0
    return net, {"load_z_model": "series_rl"}


def _ext_grid(net):
    pp.create_ext_grid(net, net.droop.bus.iloc[0], vm_pu=1.0)  # grid-connected: f = f_nom
    return net, {}


def _pv_gen(net):
    pp.create_gen(net, net.load.bus.iloc[2], p_mw=0.01, vm_pu=0.99)  # holds |V| at its bus
    return net, {}


def _secondary(net):
    return net, {"secondary": "frequency"}


def _logged(net):
    return net, {"output": [*DEFAULT_OUTPUT, "res_load.p_mw"]}


#: Further logged columns of every kind the writer covers: element injections, branch
#: flows and currents, transformer loading (an empty table on the CIGRE island), bus
#: power balance and the units' terminal voltage.
MORE_COLUMNS = (
    "res_load.p_mw",
    "res_load.q_mvar",
    "res_line.p_from_mw",
    "res_line.i_ka",
    "res_trafo.loading_percent",
    "res_bus.p_mw",
    "res_droop.vm_pu",
)


def _logged_more(net):
    return net, {"output": [*DEFAULT_OUTPUT, *MORE_COLUMNS]}


FEATURES = {
    "virtual impedance": _virtual,
    "isochronous unit": _isochronous,
    "voltage-holding unit": _voltage_holding,
    "dependent loads": _dependent,
    "series R-L loads": _series_rl,
    "secondary control": _secondary,
    "ext_grid (grid-connected)": _ext_grid,
    "PV gen": _pv_gen,
    "logged res_load.p_mw": _logged,
    "logged 7 more columns": _logged_more,
}


def _timed(net, profiles, kwargs, repeat: int) -> tuple[float, dict, dict]:
    best, res = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = ppi.run_batch(net, profiles, progress=False, **kwargs)
        best = min(best, time.perf_counter() - t0)
    return best, res, dict(res["converged"].attrs.get("paths", {}))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=500)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    base = ppi.networks.cigre_lv_residential_island()
    profiles = _profiles(base, args.steps)
    ppi.run_batch(base, {k: v.iloc[:20] for k, v in profiles.items()}, progress=False)  # jit
    plain, _, paths = _timed(base, profiles, {}, args.repeat)
    rate0 = args.steps / plain
    print(f"{'plain island':<26} {rate0:>10.0f} steps/s   1.00x   paths {paths}")
    for name, make in FEATURES.items():
        net, kwargs = make(copy.deepcopy(base))
        t, res, paths = _timed(net, profiles, kwargs, args.repeat)
        options = {k: v for k, v in kwargs.items() if k != "output"}
        keys = [k for k in res if k != "converged"]
        err = check_batch(net, profiles, res, profiles["load.p_mw"].index[[1, -1]], keys, **options)
        rate = args.steps / t
        print(
            f"{name:<26} {rate:>10.0f} steps/s {rate / rate0:>6.3f}x   paths {paths}   "
            f"max |diff| vs runpp_droop {err:.1e}"
        )


if __name__ == "__main__":
    main()
