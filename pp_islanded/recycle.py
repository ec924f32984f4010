"""Reuse of the island model between :func:`~pp_islanded.runpp_droop` calls on one net.

``runpp_droop`` keeps its last model of a net under the private key ``net["_ppi_recycle"]``
(a :class:`RecycleCache`; pandapower's JSON skips ``_`` keys, a deepcopy or pickle of the
net carries an empty cache). On the next call it compares the net's
:func:`~pp_islanded.batch.fingerprint.fingerprint` and options with the cached ones: where
only injections and set-points changed (load, sgen and storage p, q and scaling, the droop
``p_ref_mw``, ``q_ref_mvar``, ``f_ref_hz``, ``vm_ref_pu``) it builds the new model from the
cached one (:meth:`~pp_islanded.model.IslandModel.with_injections`: topology and network
shared) and warm-starts Newton from the previous solution; any other change (topology,
parameters, in_service, switches, gains, f_hz, gen/ext_grid set-points, options) rebuilds.
The changed injections are validated (:func:`check_injections`) on every call. A failed
solve drops the cache. ``recycle=False`` turns the reuse off; a pandapower-style dict is
honoured: ``trafo`` or ``gen`` True (they changed) rebuilds, otherwise the fingerprint
decides (it is never skipped: a stale model is never used).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from pandapower.auxiliary import pandapowerNet

from pp_islanded.batch.fingerprint import Fingerprint
from pp_islanded.exceptions import input_error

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
    writer: object = None  # the result_writer.FastWriter of this topology (None: cold one)


@dataclass
class RecycleCache:
    """The cached :class:`Entry` of a net and counters (``builds``: cold model builds,
    ``hits``: calls that reused the model; ``last_hit``: the last call reused it,
    ``last_fast_write``: ... and wrote its results with the recycle path's writer,
    :mod:`pp_islanded.result_writer`). Copies and pickles of it are empty."""

    entry: Entry | None = None
    builds: int = 0
    hits: int = 0
    last_hit: bool = False
    last_fast_write: bool = False
    extra: dict = field(default_factory=dict)

    def __deepcopy__(self, memo) -> RecycleCache:
        return RecycleCache()

    def __copy__(self) -> RecycleCache:
        return RecycleCache()

    def __reduce__(self):
        return (RecycleCache, ())


def cache_of(net: pandapowerNet) -> RecycleCache:
    """The net's :class:`RecycleCache` (created empty where missing)."""
    cache = net.get(KEY)
    if not isinstance(cache, RecycleCache):
        cache = RecycleCache()
        net[KEY] = cache
    return cache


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


def _pq_mw(net, is_elements: dict, lookup: np.ndarray, n: int) -> np.ndarray:
    """Consumption [MW + j Mvar] of the in-service loads, sgens and storages per ppc bus,
    as pandapower puts it on PD/QD."""
    s = np.zeros(n, dtype=complex)
    for table in PQ_TABLES:
        df = net.get(table)
        if not isinstance(df, pd.DataFrame) or not len(df):
            continue
        active = np.asarray(is_elements[table], dtype=float)
        scale = df.scaling.to_numpy(np.float64) * active
        sign = -1.0 if table == "sgen" else 1.0
        val = sign * scale * (df.p_mw.to_numpy(np.float64) + 1j * df.q_mvar.to_numpy(np.float64))
        bus = lookup[df.bus.to_numpy(np.int64)]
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


def store(cache: RecycleCache, key: tuple, fp: Fingerprint, net, model, z_model: str) -> None:
    """Keep a cold-built ``model`` of ``net`` (fingerprint ``fp``, options ``key``)."""
    lookup = np.asarray(net["_pd2ppc_lookups"]["bus"])
    cache.entry = Entry(
        key=key,
        fp=fp,
        model=model,
        z_model=z_model,
        fixed=_fixed_columns(net),
        pq={"s": _pq_mw(net, net["_is_elements"], lookup, model.ppc["bus"].shape[0])},
        private={k: net[k] for k in _PRIVATE if k in net},
    )
    cache.builds += 1


def reuse(cache: RecycleCache, key: tuple, fp: Fingerprint, net):
    """The model of ``net`` from the cache where only injections changed, else None.

    Raises:
        DroopInputError: a changed injection or set-point is invalid.
    """
    entry = cache.entry
    if entry is None or entry.key != key or entry.fp.topology != fp.topology:
        return None
    fixed = _fixed_columns(net)
    if fixed.keys() != entry.fixed.keys() or not all(
        np.array_equal(fixed[k], entry.fixed[k]) for k in fixed
    ):
        return None
    for k, v in entry.private.items():
        net[k] = v
    if fp.injections == entry.fp.injections:
        return entry.model
    from pp_islanded.validate.droop import check_set_point_bands, numeric_droop_columns

    check_injections(net)
    model = entry.model
    base = model.base_mva
    set_points = {}
    if len(model.units.index):
        rows = net.droop.loc[model.units.index]
        numeric = numeric_droop_columns(rows)
        check_set_point_bands(rows, numeric, net.f_hz)
        set_points = {
            "p_ref": numeric["p_ref_mw"] / base,
            "q_ref": numeric["q_ref_mvar"] / base,
            "f_ref": numeric["f_ref_hz"],
            "vm_ref": numeric["vm_ref_pu"],
        }
    lookup = np.asarray(net["_pd2ppc_lookups"]["bus"])
    s_new = _pq_mw(net, net["_is_elements"], lookup, model.ppc["bus"].shape[0])
    new = model.with_injections(
        s_new - entry.pq["s"], net=net, load_z_model=entry.z_model, **set_points
    )
    entry.model, entry.fp, entry.pq = new, fp, {"s": s_new}
    return new
