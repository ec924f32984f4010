"""Frequency scaling of a pandapower net: reactances and susceptances at f (nested method).

:class:`FrequencyScaler` rewrites, in place, the X and B columns of a net from their values at
f_nom with :func:`pp_islanded.model.frequency_factor` (positive reactance or susceptance ~ f,
negative ~ 1/f); :func:`scale_net_to_frequency` returns a rescaled deep copy.
"""

from __future__ import annotations

import copy

import numpy as np
import pandas as pd
from pandapower.auxiliary import pandapowerNet

from pp_islanded.model import frequency_factor
from pp_islanded.validate.nested import check_scalable


def flag(series: pd.Series) -> np.ndarray:
    """A boolean column with NaN/None read as False."""
    return series.astype(object).where(series.notna(), False).astype(bool).values


def set_column(table: pd.DataFrame, column: str, pos: np.ndarray, values: np.ndarray) -> None:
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
        check_scalable(net)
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

    # -- preparation
    @staticmethod
    @staticmethod
    def _resolve_shunt_steps(net: pandapowerNet) -> None:
        """Replace shunts with ``step_dependency_table`` by their fixed q, p at the step."""
        s = net.shunt
        if not len(s) or "step_dependency_table" not in s:
            return
        dep = flag(s.step_dependency_table)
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
                set_column(net[table], column, rows, values)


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
