"""The engine: the one object that owns the solves of a net, single and repeated.

:meth:`Engine.run` is the pipeline of every solve (build or reuse the model -> solve ->
write), used by :func:`~pp_islanded.runpp_droop` and by the batch's per-step path;
:meth:`Engine.solve_step` is the batch's warm step on the cached model (no table written).
The engine alone decides reuse (:mod:`pp_islanded.engine.cache`), warm starts and their
tolerance (``docs/time-series.md``, "Repeated solves of one net").
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from pandapower.auxiliary import pandapowerNet

from pp_islanded.engine import cache as cache_mod
from pp_islanded.engine.build import build_model
from pp_islanded.engine.cache import Entry
from pp_islanded.engine.fingerprint import Fingerprint, Snapshot, fingerprint
from pp_islanded.exceptions import not_converged
from pp_islanded.model import IslandModel
from pp_islanded.nested import solve_nested
from pp_islanded.newton import solve_newton
from pp_islanded.results.output_writer import nan_unsolved_steps
from pp_islanded.results.solved import (
    clear_results,
    previous_state,
    solved_ppc,
    start_from_previous,
    write_results,
)
from pp_islanded.results.writer import setup_writer, write_fast
from pp_islanded.solution import Solution

logger = logging.getLogger(__name__)


@dataclass
class Engine:
    """The solves of one net: its cached model (:class:`~pp_islanded.engine.cache.Entry`),
    the warm start and counters (``builds``: cold model builds, ``hits``: calls that reused
    the model; ``last_hit``: the last call reused it, ``last_fast_write``: ... and wrote
    its results with the recycle path's writer; ``fast_writes``: how many calls did).

    Kept on the net under the private key ``net["_ppi_recycle"]`` (:meth:`of`; pandapower's
    JSON skips ``_`` keys); copies and pickles of it are empty. Read ``entry``; only the
    engine writes it.
    """

    entry: Entry | None = None
    builds: int = 0
    hits: int = 0
    last_hit: bool = False
    last_fast_write: bool = False
    fast_writes: int = 0

    def __deepcopy__(self, memo) -> Engine:
        return Engine()

    def __copy__(self) -> Engine:
        return Engine()

    def __reduce__(self):
        return (Engine, ())

    @staticmethod
    def of(net: pandapowerNet) -> Engine:
        """The net's engine (created empty where missing)."""
        engine = net.get(cache_mod.KEY)
        if not isinstance(engine, Engine):
            engine = Engine()
            net[cache_mod.KEY] = engine
        return engine

    # ------------------------------------------------------------------ warm starts
    def warm_tolerance(self, tol: float) -> float:
        """The tolerance [MVA] of a warm solve on the cached model:
        :func:`~pp_islanded.engine.cache.warm_tolerance` with the floor of its cold solve."""
        floor = self.entry.floor if self.entry is not None else 0.0
        return cache_mod.warm_tolerance(tol, floor)

    def forget_start(self) -> None:
        """Solve the next step cold (the cached model stays)."""
        if self.entry is not None:
            self.entry.start = None

    def _started(self, sol: Solution) -> None:
        """The next warm solve starts from ``sol``: its vm, va [rad], f [Hz] (ppci)."""
        self.entry.start = {
            "vm": np.abs(sol.V),
            "va": np.angle(sol.V),
            "f_island": np.array(sol.f_island),
        }

    # ------------------------------------------------------------------ the pipeline
    def run(self, net: pandapowerNet, options: dict, kwargs: dict) -> None:
        """Solve ``net`` and write its results (the body of ``runpp_droop``).

        Args:
            net: the net (its results are rewritten; its inputs are not changed).
            options: the merged, validated options of ``runpp_droop``.
            kwargs: the further keywords (``recycle``, pandapower options).

        Raises:
            IslandedNotConverged: no convergence (results cleared, the cache dropped).
        """
        prev = previous_state(net) if options["init"] == "results" else None
        kwargs = dict(kwargs)
        recycle = kwargs.pop("recycle", None)
        self.last_hit = self.last_fast_write = False
        warm = options["algorithm"] == "newton" and not cache_mod.wants_rebuild(recycle)
        # the recycle path writes every table anew: clearing them waits for a failure
        deferred = warm and self.entry is not None and bool(self.entry.writer)
        if deferred:
            net["converged"] = False
            nan_unsolved_steps(net)
        else:
            clear_results(net)
        try:
            model, sol = self._solve(net, options, kwargs, prev, warm, deferred)
        except BaseException:  # e.g. an interrupt: nothing half-updated is kept
            self.entry = None
            if deferred:
                clear_results(net)
            raise
        if not sol.converged:
            self.entry = None
            if deferred:  # no result of the previous call is left
                clear_results(net)
            net["res_droop_history"] = sol.history
            raise not_converged(model, sol, options["algorithm"])
        self._write(net, model, sol)
        if cache_mod.changed_since(self.entry, net):
            self.entry = None

    def _solve(self, net, options, kwargs, prev, warm: bool, deferred: bool) -> tuple:
        """(model, solution) of the net: recycled (Newton) or cold."""
        if warm:
            return self._solve_recycled(net, options, kwargs, prev, deferred)
        self.entry = None
        model = build_model(net, **{**kwargs, **options})
        if options["algorithm"] == "newton":
            start = start_from_previous(model, prev)
            return model, _newton(model, options, options["init"], start)
        return model, solve_nested(net, model, options)

    def _solve_recycled(self, net, options: dict, kwargs: dict, prev, deferred: bool) -> tuple:
        """Newton on the cached model where only injections changed (warm-started from the
        cached solution unless ``init="flat"``, iterated to :meth:`warm_tolerance`,
        retried cold where that fails), else on a new model."""
        init = options["init"]
        key = cache_mod.option_key(options, kwargs)
        try:
            model, unchanged = cache_mod.reuse(self.entry, key, net)
        except Exception:
            self.entry = None
            raise
        if model is None:
            return self._build_and_keep(net, options, kwargs, prev, key, deferred)
        self.hits += 1
        self.last_hit = True
        entry = self.entry
        # nothing changed: the same solve as the first call (bit-identical results)
        if init != "flat" and entry.start is not None and not unchanged:
            tol = self.warm_tolerance(options["tolerance_mva"])
            sol = _newton(model, options, "results", entry.start, tol=tol)
            if sol.converged:
                self._started(sol)
                return model, sol
        sol = _newton(model, options, init, start_from_previous(model, prev))
        if sol.converged:
            self._started(sol)
        return model, sol

    def _build_and_keep(self, net, options, kwargs, prev, key, deferred: bool) -> tuple:
        """A cold build and solve whose model is kept for the next calls."""
        self.entry = None
        if deferred:  # a rebuild: the tables are cleared as on any cold call
            clear_results(net)
        fp, snapshot = fingerprint(net), Snapshot(net)
        model = build_model(net, **{**kwargs, **options})
        sol = _newton(model, options, options["init"], start_from_previous(model, prev))
        if sol.converged:
            self.entry = cache_mod.store(key, fp, net, model, options["load_z_model"], snapshot)
            self.builds += 1
            self.entry.floor = 10.0 * sol.max_mismatch_mva
            self._started(sol)
        return model, sol

    def _write(self, net: pandapowerNet, model: IslandModel, sol: Solution) -> None:
        """The results of a converged solve: on the recycle path with the cached writer,
        else cold (then a writer for the next recycled calls is set up where it reproduces
        them)."""
        entry = self.entry
        if self.last_hit and entry is not None and entry.writer:
            try:
                solved = solved_ppc(net, model, sol, entry.writer.unit_pos)
                write_fast(net, entry.writer, solved, sol)
            except Exception:  # noqa: BLE001 - never half-written tables: the cold writer
                logger.warning("recycle writer failed; writing cold", exc_info=True)
                entry.writer = False
                clear_results(net)
            else:
                self.last_fast_write = True
                self.fast_writes += 1
                return
        solved = write_results(net, model, sol)
        if entry is not None and entry.writer is None and entry.model is model:
            entry.writer = setup_writer(net, solved) or False  # False: tried, none fits

    # ------------------------------------------------------------------ batch steps
    def solve_step(self, net: pandapowerNet, options: dict) -> tuple | None:
        """The batch's warm step: the cached model with the injections and set-points
        written into ``net`` (:func:`~pp_islanded.engine.cache.step_model`), solved by
        Newton from the last state to :meth:`warm_tolerance`; no table is written.
        ``options``: the merged options of ``runpp_droop``
        (:func:`~pp_islanded.engine.build.merged_options`).

        Returns:
            (model, solution), the model now the cached one; None where there is no warm
            state or the solve failed (nothing changed: solve the step with :meth:`run`).
        """
        entry = self.entry
        if entry is None or entry.start is None:
            return None
        model, s_new = cache_mod.step_model(entry, net)
        tol = self.warm_tolerance(options["tolerance_mva"])
        sol = self.solve_warm(model, options, tol)
        if sol is None:
            return None
        # the cached model is now this step's: its injection digest no longer matches
        entry.model, entry.pq = model, {"s": s_new}
        entry.fp = Fingerprint(entry.fp.topology, "")
        self._started(sol)
        return model, sol

    def solve_warm(self, model: IslandModel, options: dict, tol: float) -> Solution | None:
        """Newton on ``model`` from the cached state to ``tol`` [MVA] (None: it failed or
        there is no state); the engine's state is not changed."""
        entry = self.entry
        if entry is None or entry.start is None:
            return None
        sol = _newton(model, options, "results", entry.start, tol=tol, history=False)
        return sol if sol.converged else None


def _newton(
    model: IslandModel,
    options: dict,
    init: str,
    start: dict | None,
    tol: float | None = None,
    history: bool = True,
) -> Solution:
    """``solve_newton`` of ``model`` with the options of ``runpp_droop`` (``tol``: in place
    of ``tolerance_mva``; ``history``: record the iterations)."""
    return solve_newton(
        model,
        tolerance_mva=options["tolerance_mva"] if tol is None else tol,
        max_iteration=options["max_iteration"],
        init=init,
        start=start,
        numba=bool(options["numba"]),
        enforce_q_lims=bool(options["enforce_q_lims"]),
        history=history,
    )
