"""``run_batch``: many steps of injections and set-points on one net, results as arrays.

Validation (profiles, output) -> one private working copy -> the step loop through the
:class:`~pp_islanded.batch.solver.StepSolver` seam, serial or in chunks on a Dask cluster
(:mod:`pp_islanded.batch.distributed`) -> one DataFrame per logged result column, like
pandapower's ``OutputWriter.output``. Failed steps: NaN results, ``converged`` False and
one warning (or ``IslandedNotConverged`` naming the step with ``raise_on_divergence``).
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd
from pandapower.auxiliary import pandapowerNet

from pp_islanded.batch.distributed import run_distributed
from pp_islanded.batch.profiles import step_label, validate_profiles
from pp_islanded.batch.solver import (
    OutputSpec,
    StepSolver,
    parse_output,
    without_controllers,
    working_copy,
)
from pp_islanded.batch.steps import ChunkResult, progress_bar, run_steps
from pp_islanded.engine import merged_options
from pp_islanded.validate import validate_options


def _assemble(
    outputs: Sequence[OutputSpec], steps: pd.Index, chunks: Sequence[ChunkResult]
) -> dict[str, pd.DataFrame]:
    """Concatenate chunk results in step order into the OutputWriter-like dict."""
    out: dict[str, pd.DataFrame] = {}
    for k, spec in enumerate(outputs):
        columns = next((c.columns[k] for c in chunks if c.columns[k] is not None), None)
        if columns is None:
            columns = pd.Index(spec.index or [])
        blocks = []
        for c in chunks:
            n = len(c.converged)
            if c.values[k] is None:
                blocks.append(np.full((n, len(columns)), np.nan))
            elif not c.columns[k].equals(columns):
                df = pd.DataFrame(c.values[k], columns=c.columns[k])
                blocks.append(df.reindex(columns=columns).to_numpy())
            else:
                blocks.append(c.values[k])
        if len(blocks) == 1:  # the serial run: no copy of the (steps x columns) array
            data = blocks[0]
        else:
            data = np.concatenate(blocks) if blocks else np.empty((0, len(columns)))
        out[spec.key] = pd.DataFrame(data, index=steps.copy(), columns=columns.copy())
    conv = np.concatenate([c.converged for c in chunks]) if chunks else np.zeros(0, bool)
    out["converged"] = pd.Series(conv, index=steps.copy(), name="converged")
    paths: dict[str, int] = {}
    for c in chunks:
        for key, count in c.paths.items():
            paths[key] = paths.get(key, 0) + int(count)
    out["converged"].attrs["paths"] = paths
    return out


def _warn_failed(steps: pd.Index, chunks: Sequence[ChunkResult]) -> None:
    failed, first = [], None
    offset = 0
    for c in chunks:
        for i, msg in c.errors.items():
            failed.append(step_label(steps[offset + i]))
            first = first or msg
        offset += len(c.converged)
    if failed:
        shown = ", ".join(repr(s) for s in failed[:20]) + (" ..." if len(failed) > 20 else "")
        warnings.warn(
            f"run_batch: {len(failed)} of {len(steps)} time steps did not converge (NaN "
            f"results, converged False): {shown}. First error: {first}",
            UserWarning,
            stacklevel=3,
        )


def _warn_slow(steps: pd.Index, chunks: Sequence[ChunkResult]) -> None:
    """One warning where steps went one by one for want of the block path."""
    reason = next((c.slow for c in chunks if c.slow), None)
    if reason is None:
        return
    single = sum(int(c.paths.get("single", 0)) for c in chunks)
    warnings.warn(
        f"run_batch: {single} of {len(steps)} time steps were solved one by one (the "
        f"per-step path, 10-300x slower than the block path) because of: {reason}",
        UserWarning,
        stacklevel=3,
    )


def run_batch(
    net: pandapowerNet,
    profiles: Mapping[str, pd.DataFrame],
    time_steps: Sequence | None = None,
    output: Sequence | None = None,
    algorithm: str = "newton",
    progress: bool = True,
    client: Any = None,
    raise_on_divergence: bool = False,
    **kwargs,
) -> dict[str, pd.DataFrame]:
    """Solve many time steps of injections and set-points on one net (a batch calculation).

    Every step writes its profile values into a private working copy of ``net`` and solves
    it like :func:`~pp_islanded.runpp_droop`, warm-started from the previous step; the
    results of every step equal a separate ``runpp_droop`` of that step (to the solver's
    tolerance) and ``pandapower.timeseries.run_timeseries(net, run=runpp_droop)`` with
    ConstControls on the same profiles. ``net`` itself is not modified (neither its inputs
    nor its ``res_*`` tables); its controllers are ignored (see
    :func:`profiles_from_controllers`).

    After the first step, where the model allows it (no ``enforce_q_lims``; Newton; the
    default columns or some of them), chunks of
    steps are solved together by the block path (:mod:`pp_islanded.batch.block`), each
    step to the accuracy of a warm single solve; steps it does not solve go through the
    per-step path. ``result["converged"].attrs["paths"]`` counts the steps of each path (a
    failed step under ``"single"``, the path it failed on: the counts sum to the steps);
    where the steps go one by one for want of the block path, one ``UserWarning`` names
    the feature that keeps it off (a logged column, a profile, droop rows, an option).
    Profiles of elements that :func:`~pp_islanded.convert_to_droop` replaced are refused.

    Args:
        net: pandapower net with a ``droop`` table.
        profiles: ``{"table.column": DataFrame}``, rows the time steps, columns element
            indices of ``net[table]``; keys: ``load``/``sgen``/``storage`` ``p_mw``,
            ``q_mvar``, ``scaling``; ``droop`` ``p_ref_mw`` [MW], ``q_ref_mvar`` [MVAr],
            ``f_ref_hz`` [Hz], ``vm_ref_pu``; ``gen`` ``p_mw``, ``vm_pu``, ``scaling``;
            ``ext_grid`` ``vm_pu``, ``va_degree``.
        time_steps: labels of the profiles' index to run, in this order (None: all).
        output: result columns to log, ``"res_table.column"`` or ``(res_table, column[,
            index])``; None: ``res_island.f_hz``, ``res_bus.vm_pu``, ``res_bus.va_degree``,
            ``res_droop.p_mw``, ``res_droop.q_mvar``, ``res_line.loading_percent``.
        algorithm: ``"newton"`` or ``"nested"``.
        progress: show a tqdm progress bar with steps/s.
        client: a ``dask.distributed.Client``: the steps run in chunks on its workers.
        raise_on_divergence: raise at the first failed step instead of NaN results.
        **kwargs: further options of :func:`~pp_islanded.runpp_droop` (``init`` is set
            by the batch path).

    Returns:
        ``{"res_table.column": DataFrame (steps x element index), "converged": Series}``,
        like pandapower's ``OutputWriter.output``; rows of failed steps are NaN.

    Raises:
        DroopInputError: invalid profiles, time steps, output or options, a profile of elements
            replaced by droop units (before anything runs).
        IslandedNotConverged: with ``raise_on_divergence``, the first failed step (its
            message and ``time_step`` attribute name the step).
    """
    # the options of every step, checked once (a step solves through the engine)
    validate_options(merged_options(kwargs, algorithm=algorithm, init="auto"))
    steps, targets = validate_profiles(net, profiles, time_steps)
    outputs = parse_output(output)
    if client is not None:
        chunks = run_distributed(  # the workers unpickle copies of their own
            client,
            without_controllers(net),
            targets,
            outputs,
            steps,
            algorithm,
            kwargs,
            raise_on_divergence,
            progress,
        )
    else:
        solver = StepSolver(working_copy(net), targets, outputs, algorithm, kwargs)
        with progress_bar(len(steps), progress) as bar:
            chunks = [run_steps(solver, targets, steps, raise_on_divergence, bar.update)]
    _warn_failed(steps, chunks)
    _warn_slow(steps, chunks)
    return _assemble(outputs, steps, chunks)
