"""Shared test networks (built in code; their parameters are realistic LV/MV values)."""

from __future__ import annotations

import copy
import json
import os

import pandapower as pp
import pandas as pd
import pytest
from helpers import fresh
from hypothesis import HealthCheck, settings
from pandapower.io_utils import PPJSONEncoder, to_serializable

import pp_islanded as ppi

# hypothesis profiles of the property tests: "ci" (default) keeps the run short,
# HYPOTHESIS_PROFILE=thorough draws many more cases for local use
# "ci" is derandomized: every CI run draws the same cases, so a red run is reproducible
# and a green one cannot turn red by chance; "thorough" draws new ones each run
settings.register_profile(
    "ci",
    max_examples=10,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile(
    "thorough", max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


def meshed_mv_lv_net() -> pp.pandapowerNet:
    """A fresh copy of :func:`_meshed_mv_lv_net` (built once per process)."""
    return fresh(_meshed_mv_lv_net)


def _meshed_mv_lv_net() -> pp.pandapowerNet:
    """A meshed 20 kV ring with cable capacitance, a 20/0.4 kV transformer with
    magnetising current, an LV feeder, a capacitor bank and a reactor (``net.shunt``), mixed
    ZIP loads and three droop units with different f_ref, p_ref, q_ref, vm_ref."""
    net = pp.create_empty_network(sn_mva=1.0, f_hz=50.0)
    mv = [pp.create_bus(net, 20.0, name=f"MV{i}") for i in range(5)]
    lv = [pp.create_bus(net, 0.4, name=f"LV{i}") for i in range(4)]
    for a, b, km in [(0, 1, 2.0), (1, 2, 1.5), (2, 3, 2.5), (3, 4, 1.0), (4, 0, 3.0), (1, 3, 2.0)]:
        pp.create_line_from_parameters(
            net,
            mv[a],
            mv[b],
            km,
            r_ohm_per_km=0.161,
            x_ohm_per_km=0.117,
            c_nf_per_km=273.0,
            max_i_ka=0.36,
        )
    pp.create_transformer_from_parameters(
        net,
        mv[2],
        lv[0],
        sn_mva=0.63,
        vn_hv_kv=20.0,
        vn_lv_kv=0.4,
        vkr_percent=1.2,
        vk_percent=6.0,
        pfe_kw=1.4,
        i0_percent=0.8,
        shift_degree=150.0,
    )
    for a, b in [(0, 1), (1, 2), (2, 3)]:
        pp.create_line_from_parameters(
            net,
            lv[a],
            lv[b],
            0.1,
            r_ohm_per_km=0.206,
            x_ohm_per_km=0.080,
            c_nf_per_km=210.0,
            max_i_ka=0.27,
        )
    pp.create_load(net, mv[1], p_mw=0.8, q_mvar=0.25)
    pp.create_load(net, mv[3], p_mw=0.6, q_mvar=0.2, const_z_p_percent=40, const_i_q_percent=30)
    pp.create_load(net, mv[3], p_mw=0.3, q_mvar=0.05)  # mixes with the ZIP load at MV3
    pp.create_load(net, mv[4], p_mw=0.5, q_mvar=0.1, const_i_p_percent=100)
    pp.create_load(net, lv[2], p_mw=0.12, q_mvar=0.04)
    pp.create_load(net, lv[3], p_mw=0.10, q_mvar=0.03, const_z_p_percent=100, const_z_q_percent=100)
    pp.create_sgen(net, lv[1], p_mw=0.05, q_mvar=0.0)
    pp.create_shunt(net, mv[4], q_mvar=-0.3, p_mw=0.001)  # capacitor bank
    pp.create_shunt(net, mv[0], q_mvar=0.1)  # reactor
    ppi.create_droop(net, mv[0], mp_hz_per_mw=0.5, nq_pu_per_mvar=0.05, f_ref_hz=50.5, name="G0")
    ppi.create_droop(
        net,
        mv[2],
        mp_hz_per_mw=0.8,
        nq_pu_per_mvar=0.08,
        p_ref_mw=0.2,
        q_ref_mvar=0.05,
        f_ref_hz=50.3,
        vm_ref_pu=1.02,
        name="G1",
    )
    ppi.create_droop(
        net, lv[3], mp_hz_per_mw=4.0, nq_pu_per_mvar=0.5, f_ref_hz=50.2, vm_ref_pu=1.01, name="G2"
    )
    return net


def two_island_net() -> pp.pandapowerNet:
    """A fresh copy of :func:`_two_island_net` (built once per process)."""
    return fresh(_two_island_net)


def _two_island_net() -> pp.pandapowerNet:
    """Two LV feeders joined by an open switch, each with its own droop units."""
    net = pp.create_empty_network(sn_mva=1.0, f_hz=50.0)
    b = [pp.create_bus(net, 0.4, name=f"B{i}") for i in range(8)]
    for i in (0, 1, 2, 4, 5, 6):
        pp.create_line_from_parameters(net, b[i], b[i + 1], 0.1, 0.2, 0.08, 0.0, 0.3)
    tie = pp.create_line_from_parameters(net, b[3], b[4], 0.05, 0.2, 0.08, 0.0, 0.3)
    pp.create_switch(net, b[3], tie, et="l", closed=False)
    for i, p in [(1, 0.03), (3, 0.05), (5, 0.02), (7, 0.06)]:
        pp.create_load(net, b[i], p_mw=p, q_mvar=p / 3)
    ppi.create_droop(net, b[0], mp_hz_per_mw=20.0, nq_pu_per_mvar=2.0, f_ref_hz=50.5)
    ppi.create_droop(net, b[2], mp_hz_per_mw=40.0, nq_pu_per_mvar=4.0, f_ref_hz=50.5)
    ppi.create_droop(net, b[6], mp_hz_per_mw=25.0, nq_pu_per_mvar=3.0, f_ref_hz=50.4)
    return net


def solve_each_algorithm(base, prepare, **kwargs) -> dict:
    """{algorithm: (net, prepare(net))} for a copy of ``base`` per algorithm, ``prepare``
    applied to each copy before ``runpp_droop(net, algorithm=..., **kwargs)``."""
    out = {}
    for algorithm in ("newton", "nested"):
        net = copy.deepcopy(base)
        extra = prepare(net)
        ppi.runpp_droop(net, algorithm=algorithm, **kwargs)
        out[algorithm] = (net, extra)
    return out


def input_tables_json(net) -> str:
    """The net without results and private keys, as JSON (for 'unchanged'): every table
    as pandapower's JSON writer encodes it (values to 15 digits, dtypes, index), the other
    entries (``std_types``, ``f_hz``, ...) by the standard encoder where it can."""
    parts = {}
    for key in sorted(net.keys()):
        # net.island: written by every converged solve (the rows pandapower's OutputWriter
        # logs res_island by), a result like res_island
        if (
            key.startswith("res_")
            or key.startswith("_")
            or key in ("converged", "OPF_converged", "island")
        ):
            continue
        value = net[key]
        if isinstance(value, pd.DataFrame):
            value = to_serializable(value)
        try:  # the C encoder: 50x faster than pandapower's on the std_types dicts
            parts[key] = json.dumps(value, sort_keys=True)
        except TypeError:
            parts[key] = json.dumps(value, sort_keys=True, cls=PPJSONEncoder)
    return json.dumps(parts, sort_keys=True)


@pytest.fixture(scope="session")
def _cigre_base():
    return ppi.networks.cigre_lv_residential_island()


@pytest.fixture
def cigre(_cigre_base):
    return copy.deepcopy(_cigre_base)


@pytest.fixture
def meshed():
    return meshed_mv_lv_net()


@pytest.fixture
def two_islands():
    return two_island_net()


@pytest.fixture(params=["newton", "nested"])
def algorithm(request) -> str:
    """The one algorithm fixture: every test taking it runs under both algorithms."""
    return request.param
