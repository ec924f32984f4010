"""The one result writer: every covered ``res_*`` table from a solved state, vectorised.

:class:`FastWriter` computes every column of every table a cold
:func:`~pp_islanded.results.write_results` writes with pandapower's own formulas (its
``_extract_results``: lines, trafos, 3-winding trafos, impedances, switches, loads, sgens,
storages, gens, ext_grids, shunts) from the result ppc's rows, plus ``res_droop`` and
``res_island`` (:mod:`pp_islanded.results.droop`), for S steps at once
(:class:`~pp_islanded.results.steps.Steps`, a trailing step axis; only the tables asked
for and those they are summed from, :meth:`FastWriter.step_values`): one recycled solve
(S = 1, :meth:`FastWriter.values`) or a chunk of the block path of ``run_batch``
(:mod:`pp_islanded.batch.block_results`).

A recycled solve (:mod:`pp_islanded.engine.cache`: only injections and set-points
changed) keeps the net's index, topology and element parameters, so its result tables keep
their index, columns and dtypes: :meth:`FastWriter.write` puts each table back as one
numpy block per dtype, with the same index and columns (no ``init_results``, no ``.loc`` writes, no
per-column Series; fresh arrays, so a view a caller kept of an earlier step's column is
never overwritten). A writer is only used where it reproduces what the cold write left
(:meth:`FastWriter.matches` compares every column of every table, 1e-10, NaNs alike,
dtypes exact, right after the cold solve); a net with an element it does not cover (ward,
xward, motor, asymmetric elements, dcline, svc, tcsc, ssc, vsc, DC buses, a shunt step
table, line temperature, sgens with ``enforce_q_lims``) or whose tables differ keeps the
cold writer.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pandas as pd
from pandapower.pypower.idx_brch import F_BUS, T_BUS
from pandapower.pypower.idx_bus import BASE_KV

from pp_islanded.results.droop import (
    RES_ISLAND_COLUMNS,
    droop_columns,
    droop_index_of,
    solved_island_columns,
)
from pp_islanded.results.solved import shunt_q_at_f
from pp_islanded.results.steps import (
    BRANCH_TABLES,
    BUS_SUMS,
    COVERED,
    Steps,
    nonempty,
    steps_of_solved,
    tables_for,
    uncovered,
    wants,
)
from pp_islanded.solution import frame_of_arrays
from pp_islanded.sparse import group_sum

__all__ = ["COVERED", "FastWriter", "Steps", "setup_writer", "uncovered", "write_fast"]

if TYPE_CHECKING:
    from pandapower.auxiliary import pandapowerNet

    from pp_islanded.model import IslandModel
    from pp_islanded.results.solved import Solved

_SQRT3 = np.sqrt(3)
#: The ZIP shares of a load [percent].
_ZIP = ("const_z_p_percent", "const_i_p_percent", "const_z_q_percent", "const_i_q_percent")


def _finite(x: np.ndarray) -> np.ndarray:
    """``np.nan_to_num(x)`` (``x`` itself where it is all finite: the usual case)."""
    return x if np.isfinite(x).all() else np.nan_to_num(x)


def _end_columns(e: dict, i_ft: np.ndarray, a: str, b: str) -> dict:
    """P, Q at both ends, the losses and the two end currents of a branch table whose ends
    are named ``a`` and ``b`` (pandapower's column order); ``i_ft``: its rows' currents."""
    return {
        f"p_{a}_mw": e["pf"],
        f"q_{a}_mvar": e["qf"],
        f"p_{b}_mw": e["pt"],
        f"q_{b}_mvar": e["qt"],
        "pl_mw": e["pl"],
        "ql_mvar": e["ql"],
        f"i_{a}_ka": i_ft[:, 0],
        f"i_{b}_ka": i_ft[:, 1],
    }


def _voltage_columns(v_a: tuple, v_b: tuple, a: str, b: str) -> dict:
    """|V| and angle at both ends ``a``, ``b`` (each ``(vm, va)``) of a branch table."""
    return {
        f"vm_{a}_pu": v_a[0],
        f"va_{a}_degree": v_a[1],
        f"vm_{b}_pu": v_b[0],
        f"va_{b}_degree": v_b[1],
    }


class FastWriter:
    """Static maps of one net and model topology (see the module docstring)."""

    def __init__(self, net: pandapowerNet, model: IslandModel):
        lookups = net["_pd2ppc_lookups"]
        self.lookup = np.asarray(lookups["bus"])
        self.ranges = dict(lookups.get("branch", {}))
        self.bus_pos = pd.Index(net.bus.index)
        self.bus_ppc = self.lookup[net.bus.index.to_numpy(np.int64)]
        self.bus_oos = ~net.bus.in_service.to_numpy(bool)
        self.options = dict(net["_options"])
        self.is_el = net["_is_elements"]
        self.element_pos = {
            t: self.bus_pos.get_indexer(net[t].bus.to_numpy())
            for t, _ in BUS_SUMS
            if nonempty(net, t)
        }
        self.gen_ppc = {}
        for element in ("gen", "ext_grid"):
            if nonempty(net, element):
                on = np.asarray(self.is_el[element], dtype=bool)
                idx = net[element].index.to_numpy(np.int64)[on]
                self.gen_ppc[element] = (on, np.asarray(lookups[element])[idx])
        self.bb_switches = net.get("_impedance_bb_switches")
        ppc = model.ppc  # its buses and branches are the result ppc's
        self.br_ends = ppc["branch"][:, (F_BUS, T_BUS)].real.astype(np.int64)
        self.kv = ppc["bus"][:, BASE_KV].real
        self._line_static: np.ndarray | None = None
        self.unit_pos = self.bus_pos.get_indexer(model.units.bus_pp)
        self.droop_pos = droop_index_of(net).get_indexer(model.units.index)
        self.tables: dict[str, tuple[pd.Index, pd.Index]] = {}

    # ------------------------------------------------------------------ branches
    def _flows(self, st: Steps) -> tuple[np.ndarray, np.ndarray]:
        """End currents [kA] and |S| [MVA] of every ppc branch (branches x 2 x S)."""
        idx = self.br_ends
        vm_ft = st.vm[idx] * self.kv[idx][..., None]
        p = np.stack([st.pf, st.pt], axis=1)
        q = np.stack([st.qf, st.qt], axis=1)
        s_ft = np.sqrt(p**2 + q**2)
        return s_ft / vm_ft / _SQRT3, s_ft

    def _two_ends(self, st: Steps, f: int, t: int) -> dict:
        pf, qf, pt, qt = st.pf[f:t], st.qf[f:t], st.pt[f:t], st.qt[f:t]
        return {"pf": pf, "qf": qf, "pt": pt, "qt": qt, "pl": pf + pt, "ql": qf + qt}

    def _bus_v(self, st: Steps, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return st.vm[rows], st.va[rows]

    def _line(self, net, st: Steps, i_ft, out: dict) -> None:
        f, t = self.ranges["line"]
        e = self._two_ends(st, f, t)
        with np.errstate(invalid="ignore"):
            i_ka = np.max(i_ft[f:t], axis=1)
        if self._line_static is None:  # parameters: fixed while recycling
            line = net.line
            i_max = line.max_i_ka.to_numpy(float) * line.df.to_numpy(float)
            self._line_static = (i_max * line.parallel.to_numpy(float))[:, None]
        i_max = self._line_static
        fb, tb = self.br_ends[f:t, 0], self.br_ends[f:t, 1]
        loading = np.full_like(i_ka, np.inf, dtype=np.float64)
        np.divide(i_ka, i_max, where=i_max != 0, out=loading, dtype=np.float64)
        out["res_line"] = {
            **_end_columns(e, i_ft[f:t], "from", "to"),
            "i_ka": i_ka,
            **_voltage_columns(self._bus_v(st, fb), self._bus_v(st, tb), "from", "to"),
            "loading_percent": loading * 100,
        }

    def _trafo(self, net, st: Steps, i_ft, s_ft, out: dict) -> None:
        f, t = self.ranges["trafo"]
        e = self._two_ends(st, f, t)
        tr = net.trafo
        sn = tr.sn_mva.to_numpy(float)[:, None, None]
        if self.options["trafo_loading"] == "current":
            vns = np.vstack([tr.vn_hv_kv.to_numpy(float), tr.vn_lv_kv.to_numpy(float)]).T
            with np.errstate(invalid="ignore"):
                ld = np.max(i_ft[f:t] * vns[..., None] * _SQRT3 / sn * 100.0, axis=1)
        else:
            ld = np.max(s_ft[f:t] / sn * 100.0, axis=1)
        loading = ld / tr.parallel.to_numpy(float)[:, None] / tr.df.to_numpy(float)[:, None]
        hv, lv = self.br_ends[f:t, 0], self.br_ends[f:t, 1]
        out["res_trafo"] = {
            **_end_columns(e, i_ft[f:t], "hv", "lv"),
            **_voltage_columns(self._bus_v(st, hv), self._bus_v(st, lv), "hv", "lv"),
            "loading_percent": loading,
        }

    def _trafo3w(self, net, st: Steps, i_ft, s_ft, out: dict) -> None:
        f, t = self.ranges["trafo3w"]
        hv, mv = int(f + (t - f) / 3), int(f + 2 * (t - f) / 3)
        p = (st.pf[f:hv], st.pt[hv:mv], st.pt[mv:t])
        q = (st.qf[f:hv], st.qt[hv:mv], st.qt[mv:t])
        i = (i_ft[f:hv, 0], i_ft[hv:mv, 1], i_ft[mv:t, 1])
        t3 = net.trafo3w
        sides = ("hv", "mv", "lv")
        sn = [t3[f"sn_{s}_mva"].to_numpy(float)[:, None] for s in sides]
        if self.options["trafo_loading"] == "current":
            vn = [t3[f"vn_{s}_kv"].to_numpy(float)[:, None] for s in sides]
            ld = [i[k] * vn[k] * _SQRT3 / sn[k] * 100 for k in range(3)]
        else:
            s3 = (s_ft[f:hv, 0], s_ft[hv:mv, 1], s_ft[mv:t, 1])
            ld = [s3[k] / sn[k] * 100.0 for k in range(3)]
        with np.errstate(invalid="ignore"):
            loading = np.max(np.stack(ld), axis=0)
        ends = self.br_ends
        buses = (ends[f:hv, 0], ends[hv:mv, 1], ends[mv:t, 1])
        cols = {}
        for k, s in enumerate(sides):
            cols[f"p_{s}_mw"] = p[k]
            cols[f"q_{s}_mvar"] = q[k]
        cols["pl_mw"] = p[0] + p[1] + p[2]
        cols["ql_mvar"] = q[0] + q[1] + q[2]
        for k, s in enumerate(sides):
            cols[f"i_{s}_ka"] = i[k]
        for k, s in enumerate(sides):
            cols[f"vm_{s}_pu"], cols[f"va_{s}_degree"] = self._bus_v(st, buses[k])
        vm_aux, va_aux = self._bus_v(st, ends[f:hv, 1])
        cols["va_internal_degree"] = va_aux
        cols["vm_internal_pu"] = vm_aux
        cols["loading_percent"] = loading
        out["res_trafo3w"] = cols

    def _impedance(self, st: Steps, i_ft, out: dict) -> None:
        f, t = self.ranges["impedance"]
        e = self._two_ends(st, f, t)
        out["res_impedance"] = _end_columns(e, i_ft[f:t], "from", "to")

    def _switch(self, net, st: Steps, i_ft, out: dict) -> None:
        sw = net.switch
        shape = (len(sw), st.vm.shape[1])
        cols = {c: np.full(shape, np.nan) for c in net.res_switch.columns}
        if "switch" in self.ranges and self.bb_switches is not None:
            f, t = self.ranges["switch"]
            rows = np.asarray(self.bb_switches, dtype=bool)
            e = self._two_ends(st, f, t)
            with np.errstate(invalid="ignore"):
                cols["i_ka"][rows] = np.max(i_ft[f:t], axis=1)
            for c, k in (("p_from_mw", "pf"), ("q_from_mvar", "qf")):
                cols[c][rows] = e[k]
            for c, k in (("p_to_mw", "pt"), ("q_to_mvar", "qt")):
                cols[c][rows] = e[k]
        et = sw.et.to_numpy()
        element = sw.element.to_numpy()
        is_line = et == "l"
        if is_line.any():
            pos = net.line.index.get_indexer(element[is_line])
            cols["i_ka"][is_line] = out["res_line"]["i_ka"][pos]
        is_trafo = et == "t"
        if is_trafo.any():
            pos = net.trafo.index.get_indexer(element[is_trafo])
            for side in ("hv", "lv"):
                side_bus = net.trafo[f"{side}_bus"].to_numpy()[pos]
                sel = sw.bus.to_numpy()[is_trafo] == side_bus
                rows = np.flatnonzero(is_trafo)[sel]
                cols["i_ka"][rows] = out["res_trafo"][f"i_{side}_ka"][pos[sel]]
        cols["i_ka"][~sw.closed.to_numpy(bool)] = 0.0
        if "in_ka" in sw.columns:
            cols["loading_percent"] = cols["i_ka"] / sw.in_ka.to_numpy(float)[:, None] * 100
        out["res_switch"] = cols

    # ------------------------------------------------------------------ injections
    def _pq(self, net, st: Steps, element: str, out: dict) -> None:
        """P, Q [MW, MVAr] of a load, sgen or storage table (loads: pandapower's ZIP model
        at the bus's |V|, the dependent and series R-L loads' own laws)."""
        df = net[element]
        given = (st.inputs or {}).get(element, {})
        p_mw, q_mvar, scaling = (
            given[c] if c in given else df[c].to_numpy(float)[:, None]
            for c in ("p_mw", "q_mvar", "scaling")
        )
        scale = scaling * np.asarray(self.is_el[element], dtype=float)[:, None]
        p0, q0 = p_mw * scale, q_mvar * scale
        if element == "load" and self.options["voltage_depend_loads"]:
            vm = st.vm[self.lookup[df.bus.to_numpy(np.int64)]]
            share = {c: df[c].to_numpy(float)[:, None] / 100.0 for c in _ZIP}
            cz_p, ci_p = share["const_z_p_percent"], share["const_i_p_percent"]
            cz_q, ci_q = share["const_z_q_percent"], share["const_i_q_percent"]
            p = p0 * (1.0 - (cz_p + ci_p)) + p0 * (ci_p * vm + cz_p * vm**2)
            q = q0 * (1.0 - (cz_q + ci_q)) + q0 * (ci_q * vm + cz_q * vm**2)
            rl = st.model.loads.rl_load
            if len(rl):  # the Z share a series R-L branch (Loads.series_rl_loads)
                s_rl = st.model.loads.series_rl_loads(np.abs(st.V), st.f, z=st.rl_z)
                s_rl = s_rl * st.model.base_mva
                p[rl] = p0[rl] * (1.0 - (cz_p[rl] + ci_p[rl])) + p0[rl] * ci_p[rl] * vm[rl]
                q[rl] = q0[rl] * (1.0 - (cz_q[rl] + ci_q[rl])) + q0[rl] * ci_q[rl] * vm[rl]
                p[rl] += s_rl.real
                q[rl] += s_rl.imag
        else:
            p, q = p0, q0
        if element == "load":
            self._dependent(st, p, q)
            p, q = (np.where(np.isnan(a), 0.0, a) for a in (p, q))  # unsupplied: 0
        out[f"res_{element}"] = {"p_mw": p, "q_mvar": q}

    @staticmethod
    def _dependent(st: Steps, p: np.ndarray, q: np.ndarray) -> None:
        """What the dependent loads (net.load_dependency) draw, in place of ``p``, ``q``."""
        loads = st.model.loads
        if len(loads.dep_load):
            vm = np.abs(st.V)
            s = loads.dependent_loads(vm, st.f, p0=st.dep_p0, q0=st.dep_q0) * st.model.base_mva
            p[loads.dep_load] = s.real
            q[loads.dep_load] = s.imag

    def _gens(self, net, st: Steps, element: str, out: dict) -> None:
        on, rows = self.gen_ppc[element]
        shape = (len(on), st.vm.shape[1])
        p, q = np.zeros(shape), np.zeros(shape)
        p[on] = st.pg[rows]
        q[on] = st.qg[rows]
        if element == "ext_grid" and not on.any():  # pandapower leaves them NaN
            p[:], q[:] = np.nan, np.nan
        cols = {"p_mw": p, "q_mvar": q}
        if element == "gen":
            b = self.lookup[net.gen.bus.to_numpy(np.int64)[on]]
            vm, va = np.zeros(shape), np.zeros(shape)
            vm[on], va[on] = self._bus_v(st, b)
            cols["va_degree"], cols["vm_pu"] = va, vm
        out[f"res_{element}"] = cols

    def _shunt(self, net, st: Steps, out: dict) -> None:
        s = net.shunt
        sidx = self.lookup[s.bus.to_numpy(np.int64)]
        u = np.nan_to_num(st.vm[sidx])
        v_ratio = (self.kv[sidx] / s.vn_kv.to_numpy(float)) ** 2
        k0 = (self.is_el["shunt"] * v_ratio * s.step.to_numpy(float))[:, None]
        p = u**2 * s.p_mw.to_numpy(float)[:, None] * k0
        q_nom = u**2 * s.q_mvar.to_numpy(float)[:, None] * k0
        out["res_shunt"] = {
            "p_mw": p,
            "q_mvar": shunt_q_at_f(st.model, sidx, q_nom, st.f),
            "vm_pu": u,
        }

    # ------------------------------------------------------------------ all tables
    def values(self, net: pandapowerNet, solved: Solved) -> dict[str, dict[str, np.ndarray]]:
        """Every covered table's columns of one solve ``solved`` (:func:`~pp_islanded.
        results.solved_ppc`), one value per row."""
        cols = self.step_values(net, steps_of_solved(solved))
        return {t: {c: a[:, 0] for c, a in v.items()} for t, v in cols.items()}

    def step_values(
        self, net: pandapowerNet, st: Steps, want: dict[str, set | None] | None = None
    ) -> dict[str, dict[str, np.ndarray]]:
        """The columns (rows x S) of the covered tables of the steps ``st``: those of
        ``want`` ({table: columns, None: all of it}; None: every table) and the tables
        they are computed from (:func:`tables_for`)."""
        need = tables_for(want)
        out: dict[str, dict[str, np.ndarray]] = {}
        if need & set(BRANCH_TABLES):
            self._branches(net, st, need, out)
        for element in ("load", "sgen", "storage"):
            if f"res_{element}" in need and nonempty(net, element):
                self._pq(net, st, element, out)
        for element in self.gen_ppc:
            if f"res_{element}" in need:
                self._gens(net, st, element, out)
        if "res_shunt" in need and nonempty(net, "shunt"):
            self._shunt(net, st, out)
        if "res_bus" in need:
            self._bus(st, out, wants(want, "res_bus", {"p_mw", "q_mvar"}))
        if "res_droop" in need:
            out["res_droop"] = droop_columns(net, st, self.droop_pos)
        if "res_island" in need:
            if wants(want, "res_island", set(RES_ISLAND_COLUMNS) - {"f_hz"}):
                out["res_island"] = solved_island_columns(net, st, out)
            else:  # only the frequencies: the solved state's
                out["res_island"] = {"f_hz": st.f}
        return out

    def _branches(self, net, st: Steps, need: set[str], out: dict) -> None:
        """The branch tables of ``need`` (res_switch after res_line and res_trafo)."""
        i_ft, s_ft = self._flows(st)
        if "res_line" in need and "line" in self.ranges:
            self._line(net, st, i_ft, out)
        if "res_trafo" in need and "trafo" in self.ranges:
            self._trafo(net, st, i_ft, s_ft, out)
        if "res_trafo3w" in need and "trafo3w" in self.ranges:
            self._trafo3w(net, st, i_ft, s_ft, out)
        if "res_impedance" in need and "impedance" in self.ranges:
            self._impedance(st, i_ft, out)
        if "res_switch" in need and nonempty(net, "switch"):
            self._switch(net, st, i_ft, out)

    def _bus(self, st: Steps, out: dict, powers: bool) -> None:
        vm, va = self._bus_v(st, self.bus_ppc)
        vm[self.bus_oos] = np.nan
        va[self.bus_oos] = np.nan
        cols = {"vm_pu": vm, "va_degree": va}
        if powers:
            n = len(self.bus_pos)
            p_bus, q_bus = self._bus_sums(out, st.vm.shape[1])
            p_bus -= group_sum(self.unit_pos, st.p_mw, n)
            q_bus -= group_sum(self.unit_pos, st.q_mvar, n)
            cols["p_mw"], cols["q_mvar"] = p_bus, q_bus
        out["res_bus"] = cols

    def _bus_sums(self, out: dict, S: int) -> tuple[np.ndarray, np.ndarray]:
        n = len(self.bus_pos)
        p, q = np.zeros((n, S)), np.zeros((n, S))
        for element, sign in BUS_SUMS:
            pos = self.element_pos.get(element)
            if pos is None:
                continue
            res = out[f"res_{element}"]
            p += group_sum(pos, sign * _finite(res["p_mw"]), n)
            q += group_sum(pos, sign * _finite(res["q_mvar"]), n)
        return p, q

    # ------------------------------------------------------------------ tables
    def matches(self, net, values: dict) -> bool:
        """True where ``values`` hold exactly the columns, dtypes and values (1e-10, NaNs
        alike) of the net's result tables; remembers their index and columns."""
        self.tables = {}
        for name, cols in values.items():
            df = net.get(name)
            if not isinstance(df, pd.DataFrame) or list(df.columns) != list(cols):
                return False
            for c, v in cols.items():
                have = df[c].to_numpy()
                if have.dtype != np.asarray(v).dtype or have.shape != np.shape(v):
                    return False
                if have.dtype.kind == "f":
                    if not np.allclose(have, v, rtol=0, atol=1e-10, equal_nan=True):
                        return False
                elif not np.array_equal(have, v):
                    return False
            self.tables[name] = (df.index, df.columns)
        return True

    def write(self, net, values: dict) -> None:
        """Put the tables into the net: one 2-D block per dtype, the cold index/columns."""
        for name, cols in values.items():
            index, columns = self.tables[name]
            arrays = list(cols.values())
            if all(a.dtype == np.float64 for a in arrays):
                block = np.empty((len(index), len(arrays)))
                for j, a in enumerate(arrays):
                    block[:, j] = a
                net[name] = pd.DataFrame(block, index=index, columns=columns, copy=False)
            else:
                old = net.get(name)
                new = None
                if isinstance(old, pd.DataFrame) and old.columns.equals(columns):
                    new = _refill(old, cols) if old.index.equals(index) else None
                net[name] = new if new is not None else frame_of_arrays(arrays, columns, index)


def _refill(old: pd.DataFrame, cols: dict) -> pd.DataFrame | None:
    """A copy of ``old`` (fresh arrays, its blocks' layout) holding ``cols`` (None where a
    block is not a numpy array of the column's dtype)."""
    try:
        new = old.copy()
        names = new.columns
        for blk in new._mgr.blocks:
            values = blk.values
            if not isinstance(values, np.ndarray) or values.ndim != 2:
                return None
            for row, loc in enumerate(np.arange(len(names))[blk.mgr_locs.indexer]):
                src = cols[names[loc]]
                if src.dtype != values.dtype:
                    return None
                values[row] = src
        return new
    except (AttributeError, TypeError, KeyError, ValueError):  # pragma: no cover
        return None


def setup_writer(net: pandapowerNet, solved: Solved) -> FastWriter | None:
    """A :class:`FastWriter` for the net just written cold from ``solved`` where it
    reproduces every table that write left (else None: the recycle path keeps the cold
    writer)."""
    if uncovered(net) or pd.options.mode.copy_on_write is True:
        return None
    writer = FastWriter(net, solved.model)
    try:
        values = writer.values(net, solved)
    except (KeyError, IndexError, ValueError, AttributeError, TypeError):
        return None
    return writer if writer.matches(net, values) else None


def write_fast(net, writer: FastWriter, solved, sol) -> None:
    """Write every result table of a recycled solve with ``writer`` (see the module
    docstring), ``net._ppc``, ``res_droop_history`` and ``net.converged``."""
    values = writer.values(net, solved)
    net["_ppc"] = solved.ppc
    writer.write(net, values)
    net["res_droop_history"] = sol.history
    net["converged"] = True
