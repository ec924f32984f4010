"""``diagnostic(net)``: what an islanded net holds and what would go wrong, before a solve.

Like ``pandapower.diagnostic`` (whose checks all fail on an islanded net for want of a
reference bus): per island (pandapower's topology, switches respected) its droop units,
their droop in percent of their rating, the demand against the units' limits and the
lossless frequency (the frequency at which the units' P-f laws add up to the island's
demand at 1 pu, losses and limits ignored), the voltage estimate of the units' Q-V laws
(the same for the reactive demand), the de-energised buses, and every refusal of the
validation ``runpp_droop`` runs (:mod:`pp_islanded.validate`, the island checks included;
each a :class:`~pp_islanded.exceptions.DroopInputError` message). The report is printed
and returned as a dict.
"""

from __future__ import annotations

import copy
import warnings

import numpy as np
import pandas as pd
from pandapower.auxiliary import pandapowerNet

from pp_islanded.engine import build_model
from pp_islanded.exceptions import DroopInputError
from pp_islanded.ppc.islands import bus_sets
from pp_islanded.results.plausibility import F_BAND_PERCENT
from pp_islanded.validate import check_isochronous_units, validation_refusals

#: Droop in percent of the rating outside which a unit is reported as unusual [%] (P-f and
#: Q-V alike).
DROOP_PERCENT_BAND = (0.5, 20.0)
#: Band of the estimated island voltage [pu] outside which the Q-V laws are reported.
VM_ESTIMATE_BAND = (0.9, 1.1)


def _num(tab: pd.DataFrame, column: str, default: float = np.nan) -> np.ndarray:
    if column not in tab:
        return np.full(len(tab), default)
    return pd.to_numeric(tab[column], errors="coerce").astype(float).values


def _on(net, table: str) -> pd.DataFrame:
    tab = net.get(table)
    if not isinstance(tab, pd.DataFrame) or not len(tab):
        return pd.DataFrame(columns=["bus"])
    on = tab.in_service.values.astype(bool) if "in_service" in tab else np.ones(len(tab), bool)
    return tab[on]


def _bus_demand(net, side: str = "p") -> pd.Series:
    """Active (``side`` "p", [MW]) or reactive ("q", [MVAr]) power demand at 1 pu per bus:
    consumers minus fixed injections (line charging and losses ignored)."""
    if side == "q":
        return _bus_q_demand(net)
    parts = []

    def add(table, p, sign=1.0):
        tab = _on(net, table)
        if len(tab):
            parts.append(pd.Series(sign * p(tab), index=tab.bus.values))

    def scaled(col):
        return lambda t: (
            np.nan_to_num(_num(t, col, 0.0)) * np.nan_to_num(_num(t, "scaling", 1.0), nan=1.0)
        )

    def phases(t):
        total = sum(np.nan_to_num(_num(t, f"p_{x}_mw", 0.0)) for x in "abc")
        return total * np.nan_to_num(_num(t, "scaling", 1.0), nan=1.0)

    def motor(t):
        eff = np.nan_to_num(_num(t, "efficiency_percent", 100.0), nan=100.0) / 100
        load = np.nan_to_num(_num(t, "loading_percent", 100.0), nan=100.0) / 100
        return (
            _num(t, "pn_mech_mw", 0.0)
            / eff
            * load
            * np.nan_to_num(_num(t, "scaling", 1.0), nan=1.0)
        )

    add("load", scaled("p_mw"))
    add("storage", scaled("p_mw"))
    add("asymmetric_load", phases)
    add("ward", lambda t: np.nan_to_num(_num(t, "ps_mw", 0.0)) + _num(t, "pz_mw", 0.0))
    add("motor", motor)
    add("sgen", scaled("p_mw"), -1.0)
    add("asymmetric_sgen", phases, -1.0)
    gen = _on(net, "gen")
    if len(gen):
        gen = gen[~gen.slack.fillna(False).astype(bool)] if "slack" in gen else gen
        parts.append(pd.Series(-scaled("p_mw")(gen), index=gen.bus.values))
    if not parts:
        return pd.Series(dtype=float)
    all_parts = pd.concat(parts)
    return all_parts.groupby(level=0).sum()


def _bus_q_demand(net) -> pd.Series:
    """Reactive power demand [MVAr] at 1 pu per bus: loads, storage, shunts and wards
    minus sgens (the ones whose Q is given; gens hold a voltage and are left out)."""
    parts = []

    def scaled(col):
        return lambda t: (
            np.nan_to_num(_num(t, col, 0.0)) * np.nan_to_num(_num(t, "scaling", 1.0), nan=1.0)
        )

    for table, q, sign in (
        ("load", scaled("q_mvar"), 1.0),
        ("storage", scaled("q_mvar"), 1.0),
        ("shunt", lambda t: np.nan_to_num(_num(t, "q_mvar", 0.0)) * _num(t, "step", 1.0), 1.0),
        ("ward", lambda t: np.nan_to_num(_num(t, "qs_mvar", 0.0)) + _num(t, "qz_mvar", 0.0), 1.0),
        ("sgen", scaled("q_mvar"), -1.0),
    ):
        tab = _on(net, table)
        if len(tab):
            parts.append(pd.Series(sign * np.nan_to_num(q(tab)), index=tab.bus.values))
    if not parts:
        return pd.Series(dtype=float)
    return pd.concat(parts).groupby(level=0).sum()


def _unit_rows(droop: pd.DataFrame, f_nom: float) -> list[dict]:
    mp, nq = _num(droop, "mp_hz_per_mw"), _num(droop, "nq_pu_per_mvar")
    rating = _num(droop, "sn_mva")
    rating = np.where(np.isfinite(rating) & (rating > 0), rating, _num(droop, "p_max_mw"))
    rows = []
    for i, d in enumerate(droop.index):
        s = rating[i] if np.isfinite(rating[i]) and rating[i] > 0 else np.nan
        rows.append(
            {
                "droop": int(d),
                "bus": int(droop.bus.iat[i]),
                "mp_hz_per_mw": float(mp[i]),
                "nq_pu_per_mvar": float(nq[i]),
                "rating_mva": float(s),
                "p_droop_percent": float(mp[i] * s / f_nom * 100.0),
                "q_droop_percent": float(nq[i] * s * 100.0),
            }
        )
    return rows


def _law_balance(gain: np.ndarray, ref: np.ndarray, offset: np.ndarray, demand: float) -> float:
    """x at which the units' linear laws sum to ``demand``: sum_d (offset_d + (ref_d - x) /
    gain_d) = demand; a unit with gain 0 holds its ``ref``."""
    hold = gain == 0
    if hold.any():
        return float(ref[hold][0])
    if not len(gain) or not np.isfinite(gain).all():
        return float("nan")
    inv = 1.0 / gain
    return float((np.sum(offset + ref * inv) - demand) / np.sum(inv))


def lossless_frequency(droop: pd.DataFrame, demand_mw: float) -> float:
    """The frequency [Hz] at which the units' laws sum to ``demand_mw``, without losses and
    limits: sum_d (p_ref_d + (f_ref_d - f) / mp_d) = demand; an isochronous unit (mp = 0)
    holds its f_ref_hz."""
    mp, f_ref, p_ref = (_num(droop, c) for c in ("mp_hz_per_mw", "f_ref_hz", "p_ref_mw"))
    return _law_balance(mp, f_ref, p_ref, demand_mw)


def lossless_voltage(droop: pd.DataFrame, demand_mvar: float) -> float:
    """The voltage [pu] at which the units' Q-V laws sum to ``demand_mvar`` with one
    voltage at every unit (network drops, losses and limits ignored): sum_d (q_ref_d +
    (vm_ref_d - V) / nq_d) = demand; a voltage-holding unit (nq = 0) holds its vm_ref_pu.
    A value <= 0 means the laws cannot supply the demand at any voltage."""
    nq, vm_ref, q_ref = (_num(droop, c) for c in ("nq_pu_per_mvar", "vm_ref_pu", "q_ref_mvar"))
    return _law_balance(nq, vm_ref, q_ref, demand_mvar)


def _voltage_problems(units: pd.DataFrame, q_demand: float, v0: float) -> list[str]:
    """The Q-V side of an island: the estimated voltage outside :data:`VM_ESTIMATE_BAND`
    (or collapsed) and a reactive demand beyond the units' Q limits."""
    problems = []
    lo, hi = VM_ESTIMATE_BAND
    if np.isfinite(v0) and v0 <= 0:
        problems.append(
            f"the units' Q-V droop laws cannot supply the reactive demand {q_demand:.6g} MVAr "
            f"at any voltage (estimate {v0:.4g} pu): voltage collapse; nq_pu_per_mvar too "
            f"large or q_ref_mvar too low (expected: an estimate within [{lo:g}, {hi:g}] pu)"
        )
    elif np.isfinite(v0) and not lo <= v0 <= hi:
        problems.append(
            f"estimated voltage {v0:.4g} pu from the units' Q-V droop laws (reactive demand "
            f"{q_demand:.6g} MVAr) outside the expected [{lo:g}, {hi:g}] pu: check "
            "nq_pu_per_mvar, q_ref_mvar and vm_ref_pu"
        )
    q_max = np.nan_to_num(_num(units, "q_max_mvar"), nan=np.inf).sum()
    q_min = np.nan_to_num(_num(units, "q_min_mvar"), nan=-np.inf).sum()
    if q_demand > q_max:
        problems.append(
            f"reactive demand {q_demand:.6g} MVAr above the units' sum of q_max_mvar "
            f"{q_max:.6g}: no unit would be left to set the voltage"
        )
    if q_demand < q_min:
        problems.append(
            f"reactive demand {q_demand:.6g} MVAr below the units' sum of q_min_mvar "
            f"{q_min:.6g}: no unit would be left to set the voltage"
        )
    return problems


def _droop_problems(unit_rows: list[dict]) -> list[str]:
    """Units whose P-f or Q-V droop lies outside :data:`DROOP_PERCENT_BAND` of their
    rating."""
    lo, hi = DROOP_PERCENT_BAND
    problems = []
    for u in unit_rows:
        for key, law, column in (
            ("p_droop_percent", "P-f", "mp_hz_per_mw"),
            ("q_droop_percent", "Q-V", "nq_pu_per_mvar"),
        ):
            pct = u[key]
            if np.isfinite(pct) and pct > 0 and not lo <= pct <= hi:
                problems.append(
                    f"droop {u['droop']}: {law} droop {pct:.3g} % of its rating, expected "
                    f"{lo:g}..{hi:g} % (check {column} and the rating)"
                )
    return problems


def _island(
    net, buses: set, droop: pd.DataFrame, demand: pd.Series, f_nom: float, q_dem: pd.Series
) -> dict:
    units = droop[droop.bus.isin(buses)]
    slack = [int(i) for i in _on(net, "ext_grid").index[_on(net, "ext_grid").bus.isin(buses)]]
    p_demand = float(demand.reindex(sorted(buses)).fillna(0.0).sum())
    q_demand = float(q_dem.reindex(sorted(buses)).fillna(0.0).sum())
    v0 = float("nan") if slack else lossless_voltage(units, q_demand)
    p_min = np.nan_to_num(_num(units, "p_min_mw"), nan=-np.inf).sum()
    p_max = np.nan_to_num(_num(units, "p_max_mw"), nan=np.inf).sum()
    f0 = f_nom if slack else lossless_frequency(units, p_demand)
    problems = []
    if not slack and not (np.isfinite(f0) and f0 > 0):
        problems.append(f"lossless frequency {f0:.6g} Hz <= 0: mp_hz_per_mw too large")
    elif abs(f0 - f_nom) > F_BAND_PERCENT / 100 * f_nom:
        problems.append(f"lossless frequency {f0:.6g} Hz more than {F_BAND_PERCENT:g} % off")
    if p_demand > p_max:
        problems.append(f"demand {p_demand:.6g} MW above the units' sum of p_max_mw {p_max:.6g}")
    if p_demand < p_min:
        problems.append(f"demand {p_demand:.6g} MW below the units' sum of p_min_mw {p_min:.6g}")
    if not slack:
        problems.extend(_voltage_problems(units, q_demand, v0))
    unit_rows = _unit_rows(units, f_nom)
    problems.extend(_droop_problems(unit_rows))
    return {
        "buses": sorted(int(b) for b in buses),
        "droop_units": unit_rows,
        "ext_grids": slack,
        "demand_mw": p_demand,
        "p_min_sum_mw": float(p_min),
        "p_max_sum_mw": float(p_max),
        "lossless_f_hz": float(f0),
        "q_demand_mvar": q_demand,
        "lossless_vm_pu": v0,
        "problems": problems,
    }


def refusals(net: pandapowerNet) -> list[DroopInputError]:
    """Every refusal of the validation :func:`~pp_islanded.runpp_droop` runs, not only the
    first: :func:`~pp_islanded.validate.validation_refusals` and, where that passes, the
    island checks of the model's builders (:func:`~pp_islanded.build_model` on a copy of
    ``net``) and every further isochronous unit of an island
    (:func:`~pp_islanded.validate.check_isochronous_units`, one unit at a time).

    Returns:
        The errors, in the order ``runpp_droop`` would meet them (the first is the one it
        raises); empty: ``runpp_droop`` refuses nothing.
    """
    found = validation_refusals(net)
    if found:
        return found
    work = copy.deepcopy(net)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            build_model(work)
        except DroopInputError as err:
            found.append(err)
        components = bus_sets(work)
    droop = _on(work, "droop")
    if not len(droop):
        return found
    island = np.full(len(droop), -1)
    held = np.zeros(len(components), dtype=bool)  # islands whose frequency a slack holds
    slack_bus = set(_on(work, "ext_grid").bus)
    gen = _on(work, "gen")
    if len(gen) and "slack" in gen:
        slack_bus |= set(gen.bus[gen.slack.fillna(False).astype(bool)])
    for k, buses in enumerate(components):
        island[droop.bus.isin(buses).values] = k
        held[k] = bool(buses & slack_bus)
    iso = (_num(droop, "mp_hz_per_mw") == 0) & (island >= 0) & ~held[island]
    index = droop.index.values
    while True:  # the builder's check, repeated without each unit it refused
        try:
            check_isochronous_units(index, iso, island)
            break
        except DroopInputError as err:
            if all(str(err) != str(e) for e in found):
                found.append(err)
            iso &= index != err.row
    return found


def diagnostic(net: pandapowerNet, report: bool = True) -> dict:
    """Check an islanded net and report per island (like ``pandapower.diagnostic``).

    Args:
        net: the pandapower net with its ``droop`` table (not changed).
        report: print the report.

    Returns:
        ``{"validation": the first refusal's message or None, "refusals": every refusal's
        message (:func:`refusals`), "islands": [per island: buses, droop_units (index, bus,
        gains, rating_mva, p_droop_percent, q_droop_percent), ext_grids, demand_mw (at 1 pu,
        sgens and gens subtracted), p_min_sum_mw, p_max_sum_mw, lossless_f_hz,
        q_demand_mvar (at 1 pu), lossless_vm_pu (:func:`lossless_voltage`), problems],
        "deenergised_buses": [...]}``.
    """
    refused = [str(err) for err in refusals(net)]
    droop = _on(net, "droop") if "droop" in net else pd.DataFrame(columns=["bus"])
    f_nom = float(net.f_hz)
    islands, dead = [], []
    try:
        demand, q_demand = _bus_demand(net), _bus_demand(net, "q")
        slack_bus = set(_on(net, "ext_grid").bus)
        for buses in bus_sets(net):
            if droop.bus.isin(buses).any() or buses & slack_bus:
                islands.append(_island(net, buses, droop, demand, f_nom, q_demand))
            else:
                dead.extend(sorted(int(b) for b in buses))
    except Exception:  # noqa: BLE001 - tables too broken for the islands: the refusals say why
        if not refused:
            raise
        islands, dead = [], []
    out = {
        "validation": refused[0] if refused else None,
        "refusals": refused,
        "islands": islands,
        "deenergised_buses": sorted(dead),
    }
    if report:
        print(format_report(out))
    return out


def format_report(result: dict) -> str:
    """The text of a :func:`diagnostic` result."""
    lines = ["pp_islanded diagnostic"]
    refused = result.get("refusals") or ([result["validation"]] if result["validation"] else [])
    if refused:
        lines.append(f"validation: refused ({len(refused)})")
        lines.extend(f"  refused: {message}" for message in refused)
    else:
        lines.append("validation: passes")
    for k, isl in enumerate(result["islands"]):
        lines.append(
            f"island {k}: {len(isl['buses'])} buses, {len(isl['droop_units'])} droop units, "
            f"{len(isl['ext_grids'])} ext_grids; demand {isl['demand_mw']:.6g} MW (units' "
            f"limits [{isl['p_min_sum_mw']:.6g}, {isl['p_max_sum_mw']:.6g}] MW); lossless "
            f"f = {isl['lossless_f_hz']:.6g} Hz"
            + (
                f"; reactive demand {isl['q_demand_mvar']:.6g} MVAr, estimated voltage "
                f"{isl['lossless_vm_pu']:.4g} pu"
                if np.isfinite(isl.get("lossless_vm_pu", np.nan))
                else ""
            )
        )
        for u in isl["droop_units"]:
            rated = (
                f"rating {u['rating_mva']:.4g} MVA, droop {u['p_droop_percent']:.3g} % (P-f) / "
                f"{u['q_droop_percent']:.3g} % (Q-V)"
                if np.isfinite(u["rating_mva"])
                else "no rating (sn_mva, p_max_mw)"
            )
            lines.append(
                f"  droop {u['droop']} at bus {u['bus']}: mp {u['mp_hz_per_mw']:.4g} Hz/MW, "
                f"nq {u['nq_pu_per_mvar']:.4g} pu/MVAr, {rated}"
            )
        lines.extend(f"  problem: {p}" for p in isl["problems"])
    dead = result["deenergised_buses"]
    lines.append(f"de-energised buses: {dead if dead else 'none'}")
    return "\n".join(lines)
