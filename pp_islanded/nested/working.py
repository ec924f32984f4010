"""The private working copy of the net that the nested method's inner power flows run on."""

from __future__ import annotations

import copy

import numpy as np
import pandapower as pp
from pandapower.auxiliary import LoadflowNotConverged, pandapowerNet
from pandapower.pypower.idx_brch import F_BUS, T_BUS
from pandapower.pypower.idx_bus import VA, VM

from pp_islanded.model import IslandModel
from pp_islanded.nested.scaling import FrequencyScaler, set_column
from pp_islanded.nested.zipload import DEP_MAX_PASSES, DEP_VM_TOL, ZipRewrite
from pp_islanded.virtual_impedance import (
    add_to_working_net,
    internal_bus_start,
    working_bus_to_ppci,
)

#: |V| [pu] a unit may move from the reference voltage of its law shunt before the shunt
#: (hence Y_bus) is re-taken (:meth:`WorkingNet._law_shunts`).
LAW_VREF_TOL = 0.005

#: pandapower ``_options`` passed through to every inner power flow.
_PASS_THROUGH = {
    "trafo3w_losses": "trafo3w_losses",
    "switch_rx_ratio": "switch_rx_ratio",
    "neglect_open_switch_branches": "neglect_open_switch_branches",
    "delta": "delta_q",
    "use_umfpack": "use_umfpack",
    "permc_spec": "permc_spec",
}


def element_islands(
    net: pandapowerNet, model: IslandModel, scaler: FrequencyScaler
) -> dict[str, np.ndarray]:
    """Island of each element the scaler rescales (-1: not energised).

    Branch elements take the island of their in-service ppci branch in the model (row i of a
    table is ppc branch ``start + i``; for trafo3w the hv-side branch); shunts and xwards
    that of their bus.
    """
    ranges = net["_pd2ppc_lookups"]["branch"]
    br_is = np.asarray(model.ppci["internal"]["branch_is"], dtype=bool)
    ppci_row = np.cumsum(br_is) - 1
    lk = np.asarray(model.topology.bus_lookup)[net.bus.index.values.astype(np.int64)]
    live = (lk >= 0) & (lk < model.n_bus)
    island_of_bus_row = np.where(live, model.topology.bus_island[np.where(live, lk, 0)], -1)
    out = {}
    for table in scaler.nominal:
        pos = scaler.element_bus[table]
        isl = np.where(pos >= 0, island_of_bus_row[np.clip(pos, 0, None)], -1)
        if table in ranges and table not in ("shunt", "xward"):
            rows = ranges[table][0] + np.arange(len(net[table]))
            on = br_is[rows]
            # (the working copy's extra rows, virtual impedances, take their bus's island)
            isl[np.flatnonzero(on)] = model.topology.branch_island[ppci_row[rows[on]]]
        out[table] = isl
    return out


def bus_rows(model: IslandModel, work: pandapowerNet) -> np.ndarray:
    """Row of the working copy's (reordered) ppc bus table for each model ppci bus.

    Through the bus lookups of the net's own buses (the same indices in both nets), of the
    auxiliary trafo3w / xward buses (element by element), of the internal buses behind
    virtual impedances (:func:`pp_islanded.virtual_impedance.add_to_working_net`) and
    through the end buses of the ppc branches of each element (the same rows of each
    element's range in both nets; the working copy may hold more impedances), which also
    covers the auxiliary buses of open line switches.
    """
    n = model.n_bus
    net = model.net
    rows = np.full(n, -1, dtype=np.int64)
    lk_m = np.asarray(model.topology.bus_lookup, dtype=np.int64)
    lk_w = np.asarray(work["_pd2ppc_lookups"]["bus"], dtype=np.int64)

    def take(idx_m: np.ndarray, idx_w: np.ndarray) -> None:
        m_i = lk_m[idx_m]
        ok = (m_i >= 0) & (m_i < n)
        rows[m_i[ok]] = lk_w[idx_w[ok]]

    pp_bus = net.bus.index.values.astype(np.int64)
    take(pp_bus, pp_bus)
    aux_w = work["_pd2ppc_lookups"].get("aux", {})
    for element, idx_m in net["_pd2ppc_lookups"].get("aux", {}).items():
        idx_w = aux_w.get(element)
        if idx_w is not None and len(idx_w) == len(idx_m):
            take(np.asarray(idx_m, dtype=np.int64), np.asarray(idx_w, dtype=np.int64))
    vi = model.units.virtual
    if vi is not None:
        rows[vi.bus] = lk_w[internal_bus_start(net) + np.arange(len(vi))]
    br_m = model.ppc["branch"]
    br_w = work["_ppc"]["branch"]
    ranges_w = work["_pd2ppc_lookups"]["branch"]
    for element, (f_m, t_m) in net["_pd2ppc_lookups"]["branch"].items():
        if element not in ranges_w:
            continue
        f_w, t_w = ranges_w[element]
        count = min(t_m - f_m, t_w - f_w)
        for col in (F_BUS, T_BUS):
            bm = br_m[f_m : f_m + count, col].real.astype(np.int64)
            bw = br_w[f_w : f_w + count, col].real.astype(np.int64)
            ok = (bm >= 0) & (bm < n)
            rows[bm[ok]] = bw[ok]
    if np.any(rows < 0):
        raise RuntimeError("internal error: a model bus has no counterpart in the working net")
    return rows


def inner_tolerance(options: dict, n_bus: int) -> float:
    """pandapower's ``tolerance_mva`` for the inner flows [MVA]: the user's, tightened so
    that the slack's P and Q (which carry the flow's mismatch summed over an island's
    buses) are accurate to 1 % of ``tol_p_mw`` / ``tol_q_mvar``; at least 1e-11."""
    tol = 0.01 * min(float(options["tol_p_mw"]), float(options["tol_q_mvar"])) / max(n_bus, 1)
    return max(min(float(options["tolerance_mva"]), tol), 1e-11)


def _has_fractions(load) -> bool:
    """Whether an in-service load of the table carries ZIP fractions."""
    cols = [c for c in load.columns if c.startswith(("const_z_", "const_i_"))]
    if not len(load) or not cols:
        return False
    on = load.in_service.values.astype(bool)
    return bool(np.any(load[cols].values.astype(float)[on] != 0))


def _zero_shunts(work, buses: np.ndarray, names: list[str]) -> np.ndarray:
    """New shunts of 0 MW / 0 MVAr at ``buses`` of the working copy (their values are set
    before each power flow); their positions in ``work.shunt``."""
    n = len(buses)
    idx = pp.create_shunts(
        work,
        buses,
        q_mvar=np.zeros(n),
        p_mw=np.zeros(n),
        vn_kv=work.bus.vn_kv.loc[buses].values,
        name=names,
    )
    return work.shunt.index.get_indexer(idx)


class WorkingNet:
    """The private copy of the net that the inner power flows run on."""

    def __init__(
        self,
        net: pandapowerNet,
        model: IslandModel,
        options: dict,
        slack_pp: np.ndarray,
        gvfix_u: np.ndarray | None = None,
    ):
        self.model = model
        work = copy.deepcopy(net)
        work.pop("user_pf_options", None)  # would overrule the options passed below
        # internal buses and impedances of virtual impedances, before the scaler captures
        # the nominal reactances (it rescales the impedances' xft_pu, xtf_pu with f)
        work_bus = add_to_working_net(work, model, float(net.sn_mva))
        self.scaler = FrequencyScaler(work, model.f_nom)
        self.rl_shunt_bus = np.unique(model.loads.rl_bus)  # model buses of the R-L shunts
        self.rl_shunts = self._series_rl_shunts(work, model, self.rl_shunt_bus)
        self.zip = ZipRewrite(work, model)
        # dependent loads (net.load_dependency): each carries its draw at the last voltages
        # and f as constant power (scaling 1, no ZIP fractions of its own; see run)
        self.dep_rows = model.loads.dep_load.copy()
        if len(self.dep_rows):
            for column in (
                "const_i_p_percent",
                "const_z_p_percent",
                "const_i_q_percent",
                "const_z_q_percent",
            ):
                if column in work.load:
                    set_column(work.load, column, self.dep_rows, np.zeros(len(self.dep_rows)))
            set_column(work.load, "scaling", self.dep_rows, np.ones(len(self.dep_rows)))
        self.vm_last = np.ones(model.n_bus)
        d_bus_pp = model.units.bus_pp.copy()
        if model.units.virtual is not None:  # units with a virtual impedance: at the internal bus
            d_bus_pp[model.units.virtual.unit] = work_bus[model.units.virtual.bus]
        nd = len(d_bus_pp)
        self.sgens = pp.create_sgens(
            work,
            d_bus_pp,
            p_mw=np.zeros(nd),
            q_mvar=np.zeros(nd),
            name=[f"droop {d}" for d in model.units.index],
        )
        # implicit Q-V laws (k="auto"): per unit a shunt carrying the law's slope (below)
        self.law_shunts = np.zeros(0, dtype=np.int64)
        if options["k"] == "auto":
            self.law_shunts = _zero_shunts(
                work, d_bus_pp, [f"nested Q-V law of droop {d}" for d in model.units.index]
            )
        self.law_vref: np.ndarray | None = None  # V_r of the law shunts (_law_shunts)
        self.law_slope: np.ndarray | None = None
        self.law_b = np.zeros(nd)
        self.q_eff = np.zeros(nd)  # [pu] the units' Q in the last flow (with the law shunts)
        # a temporary slack in every island without its own (a grid-connected island keeps
        # its ext_grids / slack gens)
        self.temp = np.flatnonzero(~model.topology.grid)
        self.ext_grids = np.array(
            [
                pp.create_ext_grid(
                    work,
                    int(slack_pp[i]),
                    vm_pu=1.0,
                    va_degree=0.0,
                    name=f"nested slack island {i}",
                )
                for i in self.temp
            ],
            dtype=np.int64,
        )
        # nq = 0 units in grid-connected islands: a gen at vm_ref at their bus gives them Q
        self.gvfix_u = np.zeros(0, dtype=np.int64) if gvfix_u is None else gvfix_u
        self.q_gvfix = np.zeros(len(self.gvfix_u))  # [pu], that gen's Q in the last flow
        self.gvfix_gens = (
            pp.create_gens(
                work,
                d_bus_pp[self.gvfix_u],
                p_mw=np.zeros(len(self.gvfix_u)),
                vm_pu=model.units.vm_ref[self.gvfix_u],
                name=[f"nested voltage of droop {model.units.index[u]}" for u in self.gvfix_u],
            )
            if len(self.gvfix_u)
            else np.zeros(0, dtype=np.int64)
        )
        self.work = work
        self.sgen_pos = work.sgen.index.get_indexer(self.sgens)
        self.eg_pos = work.ext_grid.index.get_indexer(self.ext_grids)
        # island of every scaled element (from the model's branches, so that e.g. a line
        # whose from end is cut by an open switch follows the island it still belongs to)
        self.element_island = element_islands(net, model, self.scaler)
        self.bus_rows = None  # model ppci bus -> row of the working copy's ppc bus table
        self.slack_ppci = working_bus_to_ppci(net, model, slack_pp)
        #: fixed P [MW] of a PV gen at an island's temporary slack bus (not the slack's)
        self.p_gen_slack = np.zeros(model.n_island)
        self.f_applied = None
        base_opts = net["_options"]
        self.pf_kwargs = dict(
            algorithm="nr",
            calculate_voltage_angles=True,
            max_iteration=options["max_iteration"],
            tolerance_mva=inner_tolerance(options, model.n_bus),
            trafo_model=options["trafo_model"],
            trafo_loading=options["trafo_loading"],
            enforce_p_lims=False,
            enforce_q_lims=bool(options["enforce_q_lims"]),
            check_connectivity=True,
            voltage_depend_loads=bool(base_opts["voltage_depend_loads"]),
            consider_line_temperature=options["consider_line_temperature"],
            distributed_slack=False,
            tdpf=False,
            run_control=False,
            numba=bool(base_opts.get("numba", options["numba"])),
            lightsim2grid=False,
        )
        for key, kw in _PASS_THROUGH.items():
            if key in base_opts and base_opts[key] is not None:
                self.pf_kwargs[kw] = base_opts[key]
        # no load with ZIP fractions left on the copy: pandapower's voltage-dependent load
        # path (a Python loop over buses in every flow) is not needed
        if not self.zip.active and not _has_fractions(work.load):
            self.pf_kwargs["voltage_depend_loads"] = False
        # pandapower's recycle (Y_bus and the ppc kept, only P, Q and the slack voltages
        # updated) where Y is unchanged; not with enforce_q_lims on gens (their bus types
        # change inside pandapower's loop) nor with gens whose Q the loops read
        has_gens = bool(work.gen.in_service.astype(bool).any()) if len(work.gen) else False
        # (pandapower's enforce_q_lims reads the gens' Q, which only_v_results skips)
        self.pf_kwargs["only_v_results"] = not len(self.gvfix_u) and not has_gens
        self.can_recycle = not (has_gens and options["enforce_q_lims"]) and not len(self.gvfix_u)
        self.y_valid = False  # the last flow succeeded and Y_bus has not changed since
        self.res_stale = False  # res_bus older than the last converged (recycled) flow
        self.good: np.ndarray | None = None  # ppc bus (VM, VA) of the last converged flow
        self.vm_sb_applied: np.ndarray | None = None
        self.n_pf = 0
        self.n_ok = 0  # converged inner flows
        self.n_recycled = 0
        # pandapower's DC start divides by every branch's x: a branch without reactance
        # (e.g. a purely resistive virtual impedance) needs a flat first power flow
        self.first_init = "flat" if np.any(model.network.branches.x == 0) else "auto"

    @staticmethod
    def _series_rl_shunts(work: pandapowerNet, model: IslandModel, buses: np.ndarray) -> np.ndarray:
        """``load_z_model="series_rl"``: take the constant-impedance share out of those
        loads of the working copy (p_mw (1 - cz), the current share kept as a fraction of
        the rest) and give each of their model ``buses`` a shunt that :meth:`run` sets to the R-L
        admittance at the island frequency (created after the scaler, so never rescaled by
        it). Returns the shunts' positions in ``work.shunt``."""
        rows = model.loads.rl_load
        if not len(rows):
            return np.zeros(0, dtype=np.int64)
        load = work.load
        for part in ("p", "q"):
            cz = load[f"const_z_{part}_percent"].values[rows].astype(float) / 100.0
            ci = load[f"const_i_{part}_percent"].values[rows].astype(float) / 100.0
            rest = 1.0 - cz
            value = "p_mw" if part == "p" else "q_mvar"
            set_column(load, value, rows, load[value].values[rows].astype(float) * rest)
            with np.errstate(divide="ignore", invalid="ignore"):
                share = np.where(rest > 0, 100.0 * ci / rest, 0.0)
            set_column(load, f"const_i_{part}_percent", rows, share)
            set_column(load, f"const_z_{part}_percent", rows, np.zeros(len(rows)))
        pp_bus = model.ppci_to_pp_bus()[buses]
        return _zero_shunts(work, pp_bus, [f"nested series R-L loads {b}" for b in pp_bus])

    def _apply_frequency(self, f: np.ndarray) -> None:
        """Rescale the copy's X and B (and the series R-L shunts) to the frequencies f."""
        model, work = self.model, self.work
        k = f / model.f_nom
        self.scaler.apply_elements(
            {
                t: np.where(isl >= 0, k[np.clip(isl, 0, None)], 1.0)
                for t, isl in self.element_island.items()
            }
        )
        if len(self.rl_shunts):  # S at 1 pu of each bus's series R-L load shares
            y = (
                model.loads.per_bus(
                    model.loads.series_rl_loads(np.ones(model.n_bus), f), model.loads.rl_bus
                )[self.rl_shunt_bus]
                * model.base_mva
            )
            set_column(work.shunt, "p_mw", self.rl_shunts, y.real)
            set_column(work.shunt, "q_mvar", self.rl_shunts, y.imag)
        self.f_applied = f.copy()
        self.y_valid = False

    def _flow(self, gen_changed: bool) -> None:
        """One pandapower power flow: recycled (Y_bus kept, warm start from the last
        solution) where allowed, else a full ``runpp`` from the last converged results.

        A failed flow leaves the start of the next one at the last converged solution (a
        failed pandapower run overwrites the ppc voltages that recycle and res_bus read)."""
        work = self.work
        self.n_pf += 1
        try:
            self._flow_once(gen_changed)
        except LoadflowNotConverged:
            self.y_valid = False
            self.res_stale = self.good is not None  # res_bus from the last good solution
            raise
        self.n_ok += 1
        self.y_valid = True
        ppc_bus = work["_ppc"]["bus"]
        self.good = ppc_bus[:, [VM, VA]].real.copy()

    def _flow_once(self, gen_changed: bool) -> None:
        work = self.work
        if self.can_recycle and self.y_valid:
            self.n_recycled += 1
            self.y_valid = False
            pp.runpp(
                work, recycle={"bus_pq": True, "gen": gen_changed, "trafo": False}, **self.pf_kwargs
            )
            if not work["_ppc"]["success"]:
                raise LoadflowNotConverged(
                    f"Power Flow nr did not converge after {self.pf_kwargs['max_iteration']} "
                    f"iterations! (recycled)"
                )
            self.res_stale = True
            return
        if self.res_stale:
            self._write_res_bus()
        init = "results" if self.n_ok else self.first_init
        self.y_valid = False
        try:
            pp.runpp(work, init=init, **self.pf_kwargs)
        except LoadflowNotConverged:
            if init == "flat":
                raise
            self.n_pf += 1  # a second try from a flat start
            pp.runpp(work, init="flat", **self.pf_kwargs)

    def _write_res_bus(self) -> None:
        """res_bus vm/va of the copy from its last converged solution, the next start."""
        work = self.work
        lk = work["_pd2ppc_lookups"]["bus"][work.bus.index.values.astype(np.int64)]
        good = self.good
        ok = (lk >= 0) & (lk < len(good))
        vm = np.where(ok, good[np.clip(lk, 0, len(good) - 1), 0], np.nan)
        va = np.where(ok, good[np.clip(lk, 0, len(good) - 1), 1], np.nan)
        work.res_bus["vm_pu"] = np.where(np.isfinite(vm), vm, work.res_bus.vm_pu.values)
        work.res_bus["va_degree"] = np.where(np.isfinite(va), va, work.res_bus.va_degree.values)
        self.res_stale = False

    def _law_shunts(self, slope: np.ndarray, vm0: np.ndarray) -> np.ndarray:
        """Set the law shunts for ``slope`` near ``vm0``; returns their b [pu Q at 1 pu].

        b = slope / (2 V_r) with V_r = ``vm0`` re-taken only where the slopes changed or a
        unit's |V| moved more than LAW_VREF_TOL from it: Y_bus (and pandapower's recycle)
        then stays while the Q loop runs at one f; the sgen still matches the law's value at
        vm0, its slope is off by |vm0 - V_r| / V_r at most."""
        vref = self.law_vref
        if (
            vref is None
            or np.any(slope != self.law_slope)
            or np.any(np.abs(vm0 - vref) > LAW_VREF_TOL)
        ):
            vref = vm0.copy()
            self.law_vref, self.law_slope = vref, slope.copy()
            b = 0.5 * slope / vref
            set_column(self.work.shunt, "q_mvar", self.law_shunts, b * self.model.base_mva)
            self.law_b = b
            self.y_valid = False
        return self.law_b

    def run(
        self,
        f: np.ndarray,
        p_pu: np.ndarray,
        q_pu: np.ndarray,
        vm_sb: np.ndarray,
        settle: bool = True,
        slope: np.ndarray | None = None,
        vm0: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One pandapower power flow at island frequencies ``f`` [Hz], droop injections
        ``p_pu``, ``q_pu`` and slack voltages ``vm_sb`` [pu]; ``settle``: repeat it until
        the dependent loads' draw matches the voltages (else one flow, the draw at the last
        flow's voltages). ``slope`` [pu Q per pu V] per unit: its Q-V law enters the flow
        linearised, Q(V) = q + slope (V0^2 - V^2) / (2 V0) with V0 = ``vm0``, the unit's
        |V| of the last flow (a shunt of slope / (2 V0) and the sgen at q + slope V0 / 2;
        the shunt's V0 is kept while |V| stays near it, :meth:`_law_shunts`): exact in Q
        and dQ/dV at V0, so the flow itself solves the law to second order
        (:attr:`q_eff`: the units' Q at the solved voltages).

        Returns (V [pu, model ppci order, angle 0 at each island's reference bus],
        P_sb [MW], Q_sb [MVAr]) per island.
        """
        model, work = self.model, self.work
        if self.f_applied is None or np.any(f != self.f_applied):
            self._apply_frequency(f)
        base = model.base_mva
        q_set, b = q_pu, None
        if slope is not None and len(self.law_shunts):
            b = self._law_shunts(slope, vm0)
            q_set = q_pu + b * vm0 * vm0
        p_mw, q_mvar = p_pu * base, q_set * base
        set_column(work.sgen, "p_mw", self.sgen_pos, p_mw)
        set_column(work.sgen, "q_mvar", self.sgen_pos, q_mvar)
        vm_new = vm_sb[self.temp]
        gen_changed = self.vm_sb_applied is None or bool(np.any(vm_new != self.vm_sb_applied))
        if gen_changed:
            set_column(work.ext_grid, "vm_pu", self.eg_pos, vm_new)
            self.vm_sb_applied = vm_new.copy()
        # dependent loads: constant power at the last voltages and f, repeated until the
        # voltages stop moving, so that each flow is the model's fixed point at (f, P, Q)
        for _ in range(DEP_MAX_PASSES if len(self.dep_rows) and settle else 1):
            s_dep = None
            if len(self.dep_rows):
                draw = model.loads.dependent_loads(self.vm_last, f) * base
                set_column(work.load, "p_mw", self.dep_rows, draw.real)
                set_column(work.load, "q_mvar", self.dep_rows, draw.imag)
                s_dep = np.bincount(
                    model.loads.dep_bus, weights=draw.real, minlength=model.n_bus
                ) + 1j * np.bincount(model.loads.dep_bus, weights=draw.imag, minlength=model.n_bus)
            if self.zip.update(p_mw, q_mvar, s_dep):
                self.y_valid = False
            self._flow(gen_changed)
            gen_changed = False
            if self.bus_rows is None:
                self.bus_rows = bus_rows(model, work)
            row = self.bus_rows
            ppc_bus = work["_ppc"]["bus"]
            vm = ppc_bus[row, VM].real
            moved = np.max(np.abs(vm - self.vm_last)) if len(vm) else 0.0
            self.vm_last = vm.copy()
            if moved < DEP_VM_TOL:
                break
        if len(self.gvfix_u):
            self.q_gvfix = work.res_gen.q_mvar.loc[self.gvfix_gens].values / base
        self.q_eff = q_pu.copy()
        if b is not None:
            vm_u = ppc_bus[row, VM].real[model.units.bus]
            self.q_eff = q_set - b * vm_u * vm_u
        V = ppc_bus[row, VM].real * np.exp(1j * np.deg2rad(ppc_bus[row, VA].real))
        V *= np.exp(1j * (model.topology.ref_va - np.angle(V[model.topology.ref_bus])))[
            model.topology.bus_island
        ]
        # the slack's injection, from the model at the solved voltages (pandapower's
        # res_ext_grid counts the loads at the slack bus at their 1 pu power, ignoring their
        # voltage dependence, which would bias both loops when a ZIP load sits there)
        s_sb = model.bus_residual(V, f, p_pu, self.q_eff)[self.slack_ppci] * base
        return V, s_sb.real - self.p_gen_slack, s_sb.imag
