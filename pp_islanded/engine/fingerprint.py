"""Cheap fingerprints of a net: its topology and parameters vs its injections and set-points.

:func:`fingerprint` hashes every input table of a net (``bus``, ``line``, ``trafo``,
``switch``, ``impedance``, ``shunt``, ``droop``, ``load_dependency``, ... and the scalars
``f_hz`` and ``sn_mva``) in two parts:

* ``topology``: every column except those of :data:`INJECTION_COLUMNS` (buses, branch
  parameters, switch states, droop gains, limits and virtual impedances, load ZIP
  fractions, ``in_service`` flags, ...);
* ``injections``: the columns of :data:`INJECTION_COLUMNS` (load/sgen/storage p, q and
  scaling, the droop set-points ``p_ref_mw``, ``q_ref_mvar``, ``f_ref_hz``, ``vm_ref_pu``,
  gen and ext_grid set-points).

A solver that kept a model built for an equal ``topology`` fingerprint may reuse it and only
update the injections; any other change asks for a rebuild. Result tables (``res_*``),
private keys (``_*``), controllers and the descriptive ``name``/``geo`` columns are not
hashed. Cost (raw column bytes from pandas' blocks, blake2b): about 1 ms for the CIGRE
feeder, 3 ms for a 1,001-bus feeder; independent of how pandas laid out the columns.
"""

from __future__ import annotations

import hashlib
from typing import NamedTuple

import numpy as np
import pandas as pd
from pandapower.auxiliary import pandapowerNet

#: Columns that only change injections or set-points: {table: columns}. The batch API's
#: profile keys ("table.column") are exactly these.
INJECTION_COLUMNS: dict[str, tuple[str, ...]] = {
    "load": ("p_mw", "q_mvar", "scaling"),
    "sgen": ("p_mw", "q_mvar", "scaling"),
    "storage": ("p_mw", "q_mvar", "scaling"),
    "gen": ("p_mw", "vm_pu", "scaling"),
    "ext_grid": ("vm_pu", "va_degree"),
    "droop": ("p_ref_mw", "q_ref_mvar", "f_ref_hz", "vm_ref_pu"),
}

#: Scalar attributes of the net that enter the solve.
SCALARS = ("f_hz", "sn_mva")

#: Tables and columns that never enter a power flow.
_SKIP_TABLES = {"controller", "bus_geodata", "line_geodata", "std_types", "island"}
_SKIP_COLUMNS = {"name", "geo"}


class Fingerprint(NamedTuple):
    """Hex digests of a net's ``topology`` (and parameters) and of its ``injections``."""

    topology: str
    injections: str


def _update_column(h, name: str, values) -> None:
    h.update(name.encode())
    arr = np.asarray(values)
    if arr.dtype.kind in "biuf":
        h.update(arr.dtype.str.encode())
        h.update(np.ascontiguousarray(arr).tobytes())
    else:  # object / string columns (e.g. line type, tap side)
        h.update("\x1f".join(map(repr, arr.tolist())).encode())


def _tables(net):
    for key in sorted(net.keys()):
        if key.startswith(("res_", "_")) or key in _SKIP_TABLES:
            continue
        value = net[key]
        if isinstance(value, pd.DataFrame):
            yield key, value


def _columns(df: pd.DataFrame) -> list:
    """The columns of ``df`` as (name, values) in column order, read from pandas' blocks
    where it can (a Series per column costs ~10 us), one column at a time otherwise."""
    try:
        blocks = df._mgr.blocks
        found: dict[int, object] = {}
        for blk in blocks:
            values = blk.values
            locs = blk.mgr_locs.indexer
            if isinstance(values, np.ndarray) and values.ndim == 2:
                for row, loc in enumerate(np.arange(len(df.columns))[locs]):
                    found[int(loc)] = values[row]
        if len(found) != len(df.columns):
            raise AttributeError  # extension arrays: the general path
        return [(df.columns[i], found[i]) for i in range(len(df.columns))]
    except (AttributeError, TypeError, IndexError):
        return [(c, df[c].values) for c in df.columns]


def fingerprint(net: pandapowerNet) -> Fingerprint:
    """The :class:`Fingerprint` of ``net``'s input tables.

    Args:
        net: a pandapower net (with or without a ``droop`` table).

    Returns:
        ``Fingerprint(topology, injections)``: equal topology digests mean that only
        columns of :data:`INJECTION_COLUMNS` may differ between two nets.
    """
    topo = hashlib.blake2b(digest_size=16)
    inj = hashlib.blake2b(digest_size=16)
    for attr in SCALARS:
        topo.update(f"{attr}={net.get(attr)!r}".encode())
    for key, df in _tables(net):
        injection = INJECTION_COLUMNS.get(key, ())
        topo.update(f"[{key}]".encode())
        _update_column(topo, "index", df.index.values)
        inj.update(f"[{key}]".encode())
        _update_column(inj, "index", df.index.values)
        if len(df) == 0:  # an empty table: its columns only
            topo.update("\x1f".join(map(str, df.columns)).encode())
            continue
        for col, values in _columns(df):
            if col in _SKIP_COLUMNS:
                continue
            _update_column(inj if col in injection else topo, str(col), values)
    return Fingerprint(topo.hexdigest(), inj.hexdigest())


def only_injections_changed(old: Fingerprint, new: Fingerprint) -> bool:
    """True when two fingerprints share the topology (injections may or may not differ)."""
    return old.topology == new.topology


class _TableSnap(NamedTuple):
    df: pd.DataFrame
    columns: pd.Index
    index: pd.Index
    block_tuple: tuple | None  # pandas' tuple of blocks at the snapshot (identity check)
    blocks: tuple  # (column positions, copy of the 2-D values, their content) per block


def _blocks(df: pd.DataFrame) -> tuple | None:
    """(positions, 2-D values) of the DataFrame's pandas blocks (an extension array as one
    object row; None: pandas' internals not as expected)."""
    try:
        out = []
        n = len(df.columns)
        for blk in df._mgr.blocks:
            values = blk.values
            if not isinstance(values, np.ndarray):
                values = np.asarray(values, dtype=object).reshape(1, -1)
            if values.ndim != 2:
                return None
            out.append((np.arange(n)[blk.mgr_locs.indexer], values))
        return tuple(out)
    except (AttributeError, TypeError, IndexError, ValueError):
        return None


def _block_tuple(df: pd.DataFrame) -> tuple | None:
    try:
        return df._mgr.blocks
    except AttributeError:
        return None


def _content(values: np.ndarray):
    """What two equal blocks share: their bytes (numbers; NaNs with the same bits, so a
    difference is never missed) or the list of their objects."""
    return values.tobytes() if values.dtype.kind in "biufcmM" else values.tolist()


def _equal(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per row of two equal-shape 2-D blocks: all values equal (NaN equals NaN; object
    values by identity or ==)."""
    if a.dtype.kind == "f":
        return ((a == b) | (np.isnan(a) & np.isnan(b))).all(axis=1)
    if a.dtype.kind == "O":
        return np.array([_same_list(x.tolist(), y.tolist()) for x, y in zip(a, b, strict=True)])
    return (a == b).all(axis=1)


def _same_list(x, y) -> bool:
    """``x == y`` of two lists (False where an element cannot say, e.g. an array)."""
    try:
        return bool(x == y)
    except (ValueError, TypeError):
        return False


class Snapshot:
    """Copies of a net's input tables, to find which columns changed since (the recycle
    path's change detection: the same split as :func:`fingerprint`, cheaper than hashing
    every column per call: one comparison of bytes per pandas block where nothing changed,
    the pandas block layout checked by identity).

    Args:
        net: the net (its tables are copied; result tables, private keys and the
            tables of ``_SKIP_TABLES`` are not).
    """

    def __init__(self, net: pandapowerNet):
        self.scalars = tuple(net.get(a) for a in SCALARS)
        self.keys = self._keys(net)
        self.tables: dict[str, _TableSnap] = {}
        for key in self.keys:
            self.tables[key] = self._snap(net[key])

    @staticmethod
    def _keys(net) -> tuple:
        return tuple(
            k
            for k, v in net.items()
            if not k.startswith(("res_", "_"))
            and k not in _SKIP_TABLES
            and isinstance(v, pd.DataFrame)
            and len(v)
        )

    @staticmethod
    def _snap(df: pd.DataFrame) -> _TableSnap:
        blocks = _blocks(df)
        if blocks is None:  # one column per "block"
            blocks = tuple(
                (np.array([i]), np.asarray(df.iloc[:, i].to_numpy())[None, :])
                for i in range(len(df.columns))
            )
        copies = tuple((pos, values.copy()) for pos, values in blocks)
        blocks = tuple((pos, values, _content(values)) for pos, values in copies)
        return _TableSnap(df, df.columns, df.index, _block_tuple(df), blocks)

    def changed(self, net: pandapowerNet) -> set | None:
        """The (table, column) pairs whose values changed since the snapshot (empty: none),
        or None where more than values changed (tables, rows, columns, dtypes, scalars)."""
        if tuple(net.get(a) for a in SCALARS) != self.scalars or self._keys(net) != self.keys:
            return None
        out: set = set()
        for key, snap in self.tables.items():
            df = net[key]
            if not (df.columns is snap.columns or df.columns.equals(snap.columns)):
                return None
            if not (df.index is snap.index or df.index.equals(snap.index)):
                return None
            tup = _block_tuple(df)
            if tup is not None and tup is snap.block_tuple:  # the same pandas blocks
                blocks = [blk.values for blk in tup]
                blocks = [
                    v if isinstance(v, np.ndarray) else np.asarray(v, dtype=object).reshape(1, -1)
                    for v in blocks
                ]
            else:
                blocks = self._layout(df, snap)
                if blocks is None:  # another block layout: column by column
                    if not self._by_column(df, snap, key, out):
                        return None
                    continue
            for values, (pos, values0, content0) in zip(blocks, snap.blocks, strict=True):
                content = _content(values)
                if isinstance(content, bytes) and content == content0:
                    continue
                if isinstance(content, list) and _same_list(content, content0):
                    continue
                same = _equal(values, values0)
                out.update((key, snap.columns[p]) for p in pos[~same])
        return out

    @staticmethod
    def _layout(df, snap: _TableSnap) -> list | None:
        """The blocks' values where pandas' layout (positions, dtypes) is the snapshot's."""
        blocks = _blocks(df)
        if blocks is None or len(blocks) != len(snap.blocks):
            return None
        for (pos, values), (pos0, values0, _) in zip(blocks, snap.blocks, strict=True):
            if values.dtype != values0.dtype or not np.array_equal(pos, pos0):
                return None
        return [values for _, values in blocks]

    @staticmethod
    def _by_column(df, snap: _TableSnap, key: str, out: set) -> bool:
        blocks = _blocks(df)
        if blocks is None:
            column = {i: np.asarray(df.iloc[:, i].to_numpy()) for i in range(len(df.columns))}
        else:
            column = {int(p): values[row] for pos, values in blocks for row, p in enumerate(pos)}
        for pos, values0, _ in snap.blocks:
            for row, p in enumerate(pos):
                have = column[int(p)]
                want = values0[row]
                if have.dtype != want.dtype and not (
                    want.dtype.kind == "O" and have.dtype.kind not in "biuf"
                ):
                    return False
                if not _equal(have[None, :], want[None, :])[0]:
                    out.add((key, snap.columns[p]))
        return True

    def update(self, net: pandapowerNet, tables: set) -> None:
        """Take the snapshot of ``tables`` anew (after their changed values were used)."""
        for key in tables:
            self.tables[key] = self._snap(net[key])
