"""The engine's cache: the last model of a net, what it was built from, and its reuse.

An :class:`Entry` keeps the model with the net's tables as they were built from
(:class:`~pp_islanded.engine.fingerprint.Snapshot`) and the options. :func:`reuse` gives
the model of the net's current tables where only injections and set-points changed (load,
sgen and storage p, q and scaling, the droop ``p_ref_mw``, ``q_ref_mvar``, ``f_ref_hz``,
``vm_ref_pu``; :meth:`~pp_islanded.model.IslandModel.with_injections`: topology and
network shared), validating the changed columns alone (same messages as the build); any
other change (topology, parameters, in_service, switches, gains, f_hz, gen/ext_grid
set-points, new rows or dtypes, options) asks for a rebuild. :func:`step_model` is the
batch's update (profiles checked up front). The :class:`~pp_islanded.engine.Engine` owns
the entry; nothing else writes it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from pandapower.auxiliary import pandapowerNet

from pp_islanded.engine.fingerprint import _SKIP_COLUMNS, Fingerprint, Snapshot
from pp_islanded.exceptions import input_error
from pp_islanded.validate.droop import (
    F_REF_BAND,
    VM_REF_BAND,
    check_set_point_bands,
    numeric_droop_columns,
)

#: A warm-started solve iterates to ``tolerance_mva`` times this, or to the floor its cold
#: solve left where that is larger (see :func:`warm_tolerance`).
WARM_TOLERANCE_FACTOR = 1e-3


def warm_tolerance(tol: float, floor: float) -> float:
    """The tolerance [MVA] of a warm-started solve: a warm start converges in fewer
    iterations, so its last iterate would sit near the edge of ``tol``; it iterates on to
    ``tol`` x :data:`WARM_TOLERANCE_FACTOR`, or to ``floor`` (10x the mismatch the cold
    solve reached: the accuracy of a cold solve) where that is larger, never above ``tol``.
    """
    return min(tol, max(tol * WARM_TOLERANCE_FACTOR, floor))


#: The private key of the cache on the net.
KEY = "_ppi_recycle"
#: Injection tables the fast path updates (their p, q, scaling) and the droop set-points.
PQ_TABLES = ("load", "sgen", "storage")
SET_POINTS = {
    "p_ref": "p_ref_mw",
    "q_ref": "q_ref_mvar",
    "f_ref": "f_ref_hz",
    "vm_ref": "vm_ref_pu",
}
#: The set-points given in MW / MVAr (per unit in the model).
PU_SET_POINTS = ("p_ref", "q_ref")
#: Injection columns the fast path does not update: a change rebuilds.
_FIXED = {"gen": ("p_mw", "vm_pu", "scaling"), "ext_grid": ("vm_pu", "va_degree")}
#: Private keys a build leaves on the net (restored on the fast path).
_PRIVATE = ("_options", "_is_elements", "_pd2ppc_lookups", "_ppc", "_isolated_buses")


@dataclass
class Entry:
    """One cached model and what it was built from."""

    key: tuple
    fp: Fingerprint
    model: object
    z_model: str
    fixed: dict
    pq: dict
    private: dict
    start: dict | None = None
    floor: float = 0.0  # the mismatch [MVA] the cold solve reached, x10
    writer: object = (
        None  # results.writer.FastWriter of this topology (None: not tried, False: none)
    )
    snapshot: Snapshot | None = None  # the net's tables the model was last updated from


def option_key(options: dict, kwargs: dict) -> tuple:
    """A hashable summary of every option that enters the model build."""
    items = {**kwargs, **options}
    for solve_only in ("init", "recycle", "tolerance_mva", "max_iteration"):
        items.pop(solve_only, None)
    return tuple(sorted((k, repr(v)) for k, v in items.items()))


def wants_rebuild(recycle) -> bool:
    """True where an explicit ``recycle`` argument asks for a cold build."""
    if recycle is False:
        return True
    if isinstance(recycle, dict):
        return bool(recycle.get("trafo", False)) or bool(recycle.get("gen", False))
    return False


def _fixed_columns(net) -> dict:
    out = {}
    for table, columns in _FIXED.items():
        df = net.get(table)
        if isinstance(df, pd.DataFrame) and len(df):
            for c in columns:
                if c in df:
                    out[table, c] = df[c].to_numpy().copy()
    return out


def injections_mw(net, is_elements: dict, lookup: np.ndarray, n: int) -> np.ndarray:
    """Consumption [MW + j Mvar] of the in-service loads, sgens and storages per ppc bus,
    as pandapower puts it on PD/QD."""
    s = np.zeros(n, dtype=complex)
    for table in PQ_TABLES:
        df = net.get(table)
        if not isinstance(df, pd.DataFrame) or not len(df):
            continue
        active = np.asarray(is_elements[table], dtype=float)
        scale = df["scaling"].to_numpy(np.float64) * active
        sign = -1.0 if table == "sgen" else 1.0
        p, q = df["p_mw"].to_numpy(np.float64), df["q_mvar"].to_numpy(np.float64)
        val = sign * scale * (p + 1j * q)
        bus = lookup[df["bus"].to_numpy(np.int64)]
        ok = active > 0
        s += np.bincount(bus[ok], weights=val.real[ok], minlength=n)[:n]
        s += 1j * np.bincount(bus[ok], weights=val.imag[ok], minlength=n)[:n]
    return s


def check_injections(net: pandapowerNet) -> None:
    """Refuse non-finite p, q or scaling of in-service loads, sgens and storages.

    Raises:
        DroopInputError: naming the table, row and column.
    """
    for table in PQ_TABLES:
        df = net.get(table)
        if not isinstance(df, pd.DataFrame) or not len(df):
            continue
        on = df.in_service.to_numpy().astype(bool)
        for column in ("p_mw", "q_mvar", "scaling"):
            values = pd.to_numeric(df[column], errors="coerce").to_numpy(np.float64)
            bad = on & ~np.isfinite(values)
            if bad.any():
                row = df.index[bad][0]
                raise input_error(
                    table, row, column, f"must be a finite number, got {df[column].at[row]!r}"
                )


def store(
    key: tuple,
    fp: Fingerprint,
    net,
    model,
    z_model: str,
    snapshot: Snapshot | None = None,
) -> Entry:
    """The entry of a cold-built ``model`` of ``net`` (fingerprint ``fp``, options ``key``;
    ``snapshot``: the net's tables as they were built from, for :func:`reuse`)."""
    lookup = np.asarray(net["_pd2ppc_lookups"]["bus"])
    return Entry(
        key=key,
        fp=fp,
        model=model,
        z_model=z_model,
        fixed=_fixed_columns(net),
        pq={"s": injections_mw(net, net["_is_elements"], lookup, model.ppc["bus"].shape[0])},
        private={k: net[k] for k in _PRIVATE if k in net},
        snapshot=snapshot,
    )


#: Columns :func:`reuse` updates on the cached model: {table: columns}.
UPDATABLE = {
    **{t: ("p_mw", "q_mvar", "scaling") for t in PQ_TABLES},
    "droop": tuple(SET_POINTS.values()),
}


def _changes(entry: Entry, net) -> set | None:
    """The (table, column) pairs :func:`reuse` must update, or None: rebuild."""
    if entry.snapshot is None:
        return None
    changed = entry.snapshot.changed(net)
    if changed is None:
        return None
    changed = {(t, c) for t, c in changed if c not in _SKIP_COLUMNS}
    if any(c not in UPDATABLE.get(t, ()) for t, c in changed):
        return None  # topology, parameters, gen / ext_grid set-points: rebuild
    return changed


def _check_pq(net, changed: set) -> None:
    """:func:`check_injections` of the changed columns (the full check, with its message,
    where one is not a finite float64 column)."""
    for table, column in changed:
        if table not in PQ_TABLES:
            continue
        df = net[table]
        values = df[column].to_numpy()
        if (
            values.dtype != np.float64
            or not np.isfinite(values[df.in_service.to_numpy().astype(bool)]).all()
        ):
            check_injections(net)
            return


def _set_points(net, model, entry: Entry) -> dict:
    """The units' set-points [pu, Hz] from ``net.droop``, checked as the build checks them
    (finite numbers, plausible f_ref_hz / vm_ref_pu bands; same messages)."""
    if not len(model.units.index):
        return {}
    droop = net.droop
    pos = droop.index.get_indexer(model.units.index)
    values = {c: droop[c].to_numpy() for c in SET_POINTS.values()}
    ok = all(v.dtype == np.float64 for v in values.values())
    if ok:
        values = {c: v[pos] for c, v in values.items()}
        f, vm, f_nom = values["f_ref_hz"], values["vm_ref_pu"], float(net.f_hz)
        ok = (
            all(np.isfinite(v).all() for v in values.values())
            and ((f >= F_REF_BAND[0] * f_nom) & (f <= F_REF_BAND[1] * f_nom)).all()
            and ((vm >= VM_REF_BAND[0]) & (vm <= VM_REF_BAND[1])).all()
        )
    if not ok:  # the build's checks: they raise with the table, row and column
        rows = droop.loc[model.units.index]
        numeric = numeric_droop_columns(rows)
        check_set_point_bands(rows, numeric, net.f_hz)
        values = {c: numeric[c] for c in SET_POINTS.values()}
    base = model.base_mva
    return {
        "p_ref": values["p_ref_mw"] / base,
        "q_ref": values["q_ref_mvar"] / base,
        "f_ref": values["f_ref_hz"],
        "vm_ref": values["vm_ref_pu"],
    }


def step_model(entry: Entry, net) -> tuple[object, np.ndarray]:
    """The cached model with the injections and set-points a batch step wrote into ``net``
    (checked up front as profiles: no check and no comparison here) and the step's
    consumption per ppc bus [MW + j Mvar] (:func:`injections_mw`)."""
    model = entry.model
    droop = net.get("droop")
    set_points = {}
    if droop is not None and len(model.units.index):
        pos = droop.index.get_indexer(model.units.index)
        base = model.base_mva
        set_points = {
            key: droop[column].to_numpy(np.float64)[pos] / (base if key in PU_SET_POINTS else 1.0)
            for key, column in SET_POINTS.items()
        }
    lookup = np.asarray(entry.private["_pd2ppc_lookups"]["bus"])
    s_new = injections_mw(net, entry.private["_is_elements"], lookup, model.ppc["bus"].shape[0])
    new = model.with_injections(
        s_new - entry.pq["s"], net=net, load_z_model=entry.z_model, **set_points
    )
    return new, s_new


def changed_since(entry: Entry | None, net) -> bool:
    """Whether the net's tables no longer hold what ``entry``'s model was built or last
    updated from (another thread wrote into the net during the solve: a net belongs to one
    thread at a time), so the next call must not reuse it."""
    return entry is not None and entry.snapshot is not None and entry.snapshot.changed(net) != set()


def reuse(entry: Entry | None, key: tuple, net) -> tuple[object | None, bool]:
    """The model of ``net`` from ``entry`` where only injections changed, else None; and
    whether nothing changed at all since the cached model's solve (``entry`` then holds
    the new model).

    Raises:
        DroopInputError: a changed injection or set-point is invalid.
    """
    if entry is None or entry.key != key:
        return None, False
    changed = _changes(entry, net)
    if changed is None:
        return None, False
    for k, v in entry.private.items():
        net[k] = v
    stale = entry.fp.injections == ""  # the batch fast path moved the model on
    if not changed and not stale:
        return entry.model, True
    if stale:
        changed = {(t, c) for t, cols in UPDATABLE.items() if t in net for c in cols}
    _check_pq(net, changed)
    model = entry.model
    tables = {t for t, _ in changed}
    set_points = _set_points(net, model, entry) if "droop" in tables else {}
    delta = None
    if tables & set(PQ_TABLES):
        lookup = np.asarray(net["_pd2ppc_lookups"]["bus"])
        s_new = injections_mw(net, net["_is_elements"], lookup, model.ppc["bus"].shape[0])
        delta = s_new - entry.pq["s"]
        entry.pq = {"s": s_new}
    new = model.with_injections(
        delta, net=net if delta is not None else None, load_z_model=entry.z_model, **set_points
    )
    entry.model = new
    entry.fp = Fingerprint(entry.fp.topology, "updated")
    entry.snapshot.update(net, tables & set(net.keys()))
    return new, False
