"""ZIP and dependent loads on the nested method's working copy (see :class:`ZipRewrite`)."""

from __future__ import annotations

import numpy as np
import pandapower as pp
from pandapower.auxiliary import pandapowerNet

from pp_islanded.model import IslandModel
from pp_islanded.nested.scaling import set_column

#: Dependent loads (net.load_dependency) in the nested method: at most this many power
#: flows per call of WorkingNet.run, until |V| moves less than DEP_VM_TOL [pu] (iterated
#: jointly with the Q loop instead, the loads' lag makes it oscillate).
DEP_MAX_PASSES = 50
DEP_VM_TOL = 1e-10


class ZipRewrite:
    """Make pandapower's per-bus ZIP load model reproduce the island model exactly.

    pandapower evaluates at a bus ``T * ((1 - ci - cz) + ci |V| + cz |V|^2)`` with T the
    bus's total PQ consumption (loads, minus sgens, hence minus the droop units, ...) and
    ci, cz the *unweighted* mean of the bus's loads' fractions (each load: ci + cz <= 100 %).
    The model wants ``A + I |V| + Z |V|^2``: A the constant-power part (any sign, it includes
    the droop units' injection), I and Z the sums of the loads' own constant-current and
    constant-impedance shares [MW at 1 pu]. Before each power flow every ZIP bus gets

    * a dummy load D = T - (A + I + Z) that sets the bus total to T = A + I (or, where that
      would need ci > 100 %, to T = sign(A) * m with m >= |A| the sum of the magnitudes at
      the bus, so that 0 <= A/T <= 1),
    * common fractions on all its loads: ci = I / T, cz = 1 - A / T - ci (so
      0 <= ci + cz <= 100 %, as pandapower requires; cz = 0 for T = A + I),
    * a shunt consuming Z - cz T at 1 pu (constant impedance outside the fractions),

    so that T (1 - ci - cz) = A, T ci = I and T cz + shunt = Z (likewise for Q).
    """

    def __init__(self, work: pandapowerNet, model: IslandModel):
        self.last_shunts: np.ndarray | None = None
        self.active = bool(model.net["_options"]["voltage_depend_loads"]) and len(work.load) > 0
        zip_bus = np.flatnonzero((model.loads.s_i != 0) | (model.loads.s_z != 0))
        self.active &= len(zip_bus) > 0
        if not self.active:
            return
        base = model.base_mva
        s_user = (
            -(model.loads.s_const + model.loads.s_i + model.loads.s_z)[zip_bus] * base
        )  # PD + jQD [MVA]
        self.s_user = s_user
        self.s_i = -model.loads.s_i[zip_bus] * base
        self.s_z = -model.loads.s_z[zip_bus] * base
        self.zip_bus = zip_bus
        # droop units at these buses (their injection is part of T in pandapower)
        pos = np.full(model.n_bus, -1, dtype=np.int64)
        pos[zip_bus] = np.arange(len(zip_bus))
        self.d_pos = pos[model.units.bus]
        pp_bus = model.ppci_to_pp_bus()[zip_bus]
        n = len(zip_bus)
        names = [f"nested ZIP compensation {b}" for b in pp_bus]
        dummies = pp.create_loads(work, pp_bus, p_mw=np.zeros(n), q_mvar=np.zeros(n), name=names)
        self.shunts = pp.create_shunts(
            work,
            pp_bus,
            q_mvar=np.zeros(n),
            p_mw=np.zeros(n),
            vn_kv=work.bus.vn_kv.loc[pp_bus].values,
            name=names,
        )
        self.dummy_rows = work.load.index.get_indexer(dummies)
        self.shunt_rows = work.shunt.index.get_indexer(self.shunts)
        # every load row at these buses (user loads and dummies)
        load_ppci = model.topology.bus_lookup[work.load.bus.values.astype(np.int64)]
        live = load_ppci < model.n_bus
        load_pos = np.where(live, pos[np.clip(load_ppci, 0, model.n_bus - 1)], -1)
        self.load_rows = np.flatnonzero(load_pos >= 0)
        self.load_pos = load_pos[self.load_rows]
        self.work = work

    @staticmethod
    def _fractions(a: np.ndarray, i_part: np.ndarray, z_part: np.ndarray, scale: np.ndarray):
        """(ci [%], cz [%], shunt at 1 pu, bus total T) for P or for Q; see the class doc.

        Preferred T = A + I: then cz = 0 and the whole Z part is the shunt, which pandapower
        puts into Y_bus (its Newton Jacobian ignores the load fractions' voltage derivative,
        so fewer fractions converge faster). Valid when 0 <= A/T (ci = I/T <= 1) and T is
        not tiny. Otherwise T = sign(A) * scale with scale >= |A| the sum of the magnitudes
        at the bus: 0 <= A/T <= 1, so ci + cz = 1 - A/T lies in [0, 1].
        """
        t = a + i_part
        ok = (a * t >= 0) & (np.abs(t) >= 1e-6 * scale)
        t = np.where(ok, t, np.where(a < 0, -scale, scale))
        ci = 100.0 * (i_part / t)
        cz = np.where(ok, 0.0, 100.0 * (1.0 - a / t) - ci)
        for _ in range(4):  # keep ci + cz <= 100 % despite rounding
            over = ci + cz > 100.0
            if not over.any():
                break
            cz = np.where(over, np.nextafter(cz, -np.inf), cz)
        shunt = z_part - cz / 100.0 * t
        return ci, cz, shunt, t

    def update(
        self, p_droop_mw: np.ndarray, q_droop_mvar: np.ndarray, s_dep_mva: np.ndarray | None = None
    ) -> bool:
        """Set dummies, fractions and shunts for the droop injections of the next flow.

        ``s_dep_mva`` [MVA, consumption, per model ppci bus]: the dependent loads' draw
        (``net.load_dependency``) that the working copy carries as their constant p/q; it
        is part of the constant-power share A of the bus. Returns whether the shunts (in
        Y_bus) changed since the last call.
        """
        if not self.active:
            return False
        s_total = self.s_user.copy()  # bus total without dummy, droop units included
        if s_dep_mva is not None:
            s_total += s_dep_mva[self.zip_bus]
        on = self.d_pos >= 0
        np.subtract.at(s_total, self.d_pos[on], (p_droop_mw + 1j * q_droop_mvar)[on])
        a = s_total - self.s_i - self.s_z
        drp = np.zeros(len(a), dtype=complex)
        np.add.at(drp, self.d_pos[on], np.abs(p_droop_mw[on]) + 1j * np.abs(q_droop_mvar[on]))
        mag = (
            np.abs(self.s_user.real) + np.abs(self.s_i.real) + np.abs(self.s_z.real) + drp.real,
            np.abs(self.s_user.imag) + np.abs(self.s_i.imag) + np.abs(self.s_z.imag) + drp.imag,
        )
        mag = (np.where(mag[0] > 0, mag[0], 1.0), np.where(mag[1] > 0, mag[1], 1.0))
        ci_p, cz_p, sh_p, t_p = self._fractions(a.real, self.s_i.real, self.s_z.real, mag[0])
        ci_q, cz_q, sh_q, t_q = self._fractions(a.imag, self.s_i.imag, self.s_z.imag, mag[1])
        load, rows, pos = self.work.load, self.load_rows, self.load_pos
        set_column(load, "const_i_p_percent", rows, ci_p[pos])
        set_column(load, "const_z_p_percent", rows, cz_p[pos])
        set_column(load, "const_i_q_percent", rows, ci_q[pos])
        set_column(load, "const_z_q_percent", rows, cz_q[pos])
        set_column(load, "p_mw", self.dummy_rows, t_p - s_total.real)
        set_column(load, "q_mvar", self.dummy_rows, t_q - s_total.imag)
        set_column(self.work.shunt, "p_mw", self.shunt_rows, sh_p)
        set_column(self.work.shunt, "q_mvar", self.shunt_rows, sh_q)
        shunts = np.concatenate([sh_p, sh_q])
        changed = self.last_shunts is None or bool(np.any(shunts != self.last_shunts))
        self.last_shunts = shunts
        return changed
