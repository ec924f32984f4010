"""The recycle path's result writer: every ``res_*`` table from the solution, vectorised.

A recycled solve (:mod:`pp_islanded.engine.cache`: only injections and set-points changed) keeps
the net's index, topology and element parameters, so its result tables keep their index,
columns and dtypes. :class:`FastWriter` computes every column of every table a cold
:func:`~pp_islanded.results.write_results` writes with pandapower's own formulas (its
``_extract_results``: lines, trafos, 3-winding trafos, impedances, switches, loads, sgens,
storages, gens, ext_grids, shunts) from the same result ppc, plus ``res_droop`` and
``res_island`` (:func:`~pp_islanded.droop_results.droop_and_island_columns`), and puts each table
back as one numpy block per dtype, with the same index and columns: no ``init_results``, no
``.loc`` writes, no per-column Series. Each table gets fresh arrays (a view a caller kept
of an earlier step's column is never overwritten).

A writer is only used where it reproduces what the cold write left (:meth:`FastWriter.matches`
compares every column of every table, 1e-10, NaNs alike, dtypes exact, right after the
cold solve); a net with an element it does not cover (ward, xward, motor, asymmetric
elements, dcline, svc, tcsc, ssc, vsc, DC buses, a shunt step table, line temperature,
sgens with ``enforce_q_lims``) or whose tables differ keeps the cold writer.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from pandapower.pypower.idx_brch import F_BUS, PF, PT, QF, QT, T_BUS
from pandapower.pypower.idx_bus import BASE_KV, VA, VM
from pandapower.pypower.idx_gen import PG, QG

from pp_islanded.droop_results import droop_and_island_columns, droop_index_of
from pp_islanded.results import BUS_ELEMENTS, load_draws, shunt_q_at_f
from pp_islanded.solution import frame_of_arrays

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
_BUS_SUMS = tuple((t, sign) for t, sign in BUS_ELEMENTS if t in COVERED)
_SQRT3 = np.sqrt(3)


def _finite(x: np.ndarray) -> np.ndarray:
    """``np.nan_to_num(x)`` (``x`` itself where it is all finite: the usual case)."""
    return x if np.isfinite(x).all() else np.nan_to_num(x)


def _nonempty(net, table: str) -> bool:
    df = net.get(table)
    return isinstance(df, pd.DataFrame) and len(df) > 0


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


def uncovered(net) -> list[str]:
    """Non-empty element tables with a ``res_*`` table the writer does not compute."""
    out = []
    for key in net.keys():
        if key.startswith("res_") and not key.startswith("res_droop_history"):
            element = key[4:]
            if element not in COVERED and _nonempty(net, element):
                out.append(element)
    opt = net["_options"]
    if opt.get("consider_line_temperature") or opt.get("tdpf") or not opt.get("ac", True):
        out.append("_options")
    if opt.get("enforce_q_lims") and _nonempty(net, "sgen"):
        out.append("sgen (enforce_q_lims)")
    if opt.get("enforce_p_lims") and _nonempty(net, "sgen"):
        out.append("sgen (enforce_p_lims)")
    for element in ("load", "sgen", "storage"):
        if f"{element}_controllable" in net["_is_elements"]:
            out.append(f"{element}_controllable")
    sh = net.get("shunt")
    if _nonempty(net, "shunt") and "step_dependency_table" in sh and sh.step_dependency_table.any():
        out.append("shunt step table")
    return out


class FastWriter:
    """Static maps of one net and model topology (see the module docstring)."""

    def __init__(self, net, model):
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
            for t, _ in _BUS_SUMS
            if _nonempty(net, t)
        }
        self.gen_ppc = {}
        for element in ("gen", "ext_grid"):
            if _nonempty(net, element):
                on = np.asarray(self.is_el[element], dtype=bool)
                idx = net[element].index.to_numpy(np.int64)[on]
                self.gen_ppc[element] = (on, np.asarray(lookups[element])[idx])
        self.bb_switches = net.get("_impedance_bb_switches")
        self._line_static: tuple | None = None
        self.unit_pos = self.bus_pos.get_indexer(model.units.bus_pp)
        self.droop_pos = droop_index_of(net).get_indexer(model.units.index)
        self.tables: dict[str, tuple[pd.Index, pd.Index]] = {}

    # ------------------------------------------------------------------ branches
    def _flows(self, ppc) -> tuple[np.ndarray, np.ndarray]:
        br = ppc["branch"]
        idx = br[:, (F_BUS, T_BUS)].real.astype(np.int64)
        vm_ft = ppc["bus"][idx, VM] * ppc["bus"][idx, BASE_KV]
        s_ft = np.sqrt(br[:, (PF, PT)].real ** 2 + br[:, (QF, QT)].real ** 2)
        return s_ft / vm_ft / _SQRT3, s_ft

    def _two_ends(self, ppc, f: int, t: int) -> dict:
        br = ppc["branch"]
        pf, qf = br[f:t, PF].real, br[f:t, QF].real
        pt, qt = br[f:t, PT].real, br[f:t, QT].real
        return {"pf": pf, "qf": qf, "pt": pt, "qt": qt, "pl": pf + pt, "ql": qf + qt}

    def _bus_v(self, ppc, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return ppc["bus"][rows, VM].real, ppc["bus"][rows, VA].real

    def _line(self, net, ppc, i_ft, out: dict) -> None:
        f, t = self.ranges["line"]
        e = self._two_ends(ppc, f, t)
        with np.errstate(invalid="ignore"):
            i_ka = np.max(i_ft[f:t], axis=1)
        if self._line_static is None:  # parameters and buses: fixed while recycling
            line = net.line
            i_max = line.max_i_ka.to_numpy(float) * line.df.to_numpy(float)
            self._line_static = (
                i_max * line.parallel.to_numpy(float),
                ppc["branch"][f:t, F_BUS].real.astype(np.int64),
                ppc["branch"][f:t, T_BUS].real.astype(np.int64),
            )
        i_max, fb, tb = self._line_static
        loading = np.full_like(i_ka, np.inf, dtype=np.float64)
        np.divide(i_ka, i_max, where=i_max != 0, out=loading, dtype=np.float64)
        out["res_line"] = {
            **_end_columns(e, i_ft[f:t], "from", "to"),
            "i_ka": i_ka,
            **_voltage_columns(self._bus_v(ppc, fb), self._bus_v(ppc, tb), "from", "to"),
            "loading_percent": loading * 100,
        }

    def _trafo(self, net, ppc, i_ft, s_ft, out: dict) -> None:
        f, t = self.ranges["trafo"]
        e = self._two_ends(ppc, f, t)
        tr = net.trafo
        sn = tr.sn_mva.to_numpy(float)[:, None]
        if self.options["trafo_loading"] == "current":
            vns = np.vstack([tr.vn_hv_kv.to_numpy(float), tr.vn_lv_kv.to_numpy(float)]).T
            with np.errstate(invalid="ignore"):
                ld = np.max(i_ft[f:t] * vns * _SQRT3 / sn * 100.0, axis=1)
        else:
            ld = np.max(s_ft[f:t] / sn * 100.0, axis=1)
        loading = ld / tr.parallel.to_numpy(float) / tr.df.to_numpy(float)
        hv = ppc["branch"][f:t, F_BUS].real.astype(np.int64)
        lv = ppc["branch"][f:t, T_BUS].real.astype(np.int64)
        out["res_trafo"] = {
            **_end_columns(e, i_ft[f:t], "hv", "lv"),
            **_voltage_columns(self._bus_v(ppc, hv), self._bus_v(ppc, lv), "hv", "lv"),
            "loading_percent": loading,
        }

    def _trafo3w(self, net, ppc, i_ft, s_ft, out: dict) -> None:
        f, t = self.ranges["trafo3w"]
        hv, mv = int(f + (t - f) / 3), int(f + 2 * (t - f) / 3)
        br = ppc["branch"]
        p = (br[f:hv, PF].real, br[hv:mv, PT].real, br[mv:t, PT].real)
        q = (br[f:hv, QF].real, br[hv:mv, QT].real, br[mv:t, QT].real)
        i = (i_ft[f:hv, 0], i_ft[hv:mv, 1], i_ft[mv:t, 1])
        t3 = net.trafo3w
        if self.options["trafo_loading"] == "current":
            ld = [
                i[k] * t3[f"vn_{s}_kv"].to_numpy(float) * _SQRT3 / t3[f"sn_{s}_mva"].to_numpy(float)
                for k, s in enumerate(("hv", "mv", "lv"))
            ]
            ld = [x * 100 for x in ld]
        else:
            s3 = (s_ft[f:hv, 0], s_ft[hv:mv, 1], s_ft[mv:t, 1])
            ld = [
                s3[k] / t3[f"sn_{s}_mva"].to_numpy(float) * 100.0
                for k, s in enumerate(("hv", "mv", "lv"))
            ]
        with np.errstate(invalid="ignore"):
            loading = np.max(np.vstack(ld), axis=0)
        buses = (
            br[f:hv, F_BUS].real.astype(np.int64),
            br[hv:mv, T_BUS].real.astype(np.int64),
            br[mv:t, T_BUS].real.astype(np.int64),
        )
        aux = br[f:hv, T_BUS].real.astype(np.int64)
        cols = {}
        for k, s in enumerate(("hv", "mv", "lv")):
            cols[f"p_{s}_mw"] = p[k]
            cols[f"q_{s}_mvar"] = q[k]
        cols["pl_mw"] = p[0] + p[1] + p[2]
        cols["ql_mvar"] = q[0] + q[1] + q[2]
        for k, s in enumerate(("hv", "mv", "lv")):
            cols[f"i_{s}_ka"] = i[k]
        for k, s in enumerate(("hv", "mv", "lv")):
            cols[f"vm_{s}_pu"], cols[f"va_{s}_degree"] = self._bus_v(ppc, buses[k])
        vm_aux, va_aux = self._bus_v(ppc, aux)
        cols["va_internal_degree"] = va_aux
        cols["vm_internal_pu"] = vm_aux
        cols["loading_percent"] = loading
        out["res_trafo3w"] = cols

    def _impedance(self, ppc, i_ft, out: dict) -> None:
        f, t = self.ranges["impedance"]
        e = self._two_ends(ppc, f, t)
        out["res_impedance"] = _end_columns(e, i_ft[f:t], "from", "to")

    def _switch(self, net, ppc, i_ft, out: dict) -> None:
        sw = net.switch
        n = len(sw)
        cols = {c: np.full(n, np.nan) for c in net.res_switch.columns}
        if "switch" in self.ranges and self.bb_switches is not None:
            f, t = self.ranges["switch"]
            rows = np.asarray(self.bb_switches, dtype=bool)
            e = self._two_ends(ppc, f, t)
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
            cols["loading_percent"] = cols["i_ka"] / sw.in_ka.to_numpy(float) * 100
        out["res_switch"] = cols

    # ------------------------------------------------------------------ injections
    def _pq(self, net, ppc, out: dict) -> None:
        for element in ("load", "sgen", "storage"):
            if not _nonempty(net, element):
                continue
            df = net[element]
            scale = df.scaling.to_numpy(float) * self.is_el[element]
            p0, q0 = df.p_mw.to_numpy(float) * scale, df.q_mvar.to_numpy(float) * scale
            if element == "load" and self.options["voltage_depend_loads"]:
                vm = ppc["bus"][self.lookup[df.bus.to_numpy(np.int64)], VM].real
                cz_p = df.const_z_p_percent.to_numpy(float) / 100.0
                ci_p = df.const_i_p_percent.to_numpy(float) / 100.0
                cz_q = df.const_z_q_percent.to_numpy(float) / 100.0
                ci_q = df.const_i_q_percent.to_numpy(float) / 100.0
                p = p0 * (1.0 - (cz_p + ci_p)) + p0 * (ci_p * vm + cz_p * vm**2)
                q = q0 * (1.0 - (cz_q + ci_q)) + q0 * (ci_q * vm + cz_q * vm**2)
            else:
                p, q = p0, q0
            out[f"res_{element}"] = {"p_mw": p, "q_mvar": q}

    def _gens(self, net, ppc, out: dict) -> None:
        gen = ppc["gen"]
        for element, (on, rows) in self.gen_ppc.items():
            n = len(on)
            p, q = np.zeros(n), np.zeros(n)
            p[on] = gen[rows, PG].real
            q[on] = gen[rows, QG].real
            if element == "ext_grid" and not on.any():  # pandapower leaves them NaN
                p[:], q[:] = np.nan, np.nan
            cols = {"p_mw": p, "q_mvar": q}
            if element == "gen":
                b = self.lookup[net.gen.bus.to_numpy(np.int64)[on]]
                vm, va = np.zeros(n), np.zeros(n)
                vm[on], va[on] = self._bus_v(ppc, b)
                cols["va_degree"], cols["vm_pu"] = va, vm
            out[f"res_{element}"] = cols

    def _shunt(self, net, model, ppc, f_island, out: dict) -> None:
        s = net.shunt
        sidx = self.lookup[s.bus.to_numpy(np.int64)]
        u = np.nan_to_num(ppc["bus"][sidx, VM].real)
        v_ratio = (ppc["bus"][sidx, BASE_KV].real / s.vn_kv.to_numpy(float)) ** 2
        k0 = self.is_el["shunt"] * v_ratio * s.step.to_numpy(float)
        p = u**2 * s.p_mw.to_numpy(float) * k0
        q_nom = u**2 * s.q_mvar.to_numpy(float) * k0
        out["res_shunt"] = {
            "p_mw": p,
            "q_mvar": shunt_q_at_f(model, sidx, q_nom, f_island),
            "vm_pu": u,
        }

    # ------------------------------------------------------------------ all tables
    def values(self, net, solved, sol) -> dict[str, dict[str, np.ndarray]]:
        """Every covered table's columns from ``solved`` (:func:`~pp_islanded.results.
        solved_ppc` of the solution ``sol``)."""
        ppc = solved.ppc
        model = solved.model
        out: dict[str, dict[str, np.ndarray]] = {}
        vm, va = self._bus_v(ppc, self.bus_ppc)
        vm, va = vm.copy(), va.copy()
        vm[self.bus_oos] = np.nan
        va[self.bus_oos] = np.nan
        i_ft, s_ft = self._flows(ppc)
        if "line" in self.ranges:
            self._line(net, ppc, i_ft, out)
        if "trafo" in self.ranges:
            self._trafo(net, ppc, i_ft, s_ft, out)
        if "trafo3w" in self.ranges:
            self._trafo3w(net, ppc, i_ft, s_ft, out)
        if "impedance" in self.ranges:
            self._impedance(ppc, i_ft, out)
        if _nonempty(net, "switch"):
            self._switch(net, ppc, i_ft, out)
        self._pq(net, ppc, out)
        self._gens(net, ppc, out)
        if _nonempty(net, "shunt"):
            self._shunt(net, model, ppc, solved.f, out)
        solved_load_draws(model, solved, out.get("res_load"))
        p_bus, q_bus = self._bus_sums(out)
        n = len(p_bus)
        p_bus -= np.bincount(solved.unit_pos, weights=solved.p_mw, minlength=n)
        q_bus -= np.bincount(solved.unit_pos, weights=solved.q_mvar, minlength=n)
        out["res_bus"] = {"vm_pu": vm, "va_degree": va, "p_mw": p_bus, "q_mvar": q_bus}
        out["res_droop"], out["res_island"] = droop_and_island_columns(
            net, solved, sol, out, self.droop_pos
        )
        return out

    def _bus_sums(self, out: dict) -> tuple[np.ndarray, np.ndarray]:
        n = len(self.bus_pos)
        p, q = np.zeros(n), np.zeros(n)
        for element, sign in _BUS_SUMS:
            pos = self.element_pos.get(element)
            if pos is None:
                continue
            res = out[f"res_{element}"]
            p += np.bincount(pos, weights=sign * _finite(res["p_mw"]), minlength=n)
            q += np.bincount(pos, weights=sign * _finite(res["q_mvar"]), minlength=n)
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


def solved_load_draws(model, solved, res_load: dict | None) -> None:
    """What dependent and series R-L loads draw (results.write_results' override), then
    unsupplied loads draw 0 (``fillna``), in place of ``res_load``'s columns."""
    if res_load is None:
        return
    for rows, draw in load_draws(model, solved.V, solved.f):
        res_load["p_mw"] = res_load["p_mw"].copy()
        res_load["q_mvar"] = res_load["q_mvar"].copy()
        res_load["p_mw"][rows] = draw.real
        res_load["q_mvar"][rows] = draw.imag
    for c in ("p_mw", "q_mvar"):
        res_load[c] = np.where(np.isnan(res_load[c]), 0.0, res_load[c])


def setup_writer(net, solved, sol) -> FastWriter | None:
    """A :class:`FastWriter` for the net just written cold from ``sol`` where it reproduces
    every table that write left (else None: the recycle path keeps the cold writer)."""
    if uncovered(net) or pd.options.mode.copy_on_write is True:
        return None
    writer = FastWriter(net, solved.model)
    try:
        values = writer.values(net, solved, sol)
    except (KeyError, IndexError, ValueError, AttributeError, TypeError):
        return None
    return writer if writer.matches(net, values) else None


def write_fast(net, writer: FastWriter, solved, sol) -> None:
    """Write every result table of a recycled solve with ``writer`` (see the module
    docstring), ``net._ppc``, ``res_droop_history`` and ``net.converged``."""
    values = writer.values(net, solved, sol)
    net["_ppc"] = solved.ppc
    writer.write(net, values)
    net["res_droop_history"] = sol.history
    net["converged"] = True
