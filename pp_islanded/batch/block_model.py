"""The vectorised residual of the block path: many steps of one island model at once.

Arrays carry a trailing step axis: |V| and angle (n_bus x S), f (n_island x S). For a
chunk of S steps :class:`BlockModel` gives the injections of every step (loads' ZIP shares
from the profiles' p, q and scaling, the droop set-points), the bus mismatch of all steps
(branch admittances at each step's island frequency by the laws of
:meth:`pp_islanded.model.Network.branch_admittances`, bus currents through the branch
incidence, bus shunts, ZIP loads, the units' laws and limit rule of
:class:`pp_islanded.model.Units` at ``tol = 0``, isochronous and voltage-holding units and
secondary control through their held unknowns; ext_grids and PV gens through theirs, in
:class:`~pp_islanded.batch.block.BlockSolver`). What is not covered:
:func:`unsupported`; the logged columns:
:mod:`pp_islanded.batch.block_results`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix

from pp_islanded.batch import block_kernel
from pp_islanded.model import DroopState

#: Injection tables and their sign on pandapower's PD/QD (consumption positive).
PQ_SIGN = {"load": 1.0, "sgen": -1.0, "storage": 1.0}


def unsupported(model, options: dict) -> str | None:
    """Why the block residual does not model ``model`` (None: it does).

    Not covered: a net without droop units, an island without a droop unit or a slack,
    ``enforce_q_lims``. Isochronous (mp = 0) and voltage-holding (nq = 0) units, secondary
    control, ext_grids and PV gens are: their P, Q and signals are the unknowns of held
    slots (:mod:`pp_islanded.newton.unknowns`).
    """
    units, top = model.units, model.topology
    count = np.bincount(units.island, minlength=model.n_island)
    checks = {
        "no droop unit": len(units.bus) == 0,
        "an island without a droop unit": bool(np.any((count == 0) & ~top.grid)),
        "enforce_q_lims": bool(options.get("enforce_q_lims", False)),
    }
    return ", ".join(key for key, on in checks.items() if on) or None


@dataclass
class Chunk:
    """Injections of S steps: ZIP loads per bus [pu, generator sign], set-points and the
    dependent loads' nominal draws (loads x S); with the held unknowns of an iterate (see
    :meth:`BlockModel.droop`): the P of isochronous and the Q of voltage-holding units
    [pu] (units x S, NaN where not held), the secondary signals [pu] (islands x S) and the
    states those units keep (units x S, int8; 0 for the others)."""

    s_const: np.ndarray
    s_i: np.ndarray | None
    s_z: np.ndarray | None
    p_ref: np.ndarray
    q_ref: np.ndarray
    f_ref: np.ndarray
    vm_ref: np.ndarray
    dep_p0: np.ndarray | None = None  # the dependent loads' p0, q0 [pu] (None: the model's)
    dep_q0: np.ndarray | None = None
    rl_z: np.ndarray | None = None  # the R-L shares' impedances [pu] (None: the model's)
    p_fix: np.ndarray | None = None  # the held unknowns (None: none held)
    q_fix: np.ndarray | None = None
    sig: np.ndarray | None = None
    p_state: np.ndarray | None = None
    q_state: np.ndarray | None = None

    def take(self, cols: np.ndarray) -> Chunk:
        """The steps ``cols`` (positions) of this chunk."""

        def t(a):
            return None if a is None else a[:, cols]

        return Chunk(*(t(a) for a in self.__dict__.values()))


class BlockModel:
    """The residual of many steps of ``model`` (the cached model of the working net).

    Args:
        model: the :class:`~pp_islanded.model.IslandModel` of the reference step.
        net: the working net, holding the reference step's injections and set-points.
        private: the net's private build keys (``_is_elements``, ``_pd2ppc_lookups``).
        targets: the profiles (:class:`~pp_islanded.batch.profiles.ProfileTarget`).
        fast: the step solver's :class:`~pp_islanded.batch.fast.FastPath` (column maps).
    """

    def __init__(self, model, net, private, targets, fast, numba: bool = True, series_rl=False):
        self.model = model
        self.fast = fast
        self.targets = list(targets)
        self.base = model.base_mva
        self.series_rl = bool(series_rl)  # load_z_model="series_rl"
        self.nb, self.ni = model.n_bus, model.n_island
        self._network(model)
        self._units(model, net)
        self._injections(model, net, private)
        self.kernel = bool(numba) and block_kernel.AVAILABLE and not len(self.tm)
        if self.kernel:
            self.law = model.network.growth_flags

    # ------------------------------------------------------------------ setup
    def _network(self, model) -> None:
        net_, br = model.network, model.network.branches
        nb, nbr = self.nb, len(br.f_bus)
        self.f_nom = net_.f_nom
        self.br = br
        self.nbr = nbr
        self.br_island = net_.branch_island

        self.tm = np.flatnonzero(br.t_model)
        tap = br.tap
        self.tap2 = ((tap * np.conj(tap)).real)[:, None]
        self.ctap = np.conj(tap)[:, None]
        self.tap_abs, self.tap_ang = np.abs(tap), np.angle(tap)
        cols = np.arange(nbr)
        self.Af = csr_matrix((np.ones(nbr), (br.f_bus, cols)), shape=(nb, nbr))
        self.At = csr_matrix((np.ones(nbr), (br.t_bus, cols)), shape=(nb, nbr))
        self.bus_island = net_.bus_island

    def _units(self, model, net) -> None:
        u = model.units
        self.u = u
        self.limited = bool(u.limits.any)
        # slots held by units or secondary control (their unknowns ride in the chunk)
        self.holds = bool(u.has_iso or u.has_vfix or model.secondary.any)
        self._steps_model = None  # (set-points, model) of the last chunk seen
        self.C = u.C.tocsr()
        # per droop row position: the unit it is (-1: out of service)
        n_rows = len(net.droop) if "droop" in net else 0
        self.unit_of_row = np.full(n_rows, -1, dtype=np.int64)
        self.unit_of_row[self.fast.writer.droop_pos] = np.arange(len(u.bus))

    def _injections(self, model, net, private) -> None:
        """Linear maps from the profiled p, q and scaling to the loads' ZIP shares."""
        loads = model.loads
        self.loads, self.dep_load, self.rl_load = loads, loads.dep_load, loads.rl_load
        self.uncovered: str | None = None  # what the block cannot model after all
        self.rl_cz = tuple(
            net.load[c].to_numpy(np.float64)[self.rl_load] / 100.0
            for c in ("const_z_p_percent", "const_z_q_percent")
        )
        self.s0 = (loads.s_const[:, None], loads.s_i[:, None], loads.s_z[:, None])
        self.zip = bool(np.any(loads.s_i) or np.any(loads.s_z))
        lookup = np.asarray(private["_pd2ppc_lookups"]["bus"])
        vdl = bool(net["_options"]["voltage_depend_loads"])
        self.inj = {}
        for table in {t.table for t in self.targets if t.table in PQ_SIGN}:
            df = net[table]
            active = np.asarray(private["_is_elements"][table], dtype=bool)
            bus = lookup[df.bus.to_numpy(np.int64)]
            ok = active & (bus < self.nb)
            if table == "load":  # dependent loads follow their own law (Loads.dependent_loads)
                ok[self.dep_load] = False
            pos = np.flatnonzero(ok)
            b = bus[ok]
            n = len(df)

            def inc(values, b=b, pos=pos, n=n):
                return csr_matrix((values, (b, pos)), shape=(self.nb, n))

            sign = PQ_SIGN[table]
            maps = {"const": [-sign * np.ones(len(pos)), -sign * np.ones(len(pos))]}
            if table == "load" and vdl:
                maps = self._load_maps(df, ok, pos)
            base = {c: df[c].to_numpy(np.float64).copy() for c in ("p_mw", "q_mvar", "scaling")}
            self.inj[table] = {
                "base": base,
                "maps": {
                    k: (inc(v[0]) / self.base, inc(v[1]) / self.base) for k, v in maps.items()
                },
            }
        self.set_base = {
            "p_ref_mw": (self.u.p_ref, self.base),
            "q_ref_mvar": (self.u.q_ref, self.base),
            "f_ref_hz": (self.u.f_ref, 1.0),
            "vm_ref_pu": (self.u.vm_ref, 1.0),
        }

    def _load_maps(self, df, ok: np.ndarray, pos: np.ndarray) -> dict:
        """The maps of the loads at ``pos`` (rows ``ok`` of ``df``) to the ZIP shares; the
        Z share of a series R-L load goes to its own law (the chunk's ``rl_z``)."""
        share = {
            c: df[c].to_numpy(np.float64)[ok] / 100.0
            for c in ("const_i_p_percent", "const_z_p_percent", "const_i_q_percent",
                      "const_z_q_percent")
        }  # fmt: skip
        ci_p, cz_p = share["const_i_p_percent"], share["const_z_p_percent"]
        ci_q, cz_q = share["const_i_q_percent"], share["const_z_q_percent"]
        rl = np.isin(pos, self.rl_load)
        if self.series_rl and np.any(((cz_p != 0) | (cz_q != 0)) & ~rl):
            self.uncovered = "series R-L loads without an impedance share at the first step"
        if np.any(ci_p) or np.any(cz_p) or np.any(ci_q) or np.any(cz_q):
            self.zip = True
        return {
            "const": [-1.0 + ci_p + cz_p, -1.0 + ci_q + cz_q],
            "i": [-ci_p, -ci_q],
            "z": [np.where(rl, 0.0, -cz_p), np.where(rl, 0.0, -cz_q)],
        }

    # ------------------------------------------------------------------ injections
    def chunk(self, values: list[np.ndarray]) -> Chunk:
        """The injections of S steps; ``values``: one (S x elements) array per target."""
        S = values[0].shape[0] if values else 0
        cols: dict[tuple, np.ndarray] = {}
        for t, v in zip(self.targets, values, strict=True):
            cols[t.table, t.column] = (t, v)
        s = [a.copy() if a is not None else None for a in self.s0]
        s = [np.repeat(a, S, axis=1) for a in s]
        dep: list[np.ndarray] = []  # the dependent loads' p0, q0 where a load profile moves them
        rl_z = None  # the R-L shares' impedances where a load profile moves them
        for table, spec in self.inj.items():
            base = spec["base"]
            new = {}
            for c in ("p_mw", "q_mvar", "scaling"):
                arr = np.repeat(base[c][:, None], S, axis=1)
                if (table, c) in cols:
                    t, v = cols[table, c]
                    arr[t.rows] = v.T
                new[c] = arr
            if table == "load" and len(self.dep_load):
                scale = new["scaling"][self.dep_load] / self.base
                dep = [new["p_mw"][self.dep_load] * scale, new["q_mvar"][self.dep_load] * scale]
            if table == "load" and len(self.rl_load):
                rl_z = self._rl_impedances(new)
            du = new["p_mw"] * new["scaling"] - (base["p_mw"] * base["scaling"])[:, None]
            dw = new["q_mvar"] * new["scaling"] - (base["q_mvar"] * base["scaling"])[:, None]
            for k, (mp_, mq_) in spec["maps"].items():
                j = {"const": 0, "i": 1, "z": 2}[k]
                s[j] = s[j] + (mp_ @ du) + 1j * (mq_ @ dw)
        sp = []
        for c, (ref, scale) in self.set_base.items():
            arr = np.repeat(ref[:, None], S, axis=1)
            if ("droop", c) in cols:
                t, v = cols["droop", c]
                unit = self.unit_of_row[t.rows]
                on = unit >= 0
                arr[unit[on]] = v.T[on] / scale
            sp.append(arr)
        zi = s[1] if self.zip else None
        zz = s[2] if self.zip else None
        return Chunk(s[0], zi, zz, *sp, *(dep or (None, None)), rl_z)

    def _rl_impedances(self, new: dict) -> np.ndarray:
        """The series R-L shares' impedances R + jX = 1 / conj(S_z) [pu at f_nom] (R-L
        loads x S) of the steps' load p, q and scaling (``new``), as the model's
        ``rl_z``; infinite where a step's share is 0 (it then draws nothing)."""
        rows, (cz_p, cz_q) = self.rl_load, self.rl_cz
        p0 = new["p_mw"][rows] * new["scaling"][rows] / self.base
        q0 = new["q_mvar"][rows] * new["scaling"][rows] / self.base
        s_z = p0 * cz_p[:, None] + 1j * q0 * cz_q[:, None]  # as the model's build_loads
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(s_z != 0, 1.0 / np.conj(s_z), np.inf)

    def lossless_infeasible(self, ch: Chunk) -> np.ndarray:
        """Steps whose lossless demand (loads at 1 pu) lies outside an island's
        [sum p_lo, sum p_hi] (``runpp_droop`` refuses them before iterating)."""
        S = ch.s_const.shape[1]
        if not self.limited:
            return np.zeros(S, dtype=bool)
        s1 = self._load_injection(np.ones(ch.s_const.shape), None, ch)
        demand = -_island_sum(s1.real, self.bus_island, self.ni)
        top = self.model.topology
        if len(top.pv_bus):  # the PV gens' fixed P covers part of it
            demand -= np.bincount(top.pv_island, weights=top.pv_p, minlength=self.ni)[:, None]
        hi = np.bincount(self.u.island, weights=self.u.limits.p_hi, minlength=self.ni)
        lo = np.bincount(self.u.island, weights=self.u.limits.p_lo, minlength=self.ni)
        tol = 1e-12 * np.maximum(np.abs(demand), 1.0)
        bad = (demand - hi[:, None] > tol) | (demand - lo[:, None] < -tol)
        return (bad & ~top.grid[:, None]).any(axis=0)  # a slack balances grid islands

    # ------------------------------------------------------------------ residual
    def _load_injection(self, vm: np.ndarray, f: np.ndarray | None, ch: Chunk) -> np.ndarray:
        """The loads' injection [pu, generator sign] of the steps (n_bus x S): the model's
        :meth:`~pp_islanded.model.Loads.injection` with the chunk's shares and draws."""
        shares = (ch.s_const, ch.s_i, ch.s_z)
        return self.loads.injection(vm, f, shares, ch.dep_p0, ch.dep_q0, ch.rl_z)

    def pi_sections(self, f: np.ndarray) -> tuple:
        """The branches' pi sections at ``f`` [Hz] (n_island x S): (y_sf, y_st, sh_f, sh_t)
        [pu], (n_branch x S), the model's :meth:`~pp_islanded.model.Network.pi_sections`."""
        return self.model.network.pi_sections(f)

    def steps_model(self, ch: Chunk):
        """The model with the chunk's set-points and secondary signals (units x S): the
        laws of :class:`~pp_islanded.model.Units` evaluated for all steps at once."""
        points = (ch.p_ref, ch.q_ref, ch.f_ref, ch.vm_ref)
        cached = self._steps_model
        if cached is not None and all(a is b for a, b in zip(cached[0], points, strict=True)):
            model = cached[1]  # the same chunk's set-points: its model (iterations)
        else:
            model = self.model.with_set_points(
                p_ref=ch.p_ref, q_ref=ch.q_ref, f_ref=ch.f_ref, vm_ref=ch.vm_ref
            )
            self._steps_model = (points, model)
        if ch.sig is not None and model.secondary.any:
            model = model.with_secondary_signal(ch.sig)
        return model

    def unit_states(self, vm: np.ndarray, f: np.ndarray, ch: Chunk) -> tuple:
        """The units' laws and active set of the steps: (model, p_law, q_law,
        :class:`~pp_islanded.model.DroopState`). The limit rule of
        :meth:`~pp_islanded.model.Units.limit_droop` at ``tol = 0`` without states for the
        drooping units, the chunk's states for isochronous and voltage-holding units (state
        0: their held P / Q, ``ch.p_fix`` / ``ch.q_fix``)."""
        model = self.steps_model(ch)
        u = model.units
        p_law, q_law = u.droop_pq(vm, f, ch.p_fix, ch.q_fix)
        if not self.limited and not self.holds:  # every unit on its laws
            zero = np.zeros(p_law.shape, dtype=np.int8)
            return model, p_law, q_law, DroopState(p_law, q_law, zero, zero)
        if ch.p_state is None:
            return model, p_law, q_law, u.limit_droop(p_law, q_law)
        keep = (u.iso, u.vfix)
        return model, p_law, q_law, u.limit_droop(p_law, q_law, ch.p_state, ch.q_state, keep=keep)

    def droop(self, vm: np.ndarray, f: np.ndarray, ch: Chunk) -> tuple:
        """P, Q [pu] (units x S) of the units and their P-limit state (units x S): see
        :meth:`unit_states`."""
        st = self.unit_states(vm, f, ch)[3]
        return st.p, st.q, st.p_state

    def moved(self, vm: np.ndarray, f: np.ndarray, ch: Chunk, sec_hold: np.ndarray) -> tuple:
        """Steps whose held slots the limit rule moves at their solved state, and the next
        active set: (moved (S,), :class:`~pp_islanded.model.DroopState` of the rule from
        the steps' set at ``tol = 0``, islands held by secondary control then (islands x
        S)). ``sec_hold``: the islands held in the iterate (one set for the chunk)."""
        if not self.holds:  # no held slot to move
            return np.zeros(vm.shape[1], dtype=bool), None, np.zeros((len(sec_hold), 0), bool)
        model, p_law, q_law, cur = self.unit_states(vm, f, ch)
        u = model.units
        new = u.limit_droop(p_law, q_law, cur.p_state, cur.q_state)
        moved = ((new.p_state != cur.p_state) & u.iso[:, None]).any(axis=0)
        moved |= ((new.q_state != cur.q_state) & u.vfix[:, None]).any(axis=0)
        holding = np.zeros((len(sec_hold), len(moved)), dtype=bool)
        if model.secondary.any:
            holding = model.secondary_holding(new.p_state)
            moved |= (holding != sec_hold[:, None]).any(axis=0)
        return moved, new, holding

    def residual(self, vm, va, f, ch: Chunk, flows: bool = False) -> tuple:
        """Bus mismatch F [pu] (n_bus x S, complex) of the steps, P and Q of the units;
        with ``flows`` also the branch flows S_from, S_to [pu]."""
        if self.kernel:
            s_bus, *branch = self._kernel(vm, va, f, flows)
        else:
            E = np.exp(1j * va)
            V = vm * E
            y_sf, y_st, sh_f, sh_t = self.pi_sections(f)
            fb, tb = self.br.f_bus, self.br.t_bus
            vf, vt = V[fb], V[tb]
            # V_f / tap - V_t from the polar state: the rounded phasors would cancel
            d = va[fb] - self.tap_ang[:, None] - va[tb]
            m = vm[fb] / self.tap_abs[:, None]
            dv = E[tb] * ((m - vm[tb]) - 2.0 * m * np.sin(0.5 * d) ** 2 + 1j * m * np.sin(d))
            i_f = y_sf / self.ctap * dv + sh_f / self.tap2 * vf
            i_t = -y_st * dv + sh_t * vt
            y_sh = self.model.network.bus_shunts(f)
            s_bus = V * np.conj(self.Af @ i_f + self.At @ i_t + y_sh * V)
            branch = (vf * np.conj(i_f), vt * np.conj(i_t))
        s_load = self._load_injection(vm, f, ch)
        p, q, at_p = self.droop(vm, f, ch)
        F = s_bus - s_load - self.C @ (p + 1j * q)
        if flows:
            return F, p, q, at_p, tuple(branch)
        return F, p, q, at_p

    def _kernel(self, vm, va, f, flows: bool) -> tuple:
        br, n = self.br, self.model.network
        return block_kernel.bus_powers(
            np.ascontiguousarray(vm),
            np.ascontiguousarray(va),
            np.ascontiguousarray(f / self.f_nom),
            br.f_bus,
            br.t_bus,
            self.br_island,
            br.r,
            br.x,
            br.r_t,
            br.x_t,
            br.g_f,
            br.b_f,
            br.g_t,
            br.b_t,
            self.law,
            br.tap.astype(np.complex128),
            n.gs,
            n.bs_fixed,
            n.bs_cap,
            n.bs_ind,
            self.bus_island,
            flows,
        )

    def saturated(self, at_p: np.ndarray) -> np.ndarray:
        """Steps where every unit of an island sits at a P limit (infeasible)."""
        free = _island_sum((at_p == 0).astype(float), self.u.island, self.ni)
        return ((free == 0) & ~self.model.topology.grid[:, None]).any(axis=0)


def _island_sum(values: np.ndarray, group: np.ndarray, n: int) -> np.ndarray:
    """Sum of the rows of ``values`` (rows x S) per group (n x S)."""
    m = csr_matrix((np.ones(len(group)), (group, np.arange(len(group)))), shape=(n, len(group)))
    return np.asarray(m @ values)
