"""The golden cases: one net per feature, solved by both algorithms.

``python -m tests.golden.cases`` (from the checkout) writes each case's input net, options and
results to ``tests/golden/data/<case>/``; ``test_golden.py`` re-solves the stored inputs and
compares. The files were written on main at e5ecce9, before the architecture change
(issue 9), so they pin every result of the code as it was then.
"""

from __future__ import annotations

import copy
import json
import sys
import warnings
from collections.abc import Callable
from pathlib import Path

import pandapower as pp
import pandas as pd

import pp_islanded as ppi

DATA = Path(__file__).parent / "data"
ALGORITHMS = ("newton", "nested")


def _cigre() -> pp.pandapowerNet:
    return ppi.networks.cigre_lv_residential_island()


def _meshed() -> pp.pandapowerNet:
    sys.path.insert(0, str(Path(__file__).parents[1]))
    from conftest import meshed_mv_lv_net

    return meshed_mv_lv_net()


def _two_islands() -> pp.pandapowerNet:
    sys.path.insert(0, str(Path(__file__).parents[1]))
    from conftest import two_island_net

    return two_island_net()


def _limits() -> pp.pandapowerNet:
    net = _cigre()
    net.droop.loc[0, "p_max_mw"] = 0.02
    net.droop.loc[1, "q_max_mvar"] = 0.005
    net.droop.loc[2, "sn_mva"] = 0.03
    net.droop.loc[4, "p_min_mw"] = 0.05
    return net


def _isochronous() -> pp.pandapowerNet:
    net = _cigre()
    net.droop.loc[2, "mp_hz_per_mw"] = 0.0
    net.droop.loc[2, "f_ref_hz"] = 50.0
    net.droop.loc[4, "nq_pu_per_mvar"] = 0.0
    return net


def _virtual() -> pp.pandapowerNet:
    net = _cigre()
    net.droop["x_virtual_ohm"] = 0.1
    net.droop["r_virtual_ohm"] = 0.02
    return net


def _dependent() -> pp.pandapowerNet:
    net = _two_islands()
    ppi.create_load_dependencies(
        net, net.load.index[:3], vm_exponent_p=1.5, vm_exponent_q=-0.5, kpf=1.2, kqf=-0.8
    )
    return net


def _series_rl() -> pp.pandapowerNet:
    net = _meshed()
    net.load["const_z_p_percent"] = 60.0
    net.load["const_z_q_percent"] = 60.0
    net.load["const_i_p_percent"] = 0.0
    net.load["const_i_q_percent"] = 0.0
    return net


def _grid_gen() -> pp.pandapowerNet:
    net = ppi.networks.cigre_lv_residential_grid_connected(pcc_closed=True)
    pp.create_gen(net, 9, p_mw=0.02, vm_pu=1.0, min_q_mvar=-0.005, max_q_mvar=0.005)
    return net


def _island_gen() -> pp.pandapowerNet:
    net = ppi.networks.cigre_lv_residential_grid_connected(pcc_closed=False)
    pp.create_gen(net, 9, p_mw=0.02, vm_pu=1.0, min_q_mvar=-0.01, max_q_mvar=0.01)
    net.droop["x_virtual_ohm"] = 0.1
    net.droop.loc[3, "p_max_mw"] = 0.035
    return net


def _meshed_60hz() -> pp.pandapowerNet:
    net = _meshed()
    net.f_hz = 60.0
    net.droop["f_ref_hz"] = net.droop.f_ref_hz + 10.0
    return net


#: name -> (net builder, runpp_droop options)
CASES: dict[str, tuple[Callable[[], pp.pandapowerNet], dict]] = {
    "cigre": (_cigre, {}),
    "cigre_flat": (_cigre, {"init": "flat"}),
    "meshed": (_meshed, {}),
    "meshed_pi": (_meshed, {"trafo_model": "pi"}),
    "meshed_60hz": (_meshed_60hz, {}),
    "two_islands": (_two_islands, {}),
    "limits": (_limits, {}),
    "isochronous": (_isochronous, {}),
    "virtual_impedance": (_virtual, {}),
    "secondary": (_cigre, {"secondary": "frequency"}),
    "secondary_limits": (_limits, {"secondary": "frequency", "secondary_f_hz": 49.8}),
    "load_dependency": (_dependent, {}),
    "series_rl": (_series_rl, {"load_z_model": "series_rl"}),
    "grid_gen": (_grid_gen, {"enforce_q_lims": True}),
    "island_gen_combined": (
        _island_gen,
        {"enforce_q_lims": True, "secondary": "frequency", "load_z_model": "series_rl"},
    ),
}


def solve(name: str, algorithm: str, net: pp.pandapowerNet | None = None) -> pp.pandapowerNet:
    """Solve case ``name`` (its stored input net when ``net`` is given)."""
    build, options = CASES[name]
    net = copy.deepcopy(net) if net is not None else build()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ppi.runpp_droop(net, algorithm=algorithm, **options)
    return net


def result_tables(net: pp.pandapowerNet) -> dict[str, pd.DataFrame]:
    """Every non-empty result table of a solved net (``res_*`` incl. the history)."""
    out = {}
    for key in sorted(net.keys()):
        if key.startswith("res_") and isinstance(net[key], pd.DataFrame) and len(net[key]):
            out[key] = net[key]
    return out


def _encode(df: pd.DataFrame) -> dict:
    cols = {}
    for c in df.columns:
        v = df[c].values
        if v.dtype.kind in "fiu":
            cols[str(c)] = [float(x) for x in v.astype(float)]
        else:
            cols[str(c)] = [x.item() if hasattr(x, "item") else x for x in v]
    return {"index": [int(i) for i in df.index], "columns": cols}


def write(name: str) -> None:
    folder = DATA / name
    folder.mkdir(parents=True, exist_ok=True)
    build, options = CASES[name]
    net = build()
    pp.to_json(net, str(folder / "input.json"))
    for algorithm in ALGORITHMS:
        solved = solve(name, algorithm, pp.from_json(str(folder / "input.json")))
        tables = {k: _encode(v) for k, v in result_tables(solved).items()}
        (folder / f"output_{algorithm}.json").write_text(json.dumps(tables, indent=0))
    (folder / "params.json").write_text(
        json.dumps(
            {
                "options": options,
                "tolerance": 1e-12,
                "source": "pp_islanded main e5ecce9 (before issue 9), tests/golden/cases.py",
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    for case in sys.argv[1:] or CASES:
        write(case)
        print("wrote", case, flush=True)
