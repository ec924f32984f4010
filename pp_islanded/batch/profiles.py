"""Profiles of the batch API: validation and reading pandapower ConstControl controllers.

A profile set is a dict ``{"table.column": DataFrame}``: rows are the time steps, columns
are element indices of ``net[table]``, values the column's value at each step. Only the
injection and set-point columns of :data:`~pp_islanded.engine.fingerprint.INJECTION_COLUMNS`
may vary (anything else changes the model). :func:`validate_profiles` checks keys,
elements, steps and values before anything runs and returns :class:`ProfileTarget` s with
the positional rows to write and one float array (steps x elements) each.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
from pandapower.auxiliary import pandapowerNet

from pp_islanded.engine.fingerprint import INJECTION_COLUMNS
from pp_islanded.exceptions import DroopInputError, input_error

PROFILE_KEYS: tuple[str, ...] = tuple(
    f"{t}.{c}" for t, cols in INJECTION_COLUMNS.items() for c in cols
)


@dataclass(frozen=True)
class ProfileTarget:
    """One validated profile: write ``values[step]`` into ``net[table][column]`` at ``rows``.

    Attributes:
        table: the net table (``"load"``, ``"droop"``, ...).
        column: the column (``"p_mw"``, ``"p_ref_mw"``, ...), in its unit.
        index: the element indices (profile columns).
        rows: their positions in ``net[table]``.
        values: float array, shape (steps, elements).
    """

    table: str
    column: str
    index: np.ndarray
    rows: np.ndarray
    values: np.ndarray

    @property
    def key(self) -> str:
        """``"table.column"``."""
        return f"{self.table}.{self.column}"

    def chunk(self, start: int, stop: int) -> ProfileTarget:
        """The same target for the steps ``start:stop`` (positions)."""
        return ProfileTarget(
            self.table, self.column, self.index, self.rows, self.values[start:stop]
        )


#: Tables :func:`~pp_islanded.convert_to_droop` converts, and per profiled column the
#: droop set-point that takes its part (None: no droop equivalent).
CONVERTED_TABLES = ("sgen", "gen", "storage", "ext_grid")
DROOP_COLUMN_FOR = {
    "p_mw": ("p_ref_mw",),
    "q_mvar": ("q_ref_mvar",),
    "scaling": ("p_ref_mw", "q_ref_mvar"),
    "vm_pu": ("vm_ref_pu",),
    "va_degree": (),
}


def converted_units(net: pandapowerNet, table: str, elements) -> tuple[list, list]:
    """The ``elements`` of ``net[table]`` that :func:`~pp_islanded.convert_to_droop`
    replaced (out of service and named by a ``net.droop`` row's ``element`` and
    ``element_index``) and their droop rows."""
    droop = net.get("droop")
    if (
        table not in CONVERTED_TABLES
        or not isinstance(droop, pd.DataFrame)
        or not {"element", "element_index"} <= set(droop.columns)
    ):
        return [], []
    of = droop[(droop.element == table).to_numpy(bool) & droop.element_index.notna().to_numpy(bool)]
    unit = dict(zip(of.element_index.astype(np.int64).tolist(), of.index.tolist(), strict=True))
    service = net[table].in_service
    hit = [e for e in elements if e in unit and e in service.index and not bool(service.at[e])]
    return hit, [unit[e] for e in hit]


def _replaced(net: pandapowerNet, key: str, table: str, column: str, elements) -> str | None:
    """Why a profile of converted elements is refused (None: it drives none)."""
    hit, units = converted_units(net, table, elements)
    if not hit:
        return None
    names = ", ".join(str(e) for e in hit)
    droops = ", ".join(str(u) for u in units)
    text = (
        f"profile {key!r} drives {table}s {names} that convert_to_droop replaced by droop "
        f"units {droops}: they are out of service, the profile would change nothing"
    )
    use = DROOP_COLUMN_FOR.get(column, ())
    if not use:
        return f"{text}; droop units have no {column} set-point (run runpp_droop per case)"
    cols = " and ".join(repr(f"droop.{c}") for c in use)
    sign = "-" if table == "storage" else ""  # load sign -> generator sign
    note = ""
    if column in ("p_mw", "q_mvar"):
        note = f" (= {sign}{column} x scaling{', storage is in load sign' if sign else ''})"
    hint = ""
    if len(use) == 1:
        hint = (
            f", e.g. profiles['droop.{use[0]}'] = {sign}profiles.pop({key!r})"
            f"[[{names}]].set_axis([{droops}], axis=1)"
        )
    return f"{text}; give the units' set-point {cols} instead{note}{hint}"


def step_label(label):
    """A step label as a plain Python value (numpy scalars print as ``np.int64(3)``)."""
    return label.item() if isinstance(label, np.generic) else label


def _split_key(key) -> tuple[str, str]:
    if not isinstance(key, str) or key not in PROFILE_KEYS:
        table, _, column = str(key).partition(".")
        raise DroopInputError(
            f"profiles: unknown key {key!r}; the batch path varies only injections and "
            f"set-points, keys 'table.column' out of {list(PROFILE_KEYS)} (a change of any "
            f"other column changes the model: run runpp_droop per case instead)",
            table=table or None,
            column=column or None,
        )
    table, column = key.split(".")
    return table, column


def _check_frame(net, key: str, table: str, column: str, df) -> np.ndarray:
    """Check one profile's type and elements; return the elements' positions in the table."""
    if not isinstance(df, pd.DataFrame):
        raise input_error(
            table,
            None,
            column,
            f"profile {key!r} must be a pandas DataFrame (rows: time "
            f"steps, columns: element indices), got {type(df).__name__}",
        )
    if table not in net or not isinstance(net[table], pd.DataFrame) or column not in net[table]:
        raise input_error(table, None, column, f"profile {key!r}: the net has no such column")
    elements = net[table].index
    if df.columns.has_duplicates:
        dup = df.columns[df.columns.duplicated()].unique().tolist()
        raise input_error(table, dup, column, f"profile {key!r} names these elements twice")
    missing = [c for c in df.columns if c not in elements]
    if missing:
        raise input_error(
            table, missing, column, f"profile {key!r} names elements that are not in net.{table}"
        )
    if df.index.has_duplicates:
        raise input_error(table, None, column, f"profile {key!r}: duplicate time steps")
    return elements.get_indexer(df.columns)


def _check_values(key: str, table: str, column: str, df: pd.DataFrame) -> np.ndarray:
    try:
        values = df.to_numpy(dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise input_error(table, None, column, f"profile {key!r}: values must be numbers") from err
    bad = ~np.isfinite(values)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise input_error(
            table,
            df.columns[j],
            column,
            f"profile {key!r}: value at time step {step_label(df.index[i])!r} is "
            f"{float(values[i, j])!r}; "
            f"every value must be finite ({int(bad.sum())} are not)",
        )
    return values


def validate_profiles(
    net: pandapowerNet, profiles: Mapping, time_steps: Sequence | None = None
) -> tuple[pd.Index, list[ProfileTarget]]:
    """Check ``profiles`` against ``net`` and select ``time_steps``.

    Args:
        net: the pandapower net the profiles apply to.
        profiles: ``{"table.column": DataFrame}`` (see the module docstring).
        time_steps: the steps to run (labels of the profiles' index); None: all of them.

    Returns:
        ``(steps, targets)``: the step labels in run order and one target per profile.

    Raises:
        DroopInputError: unknown key, wrong type, elements not in the table, steps that
            differ between profiles or are missing, non-finite values.
    """
    if not isinstance(profiles, Mapping):
        raise DroopInputError(
            f"profiles must be a dict {{'table.column': DataFrame}}, got {type(profiles).__name__}"
        )
    checked = []
    for key, df in profiles.items():
        table, column = _split_key(key)
        checked.append((key, table, column, df, _check_frame(net, key, table, column, df)))
        refused = _replaced(net, key, table, column, df.columns.tolist())
        if refused:
            hit = converted_units(net, table, df.columns.tolist())[0]
            raise input_error(table, hit, column, refused)
    steps = _common_steps(checked, time_steps)
    targets = []
    for key, table, column, df, rows in checked:
        values = _check_values(key, table, column, df if df.index.equals(steps) else df.loc[steps])
        targets.append(ProfileTarget(table, column, df.columns.to_numpy(), rows, values))
    return steps, targets


def _common_steps(checked: list, time_steps) -> pd.Index:
    if checked:
        first_key, first = checked[0][0], checked[0][3]
        index = first.index
        for key, table, column, df, _ in checked[1:]:
            if not df.index.equals(index):
                raise input_error(
                    table,
                    None,
                    column,
                    f"profile {key!r} has other time steps than "
                    f"{first_key!r} (every profile must have the same index, in the same order)",
                )
    if time_steps is None:
        if not checked:
            raise DroopInputError("run_batch: no profiles and no time_steps: nothing to run")
        return index
    steps = pd.Index(list(time_steps))
    if steps.has_duplicates:
        raise DroopInputError("run_batch: time_steps has duplicate steps", column="time_steps")
    if checked:
        missing = steps.difference(index)
        if len(missing):
            key, table, column = checked[0][:3]
            raise input_error(
                table,
                None,
                column,
                f"profile {key!r} has no rows for time steps "
                f"{[step_label(m) for m in missing[:10]]}{' ...' if len(missing) > 10 else ''}",
            )
    return steps


def profiles_from_controllers(net: pandapowerNet) -> dict[str, pd.DataFrame]:
    """Read a net's pandapower ``ConstControl`` controllers (``DFData`` sources) as profiles.

    Each in-service ConstControl with a data source gives the columns ``profile_name`` of
    its ``DFData`` frame times ``scale_factor``, renamed to its ``element_index``, under the
    key ``"element.variable"``. A ConstControl without data source keeps the net's values
    and is skipped, so an existing pandapower time-series setup runs on :func:`run_batch`.

    Args:
        net: a pandapower net with ``net.controller``.

    Returns:
        ``{"table.column": DataFrame}`` for :func:`pp_islanded.run_batch`.

    Raises:
        DroopInputError: a controller of another kind, a data source other than ``DFData``,
            a variable that is not an injection or set-point, or two controllers of one
            element and variable.
    """
    from pandapower.control import ConstControl
    from pandapower.timeseries import DFData

    parts: dict[str, list[pd.DataFrame]] = {}
    ctrl = net.get("controller")
    if ctrl is None or len(ctrl) == 0:
        return {}
    for i, row in ctrl.iterrows():
        obj = row["object"]
        if not bool(row.get("in_service", True)):
            continue
        if not isinstance(obj, ConstControl):
            raise input_error(
                "controller",
                i,
                "object",
                f"{type(obj).__name__} is not a ConstControl: the "
                "batch path runs no control loop (use pandapower's run_timeseries)",
            )
        if obj.data_source is None:
            continue
        if not isinstance(obj.data_source, DFData):
            raise input_error(
                "controller",
                i,
                "object",
                f"data source {type(obj.data_source).__name__} is not a DFData",
            )
        key = f"{obj.element}.{obj.variable}"
        try:
            _split_key(key)
        except DroopInputError as err:
            raise input_error("controller", i, "object", str(err)) from None
        names = np.atleast_1d(obj.profile_name).tolist()
        elements = np.atleast_1d(obj.element_index).tolist()
        refused = _replaced(net, key, obj.element, obj.variable, elements)
        if refused:
            raise input_error("controller", i, "object", f"a ConstControl's {refused}")
        frame = obj.data_source.df[names] * obj.scale_factor
        frame.columns = elements
        parts.setdefault(key, []).append(frame)
    out = {}
    for key, frames in parts.items():
        df = pd.concat(frames, axis=1) if len(frames) > 1 else frames[0]
        if df.columns.has_duplicates:
            table, column = key.split(".")
            dup = df.columns[df.columns.duplicated()].unique().tolist()
            raise input_error(table, dup, column, "controlled by more than one ConstControl")
        out[key] = df
    return out
