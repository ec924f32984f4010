"""The logged result columns of the block path, for a whole chunk of solved steps.

:class:`BlockResults` computes ``res_island.f_hz``, ``res_bus.vm_pu`` / ``va_degree``,
``res_droop.p_mw`` / ``q_mvar`` (at the terminal bus) and ``res_line.loading_percent``
(steps x columns) as ``runpp_droop`` writes them (the loading as pandapower's
``_get_line_results``), from the states of a
:class:`~pp_islanded.batch.block_model.BlockModel` chunk.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from pandapower.pypower.idx_brch import F_BUS, T_BUS
from pandapower.pypower.idx_bus import BASE_KV, VM

from pp_islanded.batch.block_model import BlockModel, Chunk
from pp_islanded.batch.solver import DEFAULT_OUTPUT
from pp_islanded.virtual_impedance import terminal_power


def loading_percent(s_f, s_t, kv_f, kv_t, i_max: np.ndarray) -> np.ndarray:
    """Lines' loading_percent as pandapower's ``_get_line_results``: the larger end current
    |S| / (sqrt(3) |V| V_base) over ``i_max`` [kA] (inf where i_max = 0). ``s_f``, ``s_t``:
    |S| [MVA] at the from/to ends; ``kv_f``, ``kv_t``: |V| [pu] x base kV there (rows:
    lines, optionally a trailing step axis)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        i_ka = np.maximum(s_f / kv_f / np.sqrt(3), s_t / kv_t / np.sqrt(3))
    i_max = i_max.reshape(i_max.shape + (1,) * (i_ka.ndim - 1))
    loading = np.full_like(i_ka, np.inf)
    np.divide(i_ka, i_max, where=i_max != 0, out=loading)
    return loading * 100


def _positions(index: pd.Index, of: np.ndarray) -> np.ndarray:
    """Positions of ``of`` in ``index`` (-1 where missing)."""
    return pd.Index(of).get_indexer(index)


#: The logged columns the block path computes: the default ones.
BLOCK_COLUMNS = frozenset(DEFAULT_OUTPUT)


class BlockResults:
    """The column maps of the step solver's :class:`~pp_islanded.batch.fast.FastPath`
    applied to the block model ``bm``."""

    def __init__(self, bm: BlockModel):
        self.bm = bm
        self.fast = fast = bm.fast
        model = bm.model
        nb = bm.nb
        ppc_branch = model.ppc["branch"]
        self.n_ppc_branch = ppc_branch.shape[0]
        branch_is = np.asarray(model.ppci["internal"]["branch_is"])
        if branch_is.dtype == bool:
            branch_is = np.flatnonzero(branch_is)
        self.branch_is = branch_is
        self.br_idx = ppc_branch[:, (F_BUS, T_BUS)].real.astype(np.int64)
        self.kv = model.ppc["bus"][:, BASE_KV].real
        self.vm_out = model.ppc["bus"][nb:, VM].real
        net = fast.net
        lookups = fast.engine.entry.private["_pd2ppc_lookups"]
        self.line = lookups["branch"].get("line") if "branch" in lookups else None
        line = net.line
        self.i_max = (
            line.max_i_ka.to_numpy(float) * line.df.to_numpy(float) * line.parallel.to_numpy(float)
        )
        self.where = {}  # each logged column's rows: ppci buses, units, lines, islands
        for spec in fast.specs:
            index = fast.columns[spec.key]
            if spec.table == "res_bus":
                self.where[spec.key] = fast.lookup[index.to_numpy(np.int64)]
            elif spec.table == "res_droop":
                self.where[spec.key] = _positions(index, model.units.index)
            elif spec.table == "res_line":
                self.where[spec.key] = net.line.index.get_indexer(index)
            else:
                self.where[spec.key] = index.to_numpy(np.int64)

    def results(self, vm, va, f, ch: Chunk) -> list[np.ndarray]:
        """The logged columns (steps x columns, as ``FastPath.extract``) of solved steps."""
        fast, bm = self.fast, self.bm
        nb, base = bm.nb, bm.base
        S = vm.shape[1]
        cache: dict = {}
        out = []
        for spec in fast.specs:
            where = self.where[spec.key]
            if spec.key == "res_island.f_hz":
                out.append(f[where].T)
            elif spec.table == "res_bus":
                inside = where < nb
                values = np.full((len(where), S), np.nan)
                src = vm if spec.column == "vm_pu" else np.rad2deg(va)
                values[inside] = src[where[inside]]
                out.append(values.T)
            elif spec.table == "res_droop":
                if "pq" not in cache:
                    _, p, q, _, flows = bm.residual(vm, va, f, ch, flows=True)
                    # at the terminal bus (behind a virtual impedance: its branch's flow)
                    cache["pq"] = terminal_power(bm.model, None, None, p, q, s_to=flows[1])
                    cache["flows"] = flows
                values = np.full((len(where), S), np.nan)
                ok = where >= 0
                values[ok] = cache["pq"][0 if spec.column == "p_mw" else 1][where[ok]] * base
                out.append(values.T)
            else:
                if "loading" not in cache:
                    if "flows" not in cache:
                        cache["flows"] = bm.residual(vm, va, f, ch, flows=True)[4]
                    cache["loading"] = self._loading(vm, cache["flows"])
                out.append(cache["loading"][where].T)
        return out

    def _loading(self, vm: np.ndarray, flows: tuple) -> np.ndarray:
        """loading_percent of every line (lines x S), as pandapower's ``_get_line_results``."""
        S, bm = vm.shape[1], self.bm
        if self.line is None:  # no lines
            return np.zeros((0, S))
        f0, t0 = self.line
        rows = np.arange(f0, t0)
        pos = np.full(self.n_ppc_branch, -1, dtype=np.int64)
        pos[self.branch_is] = np.arange(len(self.branch_is))
        p = pos[rows]
        inside = p >= 0
        s_f = np.zeros((len(rows), S))
        s_t = np.zeros((len(rows), S))
        s_f[inside] = np.abs(flows[0][p[inside]]) * bm.base
        s_t[inside] = np.abs(flows[1][p[inside]]) * bm.base
        vm_all = np.empty((len(self.kv), S))
        vm_all[: bm.nb] = vm
        vm_all[bm.nb :] = self.vm_out[:, None]
        fb, tb = self.br_idx[rows, 0], self.br_idx[rows, 1]
        kv_f, kv_t = vm_all[fb] * self.kv[fb, None], vm_all[tb] * self.kv[tb, None]
        return loading_percent(s_f, s_t, kv_f, kv_t, self.i_max)
