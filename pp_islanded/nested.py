"""The study's nested-loop method around ``pandapower.runpp`` (``algorithm="nested"``).

A temporary slack (an ``ext_grid``) is placed at one bus of each island of a private working
copy of the net, the droop units become ``sgen`` elements, and ordinary pandapower power
flows are repeated while outer loops move the droop set-points until the slack carries no
power (reference page, section 2; Algorithm 2 with damping k, k = 1 is Algorithm 1).

Per island, with P_sb, Q_sb the slack's injections [MW, MVAr] (generator sign), V_sb its
voltage set-point [pu] and the units' droop laws (P_d, Q_d in generator sign)::

    f   = f_ref_d  - mp_d * (P_d - p_ref_d)    ->  P_d(f)  = p_ref_d + (f_ref_d - f) / mp_d
    |V| = vm_ref_d - nq_d * (Q_d - q_ref_d)    ->  Q_dg(V) = q_ref_d + (vm_ref_d - |V_d|) / nq_d

1. Start: f from the lossless droop balance (``init="flat"``: f = net.f_hz),
   P_d = P_d(f), V_sb = V_ub (the top of the search interval [V_lb, V_ub]),
   Q_d = Q_dg(V_sb) (every bus assumed at V_sb).
2. P loop: rescale the working copy's reactances and susceptances to f
   (:func:`scale_net_to_frequency`, the rule of :func:`pp_islanded.model.frequency_factor`),
   run ``pandapower.runpp``, read P_sb. While |P_sb| >= ``tol_p_mw``: share P_sb among the
   units in inverse proportion to mp (sum dP_d = P_sb, mp_1 dP_1 = mp_2 dP_2 = ...), i.e.
   ``f <- f - P_sb / sum_d(1/mp_d)`` and P_d = P_d(f): every unit keeps its own P-f law
   (f_ref_d, p_ref_d) exactly, and all see the same f.
3. Q loop (counter c): ``Q^c = Q^(c-1) + (Q_dg(V^(c-1)) - Q^(c-1)) / k`` and a power flow,
   until the bus voltages of two passes differ by less than tol_v,
   max_i | |V_i^c| - |V_i^(c-1)| | < tol_v, and every unit's Q-V law holds to tol_v,
   nq_d |Q_dg(V^c) - Q^c_d| < tol_v. For k = 1 the second test is the first one at the
   units' buses (nq_d |Q_dg(V^c) - Q_dg(V^(c-1))| = | |V_d^c| - |V_d^(c-1)| |), so Algorithm
   1 is unchanged; for k > 1 it keeps the damped loop from stopping merely because its steps
   are 1/k as long (with only the voltage test, k = 2 and 10 at the study's tolerances left
   Q far from the law and the bisection took wrong turns). tol_v is ``tol_vm_pu``, tightened
   where needed to ``0.1 * tol_q_mvar / sum_d(1/nq_d)`` [pu]: the loop's residual
   sum_d |Q_dg - Q_d| then stays below tol_q_mvar / 10, so it cannot flip the sign of Q_sb
   that the bisection reads.
4. If |Q_sb| >= ``tol_q_mvar`` (or |P_sb| >= ``tol_p_mw`` again): bisect V_sb on
   [V_lb, V_ub] (Q_sb > 0, the slack supplies reactive power: V_ub = V_sb,
   V_sb = (V_sb + V_lb) / 2; Q_sb < 0: V_lb = V_sb, V_sb = (V_sb + V_ub) / 2; the page's
   corrected bisection) and go back to 2. Otherwise stop.

Droop limits (``p_min_mw``, ``p_max_mw``, ``q_min_mvar``, ``q_max_mvar``, ``sn_mva``): the
units inject the limit rule of :meth:`pp_islanded.model.IslandModel.limit_droop` (the one
shared with the Newton solver) instead of the bare laws: P_d = clip(P_d(f), p_lo, p_hi),
Q_dg = clip(Q_dg(V), q_lo(P_d), q_hi(P_d)). The P loop's sharing becomes
:meth:`~pp_islanded.model.IslandModel.balance_frequency`: f such that the limited units
supply the demand D = sum_d P_d + P_sb (load plus losses of the last power flow), i.e.
P_sb is shared among the units still on their laws in inverse proportion to mp (without
limits exactly ``f - P_sb / sum_d(1/mp_d)``). Where D lies beyond the units' limits every
unit holds its limit, the P loop leaves that island, and if the island still carries
|P_sb| >= tol_p_mw once its Q loop and bisection are done, it is infeasible
(:class:`~pp_islanded.exceptions.IslandInfeasible`, shortfall = P_sb); the lossless balance
is checked before the first power flow. The final state (f, V of the last power flow)
satisfies the limit rule by construction.

Secondary frequency control (``secondary="frequency"``): in an island with a target f_t the
P loop keeps f = f_t and shares the slack's P among the participating units by their
normalised participation alpha_d instead of moving f: the island's signal s_k solves
sum_d clip(p_ref_d + alpha_d s_k + (f_ref_d - f_t)/mp_d, p_lo, p_hi) = D
(:meth:`~pp_islanded.model.IslandModel.secondary_balance`, exact, limits included). Where
the participants' limits cannot cover D, they hold their limits and f follows the others'
primary droop (:meth:`~pp_islanded.model.IslandModel.balance_frequency`).

Isochronous units (``mp_hz_per_mw = 0``): the island's f stays at the unit's f_ref and the P
loop gives the slack's P to the isochronous unit (the same
:meth:`~pp_islanded.model.IslandModel.balance_frequency`, whose rule is the mp -> 0 limit of
the droop law: P_iso = demand - sum of the drooping units at f_ref within [p_lo, p_hi]; at a
limit the unit holds it and f follows the drooping units). Voltage-holding units
(``nq_pu_per_mvar = 0``): the island's temporary slack is placed at the unit's bus with
V_sb = vm_ref (no bisection in that island) and the Q loop adds the slack's Q to the unit's
injection (Q_dg = Q_d + Q_sb) until |Q_sb| < tol_q_mvar / 10 and the other units' voltages
settle. Refused (DroopInputError; use ``algorithm="newton"``): two such units in one island,
and Q limits on such a unit.

Grid-connected islands (an in-service ext_grid or slack gen, ``model.topology.grid``): the user's
ext_grid is the slack of the inner power flows (no temporary slack), f = net.f_hz, the
units' P are their (limited) laws at that f, no P-loop sharing and no bisection: only the Q
loop runs there, a fixed point on |V|. Gens: pandapower solves them natively in every inner
power flow (``enforce_q_lims`` passed on); in an island without ext_grid but with gens (and
no nq = 0 unit) the temporary slack sits at the first gen's bus at its vm_pu (no
bisection; the gen's fixed P is taken out of P_sb, its Q is free; with ``enforce_q_lims``
a slack gen beyond a Q limit is pinned there and the loops rerun, see :func:`solve_nested`).
An nq = 0 unit in a grid-connected island becomes a pandapower gen at vm_ref on the working
copy (P 0; its sgen keeps the unit's P and Q) and the Q loop adds that gen's Q to the unit's
until it is below tol_q_mvar / 10.

Design decisions:

* Default slack bus (``slack_bus=None``): the bus of each island's first in-service droop
  unit in ``net.droop`` order, the island's angle reference of the Newton solver too. Any bus
  of the island gives the same steady state (the slack carries no power at the end); angles
  are always reported relative to that reference bus. ``slack_bus`` may be one pandapower
  bus index (one island) or a sequence with one bus per island. The droop unit at the slack
  bus stays an sgen with its droop P and Q; the slack's own injection is the mismatch only.
* Search interval of V_sb (``vm_min_pu``/``vm_max_pu`` = None):
  [min(vm_ref) - 0.2, max(vm_ref) + 0.2] pu of the island's units, i.e. the study's
  [0.8, 1.2] pu for vm_ref = 1.
* Several islands: supported. Each island k has its own f_k, slack and bisection; the working
  copy is scaled per island (every element with the frequency of its own island) and one
  pandapower power flow solves all islands at once (they are decoupled). An island that has
  met its tolerances is left alone (no further f update or bisection) while the others go on.
* Voltage-dependent loads: pandapower applies one ZIP fraction per bus to the bus's *total*
  PQ injection (including sgens, hence the droop units) and averages the loads' fractions
  without weights. At every bus with ZIP loads the working copy therefore gets, before each
  power flow, a dummy load, common fractions and a shunt (the constant-impedance part, in
  Y_bus) that reproduce exactly the model's per-load ZIP injection (:class:`_ZipRewrite`).
* Voltage- and frequency-dependent loads (``net.load_dependency``): pandapower has no
  exponent or frequency law, so before each power flow every dependent load of the working
  copy carries its draw at the last voltages and the current f,
  ``p0 vm^ep (1 + kpf (f - f_nom)/f_nom)`` (likewise Q), as constant power (scaling 1, no
  ZIP fractions; at a ZIP bus it joins the constant-power share A of :class:`_ZipRewrite`).
  The flow is repeated with the new voltages until |V| moves less than ``_DEP_VM_TOL``
  (at most ``_DEP_MAX_PASSES`` flows), so every inner flow is the model's fixed point at
  its (f, P, Q) and the loops converge to the model's solution; the final mismatch check
  below keeps that honest. Each of those flows counts in ``iterations`` (the history
  keeps one row per loop step).
* Tolerances: the defaults (``tol_p_mw = tol_q_mvar = 1e-7``, ``tol_vm_pu = 1e-8``) are
  tighter than the study's (1e-5 MW, 1e-5 MVAr, 1e-4 pu) so that the result agrees with the
  Newton solver to about 1e-7 pu, 1e-6 Hz and 1e-7 MW/MVAr; the slack's residual maps to
  f and V_sb errors of tol_p / sum(1/mp) [Hz] and about tol_q / sum(1/nq) [pu].
* History (``net.res_droop_history``): one row per inner power flow with
  :func:`pp_islanded.solution.history_row`'s columns (f per island, every unit's injected P
  and Q, the model's largest mismatch at that state) plus ``loop`` ("p" or "q"),
  ``vm_slack_pu``, ``p_slack_mw``, ``q_slack_mvar`` (island 0; with several islands also
  ``vm_slack_pu_<k>``, ``p_slack_mw_<k>``, ``q_slack_mvar_<k>`` for every island k).
* Start: ``init="flat"`` starts from f = net.f_hz, ``"auto"`` and ``"results"`` from the
  lossless droop balance (the loops always start at V_sb = V_ub, as in the study).
* Iteration limits: ``max_outer_iteration`` passes through steps 2-4; at most
  ``max_iteration`` power flows per P loop and ``10 * max_iteration * ceil(k)`` per Q loop
  (a linear iteration; damping by k makes it about k times slower); ``max_iteration`` also
  bounds pandapower's own Newton iterations. Exceeding one returns ``converged=False``.
* The final state is checked against the same model as the Newton solver:
  ``max_mismatch_mva`` is :func:`pp_islanded.newton.mismatch` at the last power flow's
  voltages and f (droop laws and bus balances), and if a bus without slack or droop unit
  does not balance in the model (pandapower's power flow and the model disagree), the result
  is refused.

Virtual impedances (``r_virtual_ohm``, ``x_virtual_ohm``; :mod:`pp_islanded.virtual_impedance`):
the working copy gets, per such unit, an internal pandapower bus and a pandapower
``impedance`` to the unit's bus carrying z_v (before the frequency scaler captures it, so its
reactance is rescaled with f like every impedance), and the unit's sgen sits at the internal
bus; the loops then act on |E| and the internal powers exactly as on a bus voltage. A
voltage-holding unit's slack sits at its internal bus (V_sb = |E| = vm_ref). With a purely
resistive z_v the first inner power flow starts flat (pandapower's DC start divides by x).

Not supported (:class:`~pp_islanded.exceptions.DroopInputError`): closed bus-bus switches
with ``z_ohm > 0`` (pandapower gives them r and x in one global ratio, which cannot be
rescaled per switch) and transformers with ``tap_dependency_table`` True (vk and vkr come from
a characteristic table per tap position).
"""

from __future__ import annotations

import copy
import math
import numbers
import time
import warnings

import numpy as np
import pandapower as pp
import pandas as pd
from pandapower.auxiliary import LoadflowNotConverged, pandapowerNet
from pandapower.pypower.idx_brch import F_BUS, T_BUS
from pandapower.pypower.idx_bus import VA, VM

from pp_islanded.exceptions import (
    DroopInputError,
    IslandInfeasible,
    input_error,
    island_infeasible,
)
from pp_islanded.model import IslandModel, frequency_factor
from pp_islanded.newton import mismatch
from pp_islanded.solution import Solution, history_frame, history_row
from pp_islanded.virtual_impedance import (
    add_to_working_net,
    internal_bus_start,
    working_bus_to_ppci,
    working_buses,
)

#: Half-width [pu] added below min(vm_ref) and above max(vm_ref) for the default V_sb
#: search interval (the study's [0.8, 1.2] pu for vm_ref = 1).
VM_SEARCH_MARGIN_PU = 0.2

#: A bus without slack or droop unit may not show a larger model mismatch than this many
#: times ``tolerance_mva`` (pandapower's power flow and the island model must agree).
_CONSISTENCY_FACTOR = 1e3

#: pandapower ``_options`` passed through to every inner power flow.
_PASS_THROUGH = {
    "trafo3w_losses": "trafo3w_losses",
    "switch_rx_ratio": "switch_rx_ratio",
    "neglect_open_switch_branches": "neglect_open_switch_branches",
    "delta": "delta_q",
    "use_umfpack": "use_umfpack",
    "permc_spec": "permc_spec",
}


def _flag(series: pd.Series) -> np.ndarray:
    """A boolean column with NaN/None read as False."""
    return series.astype(object).where(series.notna(), False).astype(bool).values


def _set(table: pd.DataFrame, column: str, pos: np.ndarray, values: np.ndarray) -> None:
    """``table[column].iloc[pos] = values`` as one column assignment (fast, no chaining)."""
    col = table[column].values.astype(float)
    col[pos] = values
    table[column] = col


# ---------------------------------------------------------------------- frequency scaling
class FrequencyScaler:
    """Rescales the reactances and susceptances of a net, in place, to given frequencies.

    Captures the values at f_nom when built; :meth:`apply` then writes, element by element,
    value(f) = value(f_nom) * frequency_factor(value, f/f_nom) (positive reactance or
    susceptance ~ f, negative ~ 1/f), with f the frequency of the element's island:

    * line: ``x_ohm_per_km`` and ``c_nf_per_km``;
    * trafo: leakage x = sqrt(vk^2 - vkr^2) [%] ~ f (always), ``vk_percent`` recomputed as
      sqrt(vkr^2 + x(f)^2); magnetising b = sqrt(ym^2 - pfe^2) [MVA] with
      ym = i0/100 * sn_mva, pfe = pfe_kw/1000, b ~ 1/f (always), ``i0_percent`` recomputed
      as 100 sqrt(pfe^2 + b(f)^2) / sn_mva;
    * trafo3w: the same for the winding pairs (``vk_hv/mv/lv_percent``; pandapower's star
      reduction is linear in the pairs' reactances, so the star windings scale exactly) and
      for i0 (on the sn of the loss side, ``sn_hv_mva`` for star losses);
    * impedance: ``xft_pu``, ``xtf_pu``, ``bf_pu``, ``bt_pu``;
    * shunt: ``q_mvar`` (susceptance = -q; step tables are first resolved to fixed values);
    * xward: ``x_ohm``.

    Raises DroopInputError for what cannot be scaled element by element (closed bus-bus
    switches with z_ohm > 0, transformers with ``tap_dependency_table`` True).
    """

    def __init__(self, net: pandapowerNet, f_nom: float | None = None):
        self.net = net
        self.f_nom = float(net.f_hz if f_nom is None else f_nom)
        self._refuse_unscalable(net)
        self._resolve_shunt_steps(net)
        self.bus_index = pd.Index(net.bus.index)
        self.nominal: dict[str, dict[str, np.ndarray]] = {}
        self.element_bus: dict[str, np.ndarray] = {}
        columns = {
            "line": ("from_bus", ["x_ohm_per_km", "c_nf_per_km"]),
            "trafo": ("hv_bus", ["vk_percent", "vkr_percent", "i0_percent", "pfe_kw", "sn_mva"]),
            "trafo3w": (
                "hv_bus",
                [
                    "vk_hv_percent",
                    "vk_mv_percent",
                    "vk_lv_percent",
                    "vkr_hv_percent",
                    "vkr_mv_percent",
                    "vkr_lv_percent",
                    "i0_percent",
                    "pfe_kw",
                ],
            ),
            "impedance": ("from_bus", ["xft_pu", "xtf_pu", "bf_pu", "bt_pu"]),
            "shunt": ("bus", ["q_mvar"]),
            "xward": ("bus", ["x_ohm"]),
        }
        for table, (bus_col, cols) in columns.items():
            if table not in net or not len(net[table]):
                continue
            tab = net[table]
            for c in cols:
                net[table][c] = tab[c].astype(float)
            self.nominal[table] = {c: tab[c].values.astype(float).copy() for c in cols}
            self.element_bus[table] = self.bus_index.get_indexer(tab[bus_col].values)
        if "trafo3w" in self.nominal:
            self.nominal["trafo3w"]["sn_loss"] = self._trafo3w_loss_sn(net)

    # -- checks and preparation
    @staticmethod
    def _refuse_unscalable(net: pandapowerNet) -> None:
        sw = net.switch
        if len(sw):
            z = pd.to_numeric(sw.z_ohm, errors="coerce").fillna(0.0).values
            bad = (sw.et.values == "b") & _flag(sw.closed) & (z > 0)
            if bad.any():
                raise input_error(
                    "switch",
                    sw.index[bad][0],
                    "z_ohm",
                    "closed bus-bus switches with z_ohm > 0 cannot be rescaled to the island "
                    "frequency (pandapower splits z_ohm into r and x by one global "
                    "switch_rx_ratio); algorithm='nested' does not support them, use "
                    "algorithm='newton' or model the switch as an impedance or line",
                )
        for table in ("trafo", "trafo3w"):
            tab = net[table]
            if not len(tab) or "tap_dependency_table" not in tab:
                continue
            bad = _flag(tab.tap_dependency_table) & _flag(tab.in_service)
            if bad.any():
                raise input_error(
                    table,
                    tab.index[bad][0],
                    "tap_dependency_table",
                    "transformers whose vk/vkr come from a tap characteristic table cannot be "
                    "rescaled to the island frequency element by element; algorithm='nested' "
                    "does not support them, use algorithm='newton'",
                )

    @staticmethod
    def _resolve_shunt_steps(net: pandapowerNet) -> None:
        """Replace shunts with ``step_dependency_table`` by their fixed q, p at the step."""
        s = net.shunt
        if not len(s) or "step_dependency_table" not in s:
            return
        dep = _flag(s.step_dependency_table)
        if not dep.any():
            return
        table = net.shunt_characteristic_table.set_index(["id_characteristic", "step"])
        keys = pd.MultiIndex.from_arrays(
            [s.id_characteristic_table.values[dep], s.step.values[dep]]
        )
        rows = s.index[dep]
        net.shunt["q_mvar"] = s.q_mvar.astype(float)
        net.shunt["p_mw"] = s.p_mw.astype(float)
        net.shunt.loc[rows, "q_mvar"] = table["q_mvar"].reindex(keys).fillna(0.0).values
        net.shunt.loc[rows, "p_mw"] = table["p_mw"].reindex(keys).fillna(0.0).values
        net.shunt.loc[rows, "step"] = 1
        net.shunt.loc[rows, "step_dependency_table"] = False
        net.shunt.loc[rows, "id_characteristic_table"] = pd.NA

    @staticmethod
    def _trafo3w_loss_sn(net: pandapowerNet) -> np.ndarray:
        t3 = net.trafo3w
        option = str(net.get("_options", {}).get("trafo3w_losses", "hv")).lower()
        side = (
            t3.loss_side.astype(str).str.lower().values
            if "loss_side" in t3
            else np.full(len(t3), option)
        )
        sn = t3.sn_hv_mva.values.astype(float).copy()
        sn[side == "mv"] = t3.sn_mv_mva.values[side == "mv"]
        sn[side == "lv"] = t3.sn_lv_mva.values[side == "lv"]
        return sn

    # -- scaling
    def element_ratio(self, table: str, bus_ratio: np.ndarray) -> np.ndarray:
        """f/f_nom of each element of ``table`` (ratio of its bus; 1 for unknown buses)."""
        pos = self.element_bus[table]
        return np.where(pos >= 0, bus_ratio[np.clip(pos, 0, None)], 1.0)

    def apply(self, bus_ratio: float | np.ndarray) -> None:
        """Write the values at f = ratio * f_nom; ``bus_ratio`` per ``net.bus`` row or scalar
        (each element takes the ratio of its from / hv bus)."""
        bus_ratio = np.broadcast_to(np.asarray(bus_ratio, dtype=float), (len(self.bus_index),))
        self.apply_elements({t: self.element_ratio(t, bus_ratio) for t in self.nominal})

    def apply_elements(self, ratios: dict[str, np.ndarray]) -> None:
        """Write the values at f = ratio * f_nom, one ratio per element of each table."""
        net = self.net
        for table, nom in self.nominal.items():
            r = ratios[table]
            out: dict[str, np.ndarray] = {}
            if table == "line":
                out["x_ohm_per_km"] = _scaled(nom["x_ohm_per_km"], r)
                out["c_nf_per_km"] = _scaled(nom["c_nf_per_km"], r)
            elif table == "trafo":
                out["vk_percent"] = _leakage_vk(nom["vk_percent"], nom["vkr_percent"], r)
                out["i0_percent"] = _magnetising_i0(
                    nom["i0_percent"], nom["pfe_kw"], nom["sn_mva"], r
                )
            elif table == "trafo3w":
                for w in ("hv", "mv", "lv"):
                    out[f"vk_{w}_percent"] = _leakage_vk(
                        nom[f"vk_{w}_percent"], nom[f"vkr_{w}_percent"], r
                    )
                out["i0_percent"] = _magnetising_i0(
                    nom["i0_percent"], nom["pfe_kw"], nom["sn_loss"], r
                )
            elif table == "impedance":
                for c in ("xft_pu", "xtf_pu", "bf_pu", "bt_pu"):
                    out[c] = _scaled(nom[c], r)
            elif table == "shunt":
                q = nom["q_mvar"]
                out["q_mvar"] = q * frequency_factor(-q, r)  # susceptance b = -q
            elif table == "xward":
                out["x_ohm"] = _scaled(nom["x_ohm"], r)
            rows = np.arange(len(r))  # the rows captured at construction (tables may grow)
            for column, values in out.items():
                _set(net[table], column, rows, values)


def _scaled(value: np.ndarray, ratio: np.ndarray) -> np.ndarray:
    return value * frequency_factor(value, ratio)


def _leakage_vk(vk: np.ndarray, vkr: np.ndarray, ratio: np.ndarray) -> np.ndarray:
    """vk [%] whose reactive part sqrt(vk^2 - vkr^2) is scaled by f/f_nom (sign of vk kept)."""
    x = np.sqrt(np.clip(vk * vk - vkr * vkr, 0.0, None)) * ratio
    out = np.sign(vk) * np.sqrt(vkr * vkr + x * x)
    return np.where(vk * vk >= vkr * vkr, out, vk)


def _magnetising_i0(
    i0: np.ndarray, pfe_kw: np.ndarray, sn_mva: np.ndarray, ratio: np.ndarray
) -> np.ndarray:
    """i0 [%] whose magnetising susceptance sqrt(ym^2 - pfe^2) is scaled by f_nom/f."""
    ym = i0 / 100.0 * sn_mva
    pfe = pfe_kw / 1000.0
    b2 = ym * ym - pfe * pfe
    b = np.sqrt(np.clip(b2, 0.0, None)) / ratio
    with np.errstate(divide="ignore", invalid="ignore"):
        out = 100.0 * np.sqrt(pfe * pfe + b * b) / sn_mva
    return np.where(b2 > 0, out, i0)


def scale_net_to_frequency(
    net: pandapowerNet, f_hz: float | pd.Series, f_nom: float | None = None
) -> pandapowerNet:
    """A deep copy of ``net`` with reactances and susceptances rescaled to ``f_hz``.

    Args:
        net: the pandapower net (not modified).
        f_hz: the frequency [Hz] of the whole net, or a Series indexed like ``net.bus``
            with the frequency of each bus's island (each element takes that of its
            from / hv bus).
        f_nom: the frequency [Hz] at which the net's parameters are given; default
            ``net.f_hz``.

    Returns:
        The rescaled copy (see :class:`FrequencyScaler` for the rules; the same as
        :class:`pp_islanded.model.IslandModel`'s). ``pp.runpp`` on it computes the power flow
        at frequency f.
    """
    work = copy.deepcopy(net)
    scaler = FrequencyScaler(work, f_nom)
    if isinstance(f_hz, pd.Series):
        f_bus = f_hz.reindex(work.bus.index).values.astype(float)
        ratio = np.where(np.isfinite(f_bus), f_bus / scaler.f_nom, 1.0)
    else:
        ratio = float(f_hz) / scaler.f_nom
    scaler.apply(ratio)
    return work


# ---------------------------------------------------------------------- ZIP loads
#: Dependent loads (net.load_dependency) in the nested method: at most this many power
#: flows per call of _WorkingNet.run, until |V| moves less than _DEP_VM_TOL [pu].
_DEP_MAX_PASSES = 50
_DEP_VM_TOL = 1e-12


class _ZipRewrite:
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
    ) -> None:
        """Set dummies, fractions and shunts for the droop injections of the next flow.

        ``s_dep_mva`` [MVA, consumption, per model ppci bus]: the dependent loads' draw
        (``net.load_dependency``) that the working copy carries as their constant p/q; it
        is part of the constant-power share A of the bus.
        """
        if not self.active:
            return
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
        _set(load, "const_i_p_percent", rows, ci_p[pos])
        _set(load, "const_z_p_percent", rows, cz_p[pos])
        _set(load, "const_i_q_percent", rows, ci_q[pos])
        _set(load, "const_z_q_percent", rows, cz_q[pos])
        _set(load, "p_mw", self.dummy_rows, t_p - s_total.real)
        _set(load, "q_mvar", self.dummy_rows, t_q - s_total.imag)
        _set(self.work.shunt, "p_mw", self.shunt_rows, sh_p)
        _set(self.work.shunt, "q_mvar", self.shunt_rows, sh_q)


# ---------------------------------------------------------------------- working net


def _voltage_holding_units(model: IslandModel) -> tuple[np.ndarray, np.ndarray]:
    """The voltage-holding units (nq = 0) and their islands, for the nested method.

    It places each island's slack at the bus of its nq = 0 unit with V_sb = vm_ref (no
    bisection) and gives the slack's Q to that unit, so it supports one such unit per island
    and no Q limits on it (``q_min_mvar``, ``q_max_mvar``, ``sn_mva``): refused otherwise.
    In a grid-connected island (not returned here) each such unit is a pandapower gen at
    vm_ref on the working copy, whose Q goes to the unit (any number per island).
    """
    all_units = np.flatnonzero(model.units.vfix)
    units = all_units[~model.topology.grid[model.units.island[all_units]]]  # grid islands: as a gen
    isl = model.units.island[units]
    _, first = np.unique(isl, return_index=True)
    if len(first) < len(units):
        u = int(units[np.setdiff1d(np.arange(len(units)), first)[0]])
        raise input_error(
            "droop",
            model.units.index[u],
            "nq_pu_per_mvar",
            "algorithm='nested' supports one unit with nq_pu_per_mvar = 0 per "
            "island (its bus holds the temporary slack); use algorithm='newton'",
        )
    lim = model.units.limits
    limited = (
        np.isfinite(lim.q_min[all_units])
        | np.isfinite(lim.q_max[all_units])
        | np.isfinite(lim.sn[all_units])
    )
    if limited.any():
        u = int(all_units[np.flatnonzero(limited)[0]])
        raise input_error(
            "droop",
            model.units.index[u],
            "nq_pu_per_mvar",
            "algorithm='nested' does not support Q limits (q_min_mvar, "
            "q_max_mvar, sn_mva) on a unit with nq_pu_per_mvar = 0; use "
            "algorithm='newton'",
        )
    return units, isl


def _slack_buses(net: pandapowerNet, model: IslandModel, slack_bus) -> np.ndarray:
    """The pandapower bus of each island's temporary slack (validated); in a
    grid-connected island the bus of its (first) ext_grid / slack gen, which is the slack."""
    ref_pp = model.ppci_to_pp_bus()[model.topology.ref_bus]
    if slack_bus is None:
        out = ref_pp
    else:
        out = _given_slack_buses(net, model, slack_bus)
        moved = model.topology.grid & (out != ref_pp)
        if moved.any():
            warnings.warn(
                f"option 'slack_bus' ignored in the grid-connected island(s) "
                f"{np.flatnonzero(moved).tolist()}: their ext_grid / slack gen is the "
                f"slack",
                UserWarning,
                stacklevel=4,
            )
        out = np.where(model.topology.grid, ref_pp, out)
    return out


def _pv_slack(model: IslandModel, candidate: np.ndarray, pinned: np.ndarray) -> np.ndarray:
    """Per island: the position in ``model.topology.pv_bus`` of the PV gen bus that carries the
    temporary slack (the first in ppci order not ``pinned`` at a Q limit), -1 where none or
    the island is not a ``candidate``."""
    out = np.full(model.n_island, -1, dtype=np.int64)
    isl = model.topology.pv_island
    take = np.flatnonzero(candidate[isl] & ~pinned)
    if not len(take):
        return out
    u, first = np.unique(isl[take], return_index=True)
    out[u] = take[first]
    return out


def _pin_gens(net: pandapowerNet, model: IslandModel, pos: np.ndarray, upper: np.ndarray) -> None:
    """Pin the gens at the PV buses ``model.topology.pv_bus[pos]`` of ``net`` (a private copy) at
    their Q limit (``upper``: max_q_mvar, else min_q_mvar): each becomes an sgen with its
    P (p_mw * scaling) and that Q, the gen is taken out of service (a PQ bus, as
    pandapower's ``enforce_q_lims`` makes it; starting the inner power flows with it as a
    PV bus at a far-off slack voltage could diverge)."""
    gen = net.gen
    lk = model.topology.bus_lookup[gen.bus.values.astype(np.int64)]
    on = gen.in_service.values.astype(bool) & (lk < model.n_bus)
    default = float(net["_options"].get("q_lim_default", 1e9))
    for p, up in zip(pos, upper, strict=True):
        rows = gen.index[on & (lk == model.topology.pv_bus[p])]
        column = "max_q_mvar" if up else "min_q_mvar"
        q = gen.loc[rows, column].astype(float).fillna(default if up else -default).values
        scale = gen.loc[rows, "scaling"].astype(float).values if "scaling" in gen else 1.0
        pp.create_sgens(
            net,
            gen.loc[rows, "bus"].values,
            p_mw=gen.loc[rows, "p_mw"].astype(float).values * scale,
            q_mvar=q,
            name=[f"gen {r} at its Q limit" for r in rows],
        )
        net.gen.loc[rows, "in_service"] = False


def _given_slack_buses(net: pandapowerNet, model: IslandModel, slack_bus) -> np.ndarray:
    """The ``slack_bus`` option, one pandapower bus per island (validated)."""
    buses = np.atleast_1d(np.asarray(slack_bus, dtype=object))
    if len(buses) != model.n_island:
        raise DroopInputError(
            f"option 'slack_bus': the net has {model.n_island} energised island(s); give "
            f"{'one bus index' if model.n_island == 1 else 'one bus index per island'} "
            f"(got {slack_bus!r})",
            column="slack_bus",
        )
    out = np.empty(model.n_island, dtype=np.int64)
    seen = set()
    for b in buses:
        ok_type = isinstance(b, (int, np.integer)) and not isinstance(b, (bool, np.bool_))
        if not ok_type or int(b) not in net.bus.index:
            raise DroopInputError(
                f"option 'slack_bus': {b!r} is not a bus index of net.bus", column="slack_bus"
            )
        lk = int(model.topology.bus_lookup[int(b)])
        if not bool(net.bus.in_service.at[int(b)]) or lk >= model.n_bus:
            raise DroopInputError(
                f"option 'slack_bus': bus {int(b)} is out of service or not "
                "energised (no droop unit in its island)",
                column="slack_bus",
            )
        isl = int(model.topology.bus_island[lk])
        if isl in seen:
            raise DroopInputError(
                f"option 'slack_bus': two slack buses in island {isl}; give one bus per island",
                column="slack_bus",
            )
        seen.add(isl)
        out[isl] = int(b)
    return out


def _element_islands(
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


def _bus_rows(model: IslandModel, work: pandapowerNet) -> np.ndarray:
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


def _search_interval(model: IslandModel, options: dict) -> tuple[np.ndarray, np.ndarray]:
    """[V_lb, V_ub] [pu] of each island's slack voltage bisection."""
    ni = model.n_island
    lo = np.full(ni, np.inf)
    hi = np.full(ni, -np.inf)
    np.minimum.at(lo, model.units.island, model.units.vm_ref)
    np.maximum.at(hi, model.units.island, model.units.vm_ref)
    none = ~np.isfinite(lo)  # an island without droop unit (grid-connected): unused
    lo[none], hi[none] = 1.0, 1.0
    lo -= VM_SEARCH_MARGIN_PU
    hi += VM_SEARCH_MARGIN_PU
    for name, arr in (("vm_min_pu", lo), ("vm_max_pu", hi)):
        value = options.get(name)
        if value is None:
            continue
        if (
            isinstance(value, bool)
            or not isinstance(value, numbers.Real)
            or not np.isfinite(value)
            or value <= 0
        ):
            raise DroopInputError(
                f"option '{name}': must be a finite number > 0 [pu] or None, got {value!r}",
                column=name,
            )
        arr[:] = float(value)
    if np.any(lo >= hi):
        raise DroopInputError(
            f"options 'vm_min_pu' < 'vm_max_pu' required, got [{lo.min():g}, {hi.max():g}] pu",
            column="vm_min_pu",
        )
    return lo, hi


class _WorkingNet:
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
        self.zip = _ZipRewrite(work, model)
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
                    _set(work.load, column, self.dep_rows, np.zeros(len(self.dep_rows)))
            _set(work.load, "scaling", self.dep_rows, np.ones(len(self.dep_rows)))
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
        self.element_island = _element_islands(net, model, self.scaler)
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
            tolerance_mva=options["tolerance_mva"],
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
        self.n_pf = 0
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
            _set(load, value, rows, load[value].values[rows].astype(float) * rest)
            with np.errstate(divide="ignore", invalid="ignore"):
                share = np.where(rest > 0, 100.0 * ci / rest, 0.0)
            _set(load, f"const_i_{part}_percent", rows, share)
            _set(load, f"const_z_{part}_percent", rows, np.zeros(len(rows)))
        pp_bus = model.ppci_to_pp_bus()[buses]
        n = len(pp_bus)
        idx = pp.create_shunts(
            work,
            pp_bus,
            q_mvar=np.zeros(n),
            p_mw=np.zeros(n),
            vn_kv=work.bus.vn_kv.loc[pp_bus].values,
            name=[f"nested series R-L loads {b}" for b in pp_bus],
        )
        return work.shunt.index.get_indexer(idx)

    def run(
        self, f: np.ndarray, p_pu: np.ndarray, q_pu: np.ndarray, vm_sb: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One pandapower power flow at island frequencies ``f`` [Hz], droop injections
        ``p_pu``, ``q_pu`` and slack voltages ``vm_sb`` [pu].

        Returns (V [pu, model ppci order, angle 0 at each island's reference bus],
        P_sb [MW], Q_sb [MVAr]) per island.
        """
        model, work = self.model, self.work
        if self.f_applied is None or np.any(f != self.f_applied):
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
                _set(work.shunt, "p_mw", self.rl_shunts, y.real)
                _set(work.shunt, "q_mvar", self.rl_shunts, y.imag)
            self.f_applied = f.copy()
        base = model.base_mva
        p_mw, q_mvar = p_pu * base, q_pu * base
        _set(work.sgen, "p_mw", self.sgen_pos, p_mw)
        _set(work.sgen, "q_mvar", self.sgen_pos, q_mvar)
        _set(work.ext_grid, "vm_pu", self.eg_pos, vm_sb[self.temp])
        # dependent loads: constant power at the last voltages and f, repeated until the
        # voltages stop moving, so that each flow is the model's fixed point at (f, P, Q)
        for _ in range(_DEP_MAX_PASSES if len(self.dep_rows) else 1):
            s_dep = None
            if len(self.dep_rows):
                draw = model.loads.dependent_loads(self.vm_last, f) * base
                _set(work.load, "p_mw", self.dep_rows, draw.real)
                _set(work.load, "q_mvar", self.dep_rows, draw.imag)
                s_dep = np.bincount(
                    model.loads.dep_bus, weights=draw.real, minlength=model.n_bus
                ) + 1j * np.bincount(model.loads.dep_bus, weights=draw.imag, minlength=model.n_bus)
            self.zip.update(p_mw, q_mvar, s_dep)
            init = "results" if self.n_pf else self.first_init
            self.n_pf += 1
            pp.runpp(work, init=init, **self.pf_kwargs)
            if self.bus_rows is None:
                self.bus_rows = _bus_rows(model, work)
            row = self.bus_rows
            ppc_bus = work["_ppc"]["bus"]
            vm = ppc_bus[row, VM].real
            moved = np.max(np.abs(vm - self.vm_last)) if len(vm) else 0.0
            self.vm_last = vm.copy()
            if moved < _DEP_VM_TOL:
                break
        if len(self.gvfix_u):
            self.q_gvfix = work.res_gen.q_mvar.loc[self.gvfix_gens].values / base
        V = ppc_bus[row, VM].real * np.exp(1j * np.deg2rad(ppc_bus[row, VA].real))
        V *= np.exp(1j * (model.topology.ref_va - np.angle(V[model.topology.ref_bus])))[
            model.topology.bus_island
        ]
        # the slack's injection, from the model at the solved voltages (pandapower's
        # res_ext_grid counts the loads at the slack bus at their 1 pu power, ignoring their
        # voltage dependence, which would bias both loops when a ZIP load sits there)
        s_sb = model.bus_residual(V, f, p_pu, q_pu)[self.slack_ppci] * base
        return V, s_sb.real - self.p_gen_slack, s_sb.imag


# ---------------------------------------------------------------------- the loops
def _island_max(values: np.ndarray, island: np.ndarray, n: int) -> np.ndarray:
    out = np.zeros(n)
    np.maximum.at(out, island, values)
    return out


def solve_nested(net: pandapowerNet, model: IslandModel, options: dict) -> Solution:
    """Solve the islanded power flow by the study's nested loops (module docstring).

    With ``enforce_q_lims``, a gen that carried an island's temporary slack and ends
    beyond a Q limit (by more than ``tol_q_mvar``) is pinned at that limit (PQ, as
    pandapower's ``enforce_q_lims`` does, one way) on a private copy of the net and the
    loops run again, the slack at the next gen of the island or, if none, at the default
    bus with the bisection; the other gens are limited by the inner ``pandapower.runpp``.

    Args:
        net: the user's net (read only; all power flows run on a private deep copy).
        model: the island model of ``net`` (the same as the Newton solver's).
        options: the merged ``runpp_droop`` options; used here: ``k`` (damping >= 1),
            ``slack_bus``, ``tol_p_mw`` [MW], ``tol_q_mvar`` [MVAr], ``tol_vm_pu`` [pu],
            ``vm_min_pu``/``vm_max_pu`` [pu] (V_sb search interval, None = default),
            ``max_iteration``, ``max_outer_iteration``, ``tolerance_mva``, ``init`` and the
            pandapower options (``trafo_model``, ...).

    Returns:
        A :class:`~pp_islanded.solution.Solution`; ``iterations`` is the number of inner
        ``pandapower.runpp`` calls, ``history`` has one row per inner power flow.
    """
    pinned = np.zeros(len(model.topology.pv_bus), dtype=bool)
    work = net
    runs: list[Solution] = []
    base_model = model
    while True:
        sol = _solve_nested_once(work, base_model, options, pinned)
        runs.append(sol)
        if base_model.secondary.any:  # the set-points as shifted by the solved signals
            model = base_model.with_secondary_signal(sol.extra["secondary_signal"])
        slack_pv = sol.extra["pv_slack"]
        slack_pv = slack_pv[slack_pv >= 0]
        if not options.get("enforce_q_lims") or not sol.converged or not len(slack_pv):
            break
        V, f = sol.V, sol.f_island
        p_d, q_d = model.droop_injection(
            np.abs(V), f, sol.p_state, sol.q_state, sol.extra["p_fix"], sol.extra["q_fix"]
        )[:2]
        q_b = model.bus_residual(V, f, p_d, q_d).imag[model.topology.pv_bus[slack_pv]]
        tol = float(options["tol_q_mvar"]) / model.base_mva
        over = q_b > model.topology.pv_qmax[slack_pv] + tol
        under = q_b < model.topology.pv_qmin[slack_pv] - tol
        if not (over | under).any():
            break
        if work is net:
            work = copy.deepcopy(net)
        hit = over | under
        _pin_gens(work, model, slack_pv[hit], over[hit])
        pinned[slack_pv[hit]] = True
    if len(runs) > 1:
        sol.iterations = sum(r.iterations for r in runs)
        sol.history = pd.concat([r.history for r in runs], ignore_index=True)
        sol.history.index.name = "iteration"
        sol.elapsed_s = sum(r.elapsed_s for r in runs)
    return sol


def _solve_nested_once(
    net: pandapowerNet, model: IslandModel, options: dict, pinned: np.ndarray
) -> Solution:
    """One run of the nested loops (:func:`solve_nested`), with the gens at the PV buses
    ``pinned`` (at a Q limit) not eligible for an island's temporary slack."""
    t0 = time.perf_counter()
    model.check_lossless_balance("nested")
    ni, base = model.n_island, model.base_mva
    k = float(options["k"])
    tol_p = float(options["tol_p_mw"])
    tol_q = float(options["tol_q_mvar"])
    tol_v = float(options["tol_vm_pu"])
    max_it = int(options["max_iteration"])
    max_q_it = 10 * max_it * math.ceil(k)
    max_outer = int(options.get("max_outer_iteration", 200))
    vfix_u, vfix_isl = _voltage_holding_units(model)
    slack_pp = _slack_buses(net, model, options.get("slack_bus"))
    # an island with a voltage-holding unit (nq = 0): the slack sits at its bus at vm_ref
    vfix_bus = working_buses(net, model)[model.units.bus[vfix_u]]  # internal bus with a Z_v
    moved = slack_pp[vfix_isl] != vfix_bus
    if options.get("slack_bus") is not None and moved.any():
        warnings.warn(
            f"option 'slack_bus' ignored in island(s) {vfix_isl[moved].tolist()}: "
            f"the temporary slack sits at the voltage-holding (nq = 0) unit's bus "
            f"{vfix_bus[moved].tolist()}",
            UserWarning,
            stacklevel=3,
        )
    slack_pp[vfix_isl] = vfix_bus
    has_vfix = np.zeros(ni, dtype=bool)
    has_vfix[vfix_isl] = True
    # an island (not grid-connected, no nq = 0 unit) with PV gens: the slack sits at its
    # first PV gen's bus at that gen's vm_pu (no bisection), the gens' fixed P is taken out
    # of the slack's P and their Q is free (the gen holds the voltage there)
    pv_first = _pv_slack(model, ~model.topology.grid & ~has_vfix, pinned)
    pv_isl = np.flatnonzero(pv_first >= 0)
    pv_bus_pp = model.ppci_to_pp_bus()[model.topology.pv_bus[pv_first[pv_isl]]]
    moved = slack_pp[pv_isl] != pv_bus_pp
    if options.get("slack_bus") is not None and moved.any():
        warnings.warn(
            f"option 'slack_bus' ignored in island(s) {pv_isl[moved].tolist()}: "
            f"the temporary slack sits at the gen bus {pv_bus_pp[moved].tolist()}",
            UserWarning,
            stacklevel=3,
        )
    slack_pp[pv_isl] = pv_bus_pp
    has_pv = np.zeros(ni, dtype=bool)
    has_pv[pv_isl] = True
    lo, hi = _search_interval(model, options)
    # Q loop tolerance: the loop's residual must not flip the sign of Q_sb the bisection
    # reads: sum_d |Q_dg - Q_d| <= tol_v * sum_d 1/nq_d  <=  tol_q / 10
    s_mvar_per_pu = np.bincount(model.units.island, weights=base * model.units.inv_nq, minlength=ni)
    with np.errstate(divide="ignore"):
        tol_v_eff = np.minimum(tol_v, 0.1 * tol_q / s_mvar_per_pu)
    hi_start = hi.copy()
    gvfix_u = np.flatnonzero(model.units.vfix & model.topology.grid[model.units.island])
    wn = _WorkingNet(net, model, options, slack_pp, gvfix_u)
    wn.p_gen_slack[pv_isl] = model.topology.pv_p[pv_first[pv_isl]] * base

    sec = model.secondary.any
    restorable = np.zeros(ni, dtype=bool)
    base_model, signal = model, np.zeros(ni)  # the secondary signals s_k: solver state
    if sec:  # secondary control: s_k of the lossless balance at the target f_t
        s_k, restorable = model.secondary_balance(model.lossless_demand())
        signal = model.secondary.signal(s_k)
        model = base_model.with_secondary_signal(signal)
    f, _, p_fix = model.balance_frequency(model.lossless_demand(), return_p_fix=True)
    if options.get("init") == "flat":
        f = np.where(model.units.island_iso >= 0, f, model.f_nom)
    f = np.where(restorable, model.secondary.f_target, f)
    # grid-connected islands: f = net.f_hz, their ext_grid is the slack (no P loop sharing,
    # no bisection); only the Q loop runs there (the units' Q-V laws, a fixed point on |V|)
    grid = model.topology.grid
    vsb = hi.copy()
    vsb[vfix_isl] = model.units.vm_ref[vfix_u]
    sl_ref = ~model.topology.slack_extra
    vsb[model.topology.slack_island[sl_ref]] = model.topology.slack_vm[sl_ref]
    vsb[pv_isl] = model.topology.pv_vm[pv_first[pv_isl]]
    q_fix = np.where(model.units.vfix, model.units.q_ref, np.nan)
    start = model.limit_droop(*model.droop_pq(vsb[model.topology.bus_island], f, p_fix, q_fix))
    p_d, q_d = start.p, start.q

    def vfix_q(q_now: np.ndarray, q_sb: np.ndarray) -> np.ndarray:
        """Q [pu] of the nq = 0 units: their injection plus their island slack's Q (the
        slack sits at their bus; in a grid-connected island: plus their gen's Q; NaN for
        the other units)."""
        out = np.where(model.units.vfix, q_now + q_sb[model.units.island] / base, np.nan)
        out[gvfix_u] = q_now[gvfix_u] + wn.q_gvfix
        return out

    history: list[dict] = []
    state = {
        "V": vsb[model.topology.bus_island].astype(complex),
        "f": f.copy(),
        "p_sb": np.full(ni, np.inf),
        "q_sb": np.full(ni, np.inf),
    }

    def power_flow(loop: str):
        V, p_sb, q_sb = wn.run(f, p_d, q_d, vsb)
        F = _with_gens(model, mismatch(model, V, f, p_fix=p_fix, q_fix=vfix_q(q_d, q_sb))[0])
        mis = float(np.max(np.maximum(np.abs(F.real), np.abs(F.imag)))) * base
        extra = {
            "loop": loop,
            "vm_slack_pu": float(vsb[0]),
            "p_slack_mw": float(p_sb[0]),
            "q_slack_mvar": float(q_sb[0]),
        }
        if ni > 1:
            for i in range(ni):
                extra.update(
                    {
                        f"vm_slack_pu_{i}": float(vsb[i]),
                        f"p_slack_mw_{i}": float(p_sb[i]),
                        f"q_slack_mvar_{i}": float(q_sb[i]),
                    }
                )
        history.append(
            history_row(wn.n_pf - 1, f, p_d * base, q_d * base, model.units.index, mis, **extra)
        )
        state.update(V=V, f=f.copy(), p_sb=p_sb, q_sb=q_sb)
        return V, p_sb, q_sb

    converged = False
    message = ""
    outer = 0
    try:
        while True:
            if outer >= max_outer:
                message = (
                    f"no convergence after {max_outer} outer iterations "
                    f"(max_outer_iteration; bisection of the slack voltage)"
                )
                break
            outer += 1
            # -- P loop: share the slack's active power, update f
            saturated = np.zeros(ni, dtype=bool)  # every unit at a P limit, P_sb left over
            for n_p in range(max_it + 1):
                V, p_sb, q_sb = power_flow("p")
                open_p = (np.abs(p_sb) >= tol_p) & ~saturated & ~grid
                if not open_p.any():
                    break
                if n_p == max_it:
                    message = f"P loop: |P_slack| >= tol_p_mw after {max_it} power flows"
                    raise _StopError
                demand = np.bincount(model.units.island, weights=p_d, minlength=ni) + p_sb / base
                if sec:  # share P_sb among the participants by alpha at f = f_t
                    s_k, restorable = model.secondary_balance(demand)
                    signal = model.secondary.signal(np.where(open_p, s_k, signal))
                    model = base_model.with_secondary_signal(signal)
                f_new, shortfall, p_fix_new = model.balance_frequency(demand, return_p_fix=True)
                f_new = np.where(restorable, model.secondary.f_target, f_new)
                f = np.where(open_p, f_new, f)
                p_fix = np.where(open_p[model.units.island], p_fix_new, p_fix)
                saturated |= open_p & (shortfall != 0)
                p_d = model.limit_droop(*model.droop_pq(np.abs(V), f, p_fix)).p
            # -- Q loop: damped droop update until the voltages settle
            vm_prev = np.abs(V)
            q_fix = vfix_q(q_d, q_sb)  # the slack's Q to the nq = 0 unit
            q_dg = model.limit_droop(*model.droop_pq(vm_prev, f, p_fix, q_fix)).q
            for n_q in range(max_q_it + 1):
                if n_q == max_q_it:
                    message = (
                        f"Q loop: bus voltages still change by >= tol_vm_pu after "
                        f"{max_q_it} power flows (damping k={k:g})"
                    )
                    raise _StopError
                q_d = q_d + (q_dg - q_d) / k
                V, p_sb, q_sb = power_flow("q")
                vm = np.abs(V)
                q_fix = vfix_q(q_d, q_sb)
                q_dg = model.limit_droop(*model.droop_pq(vm, f, p_fix, q_fix)).q
                dv = _island_max(np.abs(vm - vm_prev), model.topology.bus_island, ni)
                law = _island_max(np.abs(q_dg - q_d) * model.units.nq, model.units.island, ni)
                vm_prev = vm
                q_open = has_vfix & (np.abs(q_sb) >= 0.1 * tol_q)
                q_open[model.units.island[gvfix_u[np.abs(wn.q_gvfix) * base >= 0.1 * tol_q]]] = True
                if np.all(np.maximum(dv, law) < tol_v_eff) and not q_open.any():
                    break
            # -- outer check and bisection of the slack voltage
            open_q = (np.abs(q_sb) >= tol_q) & ~grid & ~has_pv  # a gen takes Q_sb there
            if not open_q.any() and np.all(np.abs(p_sb[~grid]) < tol_p):
                converged = True
                break
            short = saturated & ~open_q & (np.abs(p_sb) >= tol_p) & ~grid
            if short.any():  # every unit at its P limit and the slack still supplies P_sb
                i = int(np.flatnonzero(short)[0])
                p_units = float(p_d[model.units.island == i].sum()) * base
                raise island_infeasible(
                    i,
                    p_units + float(p_sb[i]),
                    p_units,
                    lossless=False,
                    algorithm="nested",
                    iterations=wn.n_pf,
                    f_hz=f,
                )
            open_q &= ~has_vfix  # V_sb = vm_ref of the nq = 0 unit: no bisection there
            open_q &= ~has_pv  # V_sb = vm_pu of the gen: no bisection there
            if not open_q.any():
                continue  # only the P loop or an nq = 0 island's Q loop is still open
            stuck = open_q & (q_sb < 0) & (vsb >= hi_start)
            if stuck.any():
                message = (
                    f"Q_slack < 0 at the top of the slack-voltage search interval "
                    f"({hi_start[stuck][0]:.4g} pu) in island "
                    f"{int(np.flatnonzero(stuck)[0])}: raise vm_max_pu"
                )
                break
            pos = open_q & (q_sb > 0)
            neg = open_q & (q_sb < 0)
            hi = np.where(pos, vsb, hi)
            lo = np.where(neg, vsb, lo)
            collapsed = open_q & (hi - lo <= 1e-13 * np.maximum(hi, 1.0))
            if collapsed.any():
                message = (
                    f"the slack-voltage bisection interval collapsed at "
                    f"{vsb[collapsed][0]:.6g} pu with Q_slack = "
                    f"{q_sb[collapsed][0]:.3g} MVAr: the solution lies outside "
                    f"[vm_min_pu, vm_max_pu] or tol_q_mvar is below the inner power "
                    f"flows' accuracy"
                )
                break
            vsb = np.where(open_q, 0.5 * (lo + hi), vsb)
    except _StopError:
        pass
    except IslandInfeasible:
        raise
    except LoadflowNotConverged as err:
        message = f"an inner pandapower power flow did not converge ({err})"

    V, f = state["V"], state["f"]  # the last power flow's state
    q_fix = vfix_q(q_d, state["q_sb"])
    F = _with_gens(model, mismatch(model, V, f, p_fix=p_fix, q_fix=q_fix)[0])
    absF = np.maximum(np.abs(F.real), np.abs(F.imag))
    finite = np.all(np.isfinite(absF))
    worst = int(np.argmax(np.where(np.isfinite(absF), absF, np.inf))) if model.n_bus else 0
    mis = float(absF[worst]) * base if model.n_bus else 0.0
    final = model.limit_droop(*model.droop_pq(np.abs(V), f, p_fix, q_fix))
    if converged:
        # every bus without slack or droop unit must balance in the model too
        plain = np.ones(model.n_bus, dtype=bool)
        plain[wn.slack_ppci] = False
        plain[model.units.bus] = False
        check_p = absF.copy()
        check_p[~plain] = np.abs(F.real[~plain])
        check_p[wn.slack_ppci] = 0.0
        limit = _CONSISTENCY_FACTOR * float(options["tolerance_mva"]) / base
        if not finite or np.any(check_p > limit):
            converged = False
            bad = int(np.argmax(check_p))
            pp_bad = int(model.ppci_to_pp_bus()[bad])
            where = f"bus {pp_bad}" if pp_bad >= 0 else f"an auxiliary bus (ppci {bad})"
            message = (
                f"pandapower's power flow on the frequency-scaled copy and the island "
                f"model disagree at {where} ({check_p[bad] * base:.3g} MVA): the net "
                f"holds an element the two do not model alike (e.g. an xward, whose "
                f"internal voltage source pandapower treats as a PV bus)"
            )
    if not converged:
        message += model.q_saturation_note(final.q_state, final.q)
    return Solution(
        V=V,
        f_island=np.asarray(f, dtype=float),
        converged=converged,
        iterations=wn.n_pf,
        max_mismatch_mva=mis,
        worst_bus=worst,
        history=history_frame(history),
        elapsed_s=time.perf_counter() - t0,
        algorithm="nested",
        message=message,
        p_state=final.p_state,
        q_state=final.q_state,
        extra={
            "p_fix": p_fix,
            "q_fix": np.where(model.units.vfix, final.q, np.nan),
            "outer_iterations": outer,
            "slack_bus": slack_pp,
            "vm_slack_pu": vsb,
            "search_interval_pu": (lo, hi),
            "p_slack_mw": state["p_sb"],
            "q_slack_mvar": state["q_sb"],
            "k": k,
            "secondary_signal": signal.copy(),
            "pv_slack": pv_first,
        },
    )


def _with_gens(model: IslandModel, F: np.ndarray) -> np.ndarray:
    """The model mismatch ``F`` [pu] with the ext_grids' and gens' injection: a slack bus of
    a grid-connected island balances (its P and Q are free), a PV bus keeps its P equation
    less its gens' fixed P (its Q is free: pandapower holds its voltage)."""
    if not len(model.topology.slack_bus) and not len(model.topology.pv_bus):
        return F
    F = F.copy()
    F[model.topology.slack_bus] = 0.0
    F[model.topology.pv_bus] = F[model.topology.pv_bus].real - model.topology.pv_p
    return F


class _StopError(Exception):
    """Internal: an iteration limit was reached (the message is set)."""
