"""The droop element table ``net.droop`` and its ``create_*`` functions.

A droop unit is a grid-forming generator (inverter or machine) whose active and reactive
injections follow the droop laws

    f  = f_ref_hz  - mp_hz_per_mw   * (P - p_ref_mw)        [Hz]
    V  = vm_ref_pu - nq_pu_per_mvar * (Q - q_ref_mvar)      [pu of the bus' vn_kv]

with P [MW] and Q [MVAr] the unit's injections in generator sign (like an sgen) and V the
magnitude of its bus voltage. Every unit of an island sees the island's one frequency f.

Optional limits (NaN = no limit; see :meth:`pp_islanded.model.IslandModel.limit_droop`):
``p_min_mw <= P <= p_max_mw``, ``q_min_mvar <= Q <= q_max_mvar`` and the apparent power
``sqrt(P^2 + Q^2) <= sn_mva`` (P priority). Where the law asks for more, the unit holds the
limit.

Optional virtual impedance (``r_virtual_ohm``, ``x_virtual_ohm``, NaN/0 = none): the droop
laws then act on the unit's internal voltage E behind Z_v(f) = r_v + j x_v f/f_nom, and P, Q,
V above are the power leaving that internal source and |E| (see
:mod:`pp_islanded.virtual_impedance`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike
from pandapower.auxiliary import pandapowerNet

from pp_islanded.exceptions import input_error
from pp_islanded.results.output_writer import island_table_from_topology
from pp_islanded.schema import (  # noqa: F401 - the column names, importable from here too
    DROOP_COLUMNS,
    LIMIT_COLUMNS,
    LOAD_DEPENDENCY_COLUMNS,
    ORIGIN_COLUMNS,
    SECONDARY_COLUMNS,
    VIRTUAL_IMPEDANCE_COLUMNS,
    empty_droop_table,
    empty_load_dependency_table,
)
from pp_islanded.validate import validate_droop_rows, validate_load_dependency_table


def ensure_droop_table(net: pandapowerNet) -> pd.DataFrame:
    """Return ``net.droop``, creating the empty table first if the net has none."""
    if "droop" not in net or not isinstance(net["droop"], pd.DataFrame):
        net["droop"] = empty_droop_table()
    return net["droop"]


def create_droops(
    net: pandapowerNet,
    buses: Sequence[int],
    mp_hz_per_mw: float | Sequence[float],
    nq_pu_per_mvar: float | Sequence[float],
    p_ref_mw: float | Sequence[float] = 0.0,
    q_ref_mvar: float | Sequence[float] = 0.0,
    f_ref_hz: float | Sequence[float] | None = None,
    vm_ref_pu: float | Sequence[float] = 1.0,
    name: str | Sequence[str] | None = None,
    index: Sequence[int] | None = None,
    in_service: bool | Sequence[bool] = True,
    p_min_mw: float | Sequence[float] | None = None,
    p_max_mw: float | Sequence[float] | None = None,
    q_min_mvar: float | Sequence[float] | None = None,
    q_max_mvar: float | Sequence[float] | None = None,
    sn_mva: float | Sequence[float] | None = None,
    r_virtual_ohm: float | Sequence[float] | None = None,
    x_virtual_ohm: float | Sequence[float] | None = None,
    participation: float | Sequence[float] | None = None,
    **kwargs,
) -> np.ndarray:
    """Add several droop units to ``net.droop`` at once (vectorised :func:`create_droop`).

    Scalars are broadcast to all units; None (and NaN) limits mean no limit, None (and NaN
    or 0) virtual impedances mean none. ``participation`` (None/NaN: the default weight
    1/mp_hz_per_mw) is the units' weight in secondary frequency control
    (:func:`create_droop`). Extra keyword arguments become extra columns.

    Returns:
        The indices of the new rows (numpy int64 array).
    """
    buses = np.atleast_1d(np.asarray(buses))
    n = len(buses)
    table = net["droop"] if isinstance(net.get("droop"), pd.DataFrame) else empty_droop_table()
    if index is None:
        start = int(table.index.max()) + 1 if len(table) else 0
        index = np.arange(start, start + n, dtype=np.int64)
    else:
        index = np.atleast_1d(np.asarray(index, dtype=np.int64))
        if len(index) != n:
            raise ValueError(f"{len(index)} indices given for {n} droop units")
        clash = np.isin(index, table.index.values) | pd.Index(index).duplicated()
        if clash.any():
            raise input_error(
                "droop", index[clash].tolist(), None, "a droop unit with this index already exists"
            )
    if f_ref_hz is None:
        f_ref_hz = float(net.f_hz)

    def column(value):
        arr = np.asarray(value)
        return np.broadcast_to(arr, (n,)).copy() if arr.ndim == 0 else arr

    entries = {
        "name": column(np.asarray(name, dtype=object)) if name is not None else [None] * n,
        "bus": buses,
        "mp_hz_per_mw": column(mp_hz_per_mw),
        "nq_pu_per_mvar": column(nq_pu_per_mvar),
        "p_ref_mw": column(p_ref_mw),
        "q_ref_mvar": column(q_ref_mvar),
        "f_ref_hz": column(f_ref_hz),
        "vm_ref_pu": column(vm_ref_pu),
        "in_service": column(in_service),
    }
    for key, value in (
        ("p_min_mw", p_min_mw),
        ("p_max_mw", p_max_mw),
        ("q_min_mvar", q_min_mvar),
        ("q_max_mvar", q_max_mvar),
        ("sn_mva", sn_mva),
        ("r_virtual_ohm", r_virtual_ohm),
        ("x_virtual_ohm", x_virtual_ohm),
        ("participation", participation),
    ):
        entries[key] = column(np.nan if value is None else value)
    entries.update({k: column(v) for k, v in kwargs.items()})
    for key, values in entries.items():
        if len(values) != n:
            raise ValueError(f"'{key}' has {len(values)} values for {n} droop units")
    new = pd.DataFrame(entries, index=pd.Index(index))
    validate_droop_rows(net, new)  # the solve's rules, before anything is written
    dtypes = {c: d for c, d in DROOP_COLUMNS.items() if c in new.columns}
    new = new.astype(dtypes)
    combined = new if len(table) == 0 else pd.concat([table, new], sort=False)
    extra = [c for c in combined.columns if c not in DROOP_COLUMNS]
    combined = combined.reindex(columns=list(DROOP_COLUMNS) + extra)
    net["droop"] = combined.astype({c: d for c, d in DROOP_COLUMNS.items()})
    net["island"] = island_table_from_topology(net)  # OutputWriter's index before a solve
    return index


def create_droop(
    net: pandapowerNet,
    bus: int,
    mp_hz_per_mw: float,
    nq_pu_per_mvar: float,
    p_ref_mw: float = 0.0,
    q_ref_mvar: float = 0.0,
    f_ref_hz: float | None = None,
    vm_ref_pu: float = 1.0,
    name: str | None = None,
    index: int | None = None,
    in_service: bool = True,
    p_min_mw: float | None = None,
    p_max_mw: float | None = None,
    q_min_mvar: float | None = None,
    q_max_mvar: float | None = None,
    sn_mva: float | None = None,
    r_virtual_ohm: float | None = None,
    x_virtual_ohm: float | None = None,
    participation: float | None = None,
    **kwargs,
) -> int:
    """Add one droop-controlled grid-forming unit to ``net.droop``.

    Droop laws (P, Q injections in generator sign, V the bus voltage magnitude):

        f = f_ref_hz  - mp_hz_per_mw   * (P - p_ref_mw)
        V = vm_ref_pu - nq_pu_per_mvar * (Q - q_ref_mvar)

    Args:
        net: the pandapower net.
        bus: index of the bus (``net.bus``) the unit is connected to.
        mp_hz_per_mw: P-f droop gain [Hz/MW], >= 0 (0: isochronous, the unit holds its
            island's f at f_ref_hz; at most one per island).
        nq_pu_per_mvar: Q-V droop gain [pu/MVAr], >= 0 (0: the unit holds its bus voltage
            at vm_ref_pu; at most one per bus).
        p_ref_mw: active power set-point [MW] at which the unit runs at ``f_ref_hz``.
        q_ref_mvar: reactive power set-point [MVAr] at which its voltage is ``vm_ref_pu``.
        f_ref_hz: frequency [Hz] at ``P = p_ref_mw``; None means ``net.f_hz``.
        vm_ref_pu: voltage magnitude [pu] at ``Q = q_ref_mvar``.
        name: optional name.
        index: index of the new row; None takes the next free one.
        in_service: whether the unit is in service.
        p_min_mw, p_max_mw: active power limits [MW] (None: no limit). A unit whose law
            asks for more holds the limit and no longer sets the frequency.
        q_min_mvar, q_max_mvar: reactive power limits [MVAr] (None: no limit). A unit whose
            law asks for more holds the limit and no longer sets its bus voltage.
        sn_mva: apparent power rating [MVA] (None: no limit), sqrt(P^2 + Q^2) <= sn_mva
            with P priority: |Q| <= sqrt(sn_mva^2 - P^2).
        r_virtual_ohm, x_virtual_ohm: virtual impedance [ohm, at the bus's vn_kv; the
            reactance at net.f_hz, scaled with f/f_nom] between the unit's internal voltage
            E and its bus (None, NaN or both 0: none). The droop laws then act on the power
            leaving E and on |E|; the limits apply there too (the droop controller's power
            references); ``res_droop.p_mw``/``q_mvar`` are at the bus.
        participation: weight (>= 0) of the unit in its island's secondary frequency
            control (``runpp_droop(secondary="frequency")``): the island's shift s [MW] is
            shared as alpha_d * s with alpha_d = participation_d / sum over the island.
            None (NaN): the default weight 1/mp_hz_per_mw [MW/Hz] (shares like the primary
            droop); 0: the unit does not take part.
        **kwargs: stored as extra columns.

    Returns:
        The index of the new droop unit.
    """
    idx = create_droops(
        net,
        [bus],
        mp_hz_per_mw,
        nq_pu_per_mvar,
        p_ref_mw=p_ref_mw,
        q_ref_mvar=q_ref_mvar,
        f_ref_hz=f_ref_hz,
        vm_ref_pu=vm_ref_pu,
        name=None if name is None else [name],
        index=None if index is None else [index],
        in_service=in_service,
        p_min_mw=p_min_mw,
        p_max_mw=p_max_mw,
        q_min_mvar=q_min_mvar,
        q_max_mvar=q_max_mvar,
        sn_mva=sn_mva,
        r_virtual_ohm=r_virtual_ohm,
        x_virtual_ohm=x_virtual_ohm,
        participation=participation,
        **kwargs,
    )
    return int(idx[0])


def droop_gains_from_limits(
    p_max_mw: ArrayLike,
    q_max_mvar: ArrayLike,
    f_max_hz: ArrayLike,
    f_min_hz: ArrayLike,
    vm_max_pu: ArrayLike,
    vm_min_pu: ArrayLike,
) -> tuple[np.ndarray, np.ndarray]:
    """Droop gains from unit limits as defined in the study (reference page, section 1).

    mp = (f_max - f_min) / P_max      [Hz/MW]
    nq = (V_max - V_min) / Q_max      [pu/MVAr]
    """
    p_max_mw = np.asarray(p_max_mw, dtype=float)
    q_max_mvar = np.asarray(q_max_mvar, dtype=float)
    if np.any(p_max_mw <= 0) or np.any(q_max_mvar <= 0):
        raise ValueError("p_max_mw and q_max_mvar must be > 0")
    if np.any(np.asarray(f_max_hz) <= np.asarray(f_min_hz)):
        raise ValueError("f_max_hz must be greater than f_min_hz")
    if np.any(np.asarray(vm_max_pu) <= np.asarray(vm_min_pu)):
        raise ValueError("vm_max_pu must be greater than vm_min_pu")
    mp = (np.asarray(f_max_hz) - np.asarray(f_min_hz)) / p_max_mw
    nq = (np.asarray(vm_max_pu) - np.asarray(vm_min_pu)) / q_max_mvar
    return mp, nq


def create_droop_from_limits(
    net: pandapowerNet,
    bus: int,
    p_max_mw: float,
    q_max_mvar: float,
    f_max_hz: float,
    f_min_hz: float,
    vm_max_pu: float,
    vm_min_pu: float,
    f_ref_hz: float | None = None,
    vm_ref_pu: float = 1.0,
    p_ref_mw: float = 0.0,
    q_ref_mvar: float = 0.0,
    name: str | None = None,
    index: int | None = None,
    in_service: bool = True,
    enforce_limits: bool = True,
    **kwargs,
) -> int:
    """Add a droop unit whose gains follow from its ratings, as in the study.

    ``mp_hz_per_mw = (f_max_hz - f_min_hz) / p_max_mw`` and
    ``nq_pu_per_mvar = (vm_max_pu - vm_min_pu) / q_max_mvar``.

    The study runs each unit at ``f_max`` when it delivers no active power, so ``f_ref_hz``
    defaults to ``f_max_hz`` (at ``p_ref_mw = 0``): the unit reaches ``f_min_hz`` at
    ``p_max_mw``. ``vm_ref_pu`` (at ``q_ref_mvar``) defaults to 1.0 pu as in the study's
    18-bus case.

    The ratings define the gains and, with ``enforce_limits=True`` (default), are also
    stored as the unit's limits: ``p_max_mw`` and ``q_max_mvar`` in the columns of the same
    name (nothing else is assumed; give ``p_min_mw``, ``q_min_mvar`` or ``sn_mva`` as
    keyword arguments to limit more). ``enforce_limits=False`` sets the gains only (the
    behaviour before limits existed).

    Returns:
        The index of the new droop unit.
    """
    mp, nq = droop_gains_from_limits(p_max_mw, q_max_mvar, f_max_hz, f_min_hz, vm_max_pu, vm_min_pu)
    if enforce_limits:
        kwargs.update(p_max_mw=float(p_max_mw), q_max_mvar=float(q_max_mvar))
    return create_droop(
        net,
        bus,
        float(mp),
        float(nq),
        p_ref_mw=p_ref_mw,
        q_ref_mvar=q_ref_mvar,
        f_ref_hz=f_max_hz if f_ref_hz is None else f_ref_hz,
        vm_ref_pu=vm_ref_pu,
        name=name,
        index=index,
        in_service=in_service,
        **kwargs,
    )


# ---------------------------------------------------------------------- load dependencies


def create_load_dependencies(
    net: pandapowerNet,
    loads: Sequence[int],
    vm_exponent_p: float | Sequence[float] = 0.0,
    vm_exponent_q: float | Sequence[float] = 0.0,
    kpf: float | Sequence[float] = 0.0,
    kqf: float | Sequence[float] = 0.0,
    index: Sequence[int] | None = None,
    in_service: bool | Sequence[bool] = True,
) -> np.ndarray:
    """Make pandapower loads voltage- and frequency-dependent (rows of
    ``net.load_dependency``, at most one per load). Such a load draws

        P = p_mw * scaling * vm^vm_exponent_p * (1 + kpf * (f - f_nom) / f_nom)   [MW]
        Q = q_mvar * scaling * vm^vm_exponent_q * (1 + kqf * (f - f_nom) / f_nom)  [MVAr]

    with vm [pu] the voltage of its bus and f [Hz] its island's frequency; this replaces the
    load's ZIP fractions (``const_i_*_percent``, ``const_z_*_percent``). Exponent 0, 1, 2:
    constant power, current, impedance; kpf, kqf [pu/pu] are the relative frequency
    sensitivities.

    Returns:
        The indices of the new rows.
    """
    loads = np.atleast_1d(np.asarray(loads))
    n = len(loads)
    table = net.get("load_dependency")
    if not isinstance(table, pd.DataFrame):
        table = empty_load_dependency_table()
    if index is None:
        start = int(table.index.max()) + 1 if len(table) else 0
        index = np.arange(start, start + n, dtype=np.int64)
    index = np.atleast_1d(np.asarray(index, dtype=np.int64))
    entries = {
        "load": loads,
        "vm_exponent_p": np.broadcast_to(np.asarray(vm_exponent_p), n),
        "vm_exponent_q": np.broadcast_to(np.asarray(vm_exponent_q), n),
        "kpf": np.broadcast_to(np.asarray(kpf), n),
        "kqf": np.broadcast_to(np.asarray(kqf), n),
        "in_service": np.broadcast_to(np.asarray(in_service, dtype=bool), n),
    }
    new = pd.DataFrame(entries, index=pd.Index(index))
    out = pd.concat([table, new]) if len(table) else new
    validate_load_dependency_table(out, net.load.index)  # the solve's rules, before writing
    net["load_dependency"] = out.astype(LOAD_DEPENDENCY_COLUMNS)
    return index


def create_load_dependency(
    net: pandapowerNet,
    load: int,
    vm_exponent_p: float = 0.0,
    vm_exponent_q: float = 0.0,
    kpf: float = 0.0,
    kqf: float = 0.0,
    index: int | None = None,
    in_service: bool = True,
) -> int:
    """One row of ``net.load_dependency``; see :func:`create_load_dependencies`."""
    idx = create_load_dependencies(
        net,
        [load],
        vm_exponent_p,
        vm_exponent_q,
        kpf,
        kqf,
        index=None if index is None else [index],
        in_service=in_service,
    )
    return int(idx[0])
