"""The solved state of S steps as the result writer reads it, and which tables to compute.

:class:`Steps` holds arrays with a trailing step axis: one solve is S = 1
(:func:`steps_of_solved`), a chunk of the block path of ``run_batch`` S steps
(:mod:`pp_islanded.batch.block_results`). :func:`tables_for` names the tables
:meth:`~pp_islanded.results.writer.FastWriter.step_values` computes for some logged columns,
:func:`uncovered` what of a net the writer does not cover.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd
from pandapower.pypower.idx_brch import PF, PT, QF, QT
from pandapower.pypower.idx_bus import VA, VM
from pandapower.pypower.idx_gen import PG, QG

from pp_islanded.results.droop import RES_ISLAND_COLUMNS
from pp_islanded.results.solved import BUS_ELEMENTS

if TYPE_CHECKING:
    from pp_islanded.model import IslandModel
    from pp_islanded.results.solved import Solved

#: Element tables the writer covers (their ``res_*`` tables).
COVERED = (
    "bus",
    "line",
    "trafo",
    "trafo3w",
    "impedance",
    "switch",
    "load",
    "sgen",
    "storage",
    "gen",
    "ext_grid",
    "shunt",
    "droop",
    "island",
)
#: The covered ones of the elements summed into res_bus p/q (consumption sign).
BUS_SUMS = tuple((t, sign) for t, sign in BUS_ELEMENTS if t in COVERED)


def nonempty(net, table: str) -> bool:
    """Whether ``net[table]`` is a table with rows."""
    df = net.get(table)
    return isinstance(df, pd.DataFrame) and len(df) > 0


def uncovered(net) -> list[str]:
    """Non-empty element tables with a ``res_*`` table the writer does not compute."""
    out = []
    for key in net.keys():
        if key.startswith("res_") and not key.startswith("res_droop_history"):
            element = key[4:]
            if element not in COVERED and nonempty(net, element):
                out.append(element)
    opt = net["_options"]
    if opt.get("consider_line_temperature") or opt.get("tdpf") or not opt.get("ac", True):
        out.append("_options")
    if opt.get("enforce_q_lims") and nonempty(net, "sgen"):
        out.append("sgen (enforce_q_lims)")
    if opt.get("enforce_p_lims") and nonempty(net, "sgen"):
        out.append("sgen (enforce_p_lims)")
    for element in ("load", "sgen", "storage"):
        if f"{element}_controllable" in net["_is_elements"]:
            out.append(f"{element}_controllable")
    sh = net.get("shunt")
    if nonempty(net, "shunt") and "step_dependency_table" in sh and sh.step_dependency_table.any():
        out.append("shunt step table")
    return out


@dataclass
class Steps:
    """The solved state of S steps as the writer reads it: arrays with a trailing step axis
    (one solve: S = 1, :func:`steps_of_solved`; a chunk of the block path:
    :mod:`pp_islanded.batch.block_results`).

    Attributes:
        model: the island model (one solve: the step's own, shifted by its secondary
            signals).
        V: ppci bus voltages [pu] (n_bus x S); f: island frequencies [Hz] (n_island x S).
        vm, va: |V| [pu] and angle [degree] of the result ppc's buses (NaN where
            out of service); pf, qf, pt, qt: its branches' P, Q at both ends [MW, MVAr];
            pg, qg: its gens' P, Q [MW, MVAr].
        s_from, s_to: power entering each ppci branch at its ends [pu].
        p_mw, q_mvar: the droop units' injection at their terminal bus; p_int, q_int: their
            internal source's [MW, MVAr]; p_state, q_state: their limit states (int8).
        p_grid: the slack elements' P + jQ per island [MW + j MVAr].
        inputs: per element table (load, sgen, storage) its ``p_mw``, ``q_mvar`` and
            ``scaling`` per step (rows x S; None or a missing table: the net's).
        dep_p0, dep_q0, rl_z: the dependent loads' p0, q0 [pu] and the series R-L shares'
            impedances [pu] per step (None: the model's).
    """

    model: IslandModel
    V: np.ndarray
    f: np.ndarray
    vm: np.ndarray
    va: np.ndarray
    pf: np.ndarray
    qf: np.ndarray
    pt: np.ndarray
    qt: np.ndarray
    pg: np.ndarray
    qg: np.ndarray
    s_from: np.ndarray
    s_to: np.ndarray
    p_mw: np.ndarray
    q_mvar: np.ndarray
    p_int: np.ndarray
    q_int: np.ndarray
    p_state: np.ndarray
    q_state: np.ndarray
    p_grid: np.ndarray
    inputs: dict | None = None
    dep_p0: np.ndarray | None = None
    dep_q0: np.ndarray | None = None
    rl_z: np.ndarray | None = None


def steps_of_solved(solved: Solved) -> Steps:
    """The :class:`Steps` (S = 1) of one solve's :class:`~pp_islanded.results.Solved`."""
    bus, br, gen = solved.ppc["bus"], solved.ppc["branch"], solved.ppc["gen"]

    def col(a):
        return np.asarray(a)[:, None]

    return Steps(
        model=solved.model,
        V=col(solved.V),
        f=col(solved.f),
        vm=col(bus[:, VM].real),
        va=col(bus[:, VA].real),
        pf=col(br[:, PF].real),
        qf=col(br[:, QF].real),
        pt=col(br[:, PT].real),
        qt=col(br[:, QT].real),
        pg=col(gen[:, PG].real),
        qg=col(gen[:, QG].real),
        s_from=col(solved.s_from),
        s_to=col(solved.s_to),
        p_mw=col(solved.p_mw),
        q_mvar=col(solved.q_mvar),
        p_int=col(solved.p_int),
        q_int=col(solved.q_int),
        p_state=col(solved.p_state),
        q_state=col(solved.q_state),
        p_grid=col(solved.p_grid),
    )


#: The order the tables are computed in (res_switch reads res_line and res_trafo, res_bus
#: and res_island sum the element tables).
ORDER = (
    "res_line",
    "res_trafo",
    "res_trafo3w",
    "res_impedance",
    "res_switch",
    "res_load",
    "res_sgen",
    "res_storage",
    "res_gen",
    "res_ext_grid",
    "res_shunt",
    "res_bus",
    "res_droop",
    "res_island",
)
BRANCH_TABLES = ("res_line", "res_trafo", "res_trafo3w", "res_impedance", "res_switch")


def wants(want: dict | None, table: str, columns: set[str]) -> bool:
    """Whether ``want`` ({table: columns, None: all of it}; None: everything) asks for one
    of ``columns`` of ``table``."""
    if want is None or table not in want:
        return want is None
    return want[table] is None or bool(columns & set(want[table]))


def tables_for(want: dict[str, set | None] | None) -> set[str]:
    """The tables to compute for the columns ``want`` ({table: columns, None: all}; None:
    every table): those and the ones they are computed from."""
    if want is None:
        return set(ORDER)
    need = set(want) & set(ORDER)
    if "res_switch" in need:
        need |= {"res_line", "res_trafo"}
    if wants(want, "res_bus", {"p_mw", "q_mvar"}):  # the elements at each bus
        need |= {f"res_{t}" for t, _ in BUS_SUMS}
    if wants(want, "res_island", set(RES_ISLAND_COLUMNS) - {"f_hz"}):  # island totals
        need |= {"res_load", "res_sgen", "res_storage"}
    return need
