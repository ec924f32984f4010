"""The block path of ``run_batch``: many steps solved together by a chord Newton method.

After the first step of a batch (or of a Dask chunk) is solved through the
:class:`~pp_islanded.batch.solver.StepSolver` (the engine's pipeline, which caches the
model, and the :class:`~pp_islanded.batch.fast.FastPath` confirmed on it),
:meth:`BlockSolver.create` takes over where the model is a pure droop model
(:func:`block_model.unsupported`) and the block reproduces that step's logged columns. A
chunk of S steps is then one set of arrays with a trailing step axis
(:class:`~pp_islanded.batch.block_model.BlockModel`); the Newton Jacobian of the slot map
(:meth:`pp_islanded.newton.unknowns.Unknowns.jacobian`) is taken once at a solved state
and factorised once (the explicit inverse for small nets, SuperLU else), and
``x <- x - J0^-1 F(x)`` runs for all steps together, one triangular solve with S
right-hand sides per iteration; J0 is refreshed at a representative state when the
contraction is slow. Every step iterates below the mismatch a warm-started single solve
reaches (:meth:`~pp_islanded.engine.Engine.warm_tolerance`), so it equals a separate
``runpp_droop`` of it, and then takes one more step, so chunks of other composition agree
to rounding. Steps that do not converge within the budget, are infeasible (an island with
every unit at a P limit, lossless demand beyond the limits), leave the modelled range
(f <= 0.2 f_nom, NaN) go back to the per-step path unchanged
(:func:`~pp_islanded.batch.steps.run_steps`).
"""

from __future__ import annotations

import contextlib
import functools

import numpy as np
import scipy.linalg
from scipy.sparse.linalg import splu

from pp_islanded.batch.block_model import BlockModel, Chunk, unsupported
from pp_islanded.batch.block_results import BlockColumns

#: The explicit (dense) inverse of J0 up to this many unknowns, SuperLU above.
DENSE_MAX = 400
#: Chord iterations per chunk and Jacobian refreshes within them.
MAX_ITERATION = 40
MAX_REFRESH = 4
#: A chord iteration that shrinks the largest mismatch by less than this refreshes J0.
SLOW_RATE = 0.25
#: Complex (bus + branch) x step entries per chunk (memory: about 0.5 kB each).
CHUNK_BUDGET = 400_000
#: The block iterates to this fraction of a warm single solve's tolerance: chunks of
#: other composition (Dask) then agree with the serial run to rounding.
TIGHTER = 1e-3
#: The target is never below this multiple of eps x the largest bus's sum |Y| |V|^2 (one
#: unit in the last place of |V| there moves the mismatch that much: it stalls at about
#: 0.05 ... 0.2 of it).
ROUNDING = 0.3
#: A step whose mismatch stops falling within this multiple of the target is converged
#: (rounding floor); one that stalls higher goes to the per-step path.
FLOOR = 10.0
#: Where the block path and the per-step path must agree on the first step (relative and
#: absolute: pu, degree, Hz, MW, MVAr, percent). The per-step solve stops at its first
#: iterate below ``tolerance_mva`` (1e-8 MVA), the block far below it; an unmodelled
#: feature differs by orders of magnitude more.
VERIFY_ATOL = 1e-7


def chunk_steps(n_bus: int, n_branch: int) -> int:
    """Steps per block chunk for a net of this size (64 ... 4096)."""
    return int(np.clip(CHUNK_BUDGET // max(n_bus + n_branch, 1), 64, 4096))


@functools.cache
def _blas_controller():
    """threadpoolctl's controller of the loaded BLAS libraries (None without it)."""
    try:
        from threadpoolctl import ThreadpoolController
    except ImportError:  # pragma: no cover - optional
        return None
    return ThreadpoolController()


def one_blas_thread():
    """A context in which BLAS runs on one thread: the block's many small products and
    SuperLU's multi-right-hand-side solves lose to threads spinning on a busy machine
    (parallelism is Dask's job). A no-op where threadpoolctl (a dependency) is missing."""
    controller = _blas_controller()
    if controller is None:  # pragma: no cover - optional
        return contextlib.nullcontext()
    return controller.limit(limits=1, user_api="blas")


def _dsbus_dv(numba: bool):
    from pp_islanded.newton.solve import _dsbus_dv as pick

    return pick(numba)


class BlockSolver:
    """Solves chunks of steps of a :class:`~pp_islanded.batch.solver.StepSolver`'s net.

    Use :meth:`create`; ``counts`` holds the steps solved by the block (``"block"``) and
    the chord iterations / Jacobian factorisations it took.
    """

    def __init__(self, bm: BlockModel, start: dict, target_mva: float, numba: bool):
        self.bm = bm
        self.out = BlockColumns(bm)
        self.model = bm.model
        self.vm0 = np.asarray(start["vm"], float)
        self.va0 = np.asarray(start["va"], float)
        self.f0 = np.asarray(start["f_island"], float)
        # the rounding floor of the mismatch: eps x the largest sum of |Y_ij| |V_i| |V_j|
        y_abs = abs(self.model.ybus(self.f0)).sum(axis=1).max()
        floor = ROUNDING * np.finfo(float).eps * float(y_abs) * float(np.max(self.vm0)) ** 2
        self.target = max(TIGHTER * target_mva / bm.base, floor)
        self.numba = numba
        self.chunk = chunk_steps(bm.nb, bm.nbr)
        from pp_islanded.newton.unknowns import Unknowns

        self.slots = Unknowns(self.model)
        self.pvpq = self.slots.pvpq
        self.counts = {"block": 0, "iterations": 0, "factorisations": 0}
        self._lu = None
        self._factorise(self.vm0, self.va0, self.f0, _reference(bm))

    # ------------------------------------------------------------------ creation
    @classmethod
    def create(cls, solver, values: list[np.ndarray], written: list[np.ndarray]):
        """The block solver of ``solver`` right after it solved the step ``values`` (one
        array per target) with the columns ``written``; None where the block path does not
        apply (``solver.block_reason`` says why)."""
        fast = solver._fast
        if not fast or solver.algorithm != "newton":
            solver.block_reason = "no fast path"
            return None
        entry = solver.engine.entry
        if entry is None or entry.start is None:
            solver.block_reason = "no cached model"
            return None
        features = unsupported(entry.model, solver.options, rows=True)
        if features:
            solver.block_reason = features
            return None
        numba = fast.options.get("numba", True)
        rl = entry.z_model == "series_rl"
        bm = BlockModel(entry.model, solver.net, entry.private, solver.targets, fast, numba, rl)
        if bm.uncovered:
            solver.block_reason = bm.uncovered
            return None
        tol = solver.options.get("tolerance_mva", 1e-8)
        try:
            block = cls(bm, entry.start, solver.engine.warm_tolerance(tol), numba)
        except (RuntimeError, ValueError, np.linalg.LinAlgError) as err:
            solver.block_reason = f"no Jacobian ({err})"
            return None
        got, ok = block.solve_chunk([np.asarray(v, float)[None, :] for v in values])
        same = bool(ok[0]) and all(
            a[0].shape == b.shape
            and np.allclose(a[0], b, rtol=VERIFY_ATOL, atol=VERIFY_ATOL, equal_nan=True)
            for a, b in zip(got, written, strict=True)
        )
        block.counts["block"] = 0
        if not same:
            solver.block_reason = "the block residual does not reproduce the first step"
            return None
        solver.block_reason = None
        return block

    # ------------------------------------------------------------------ the Jacobian
    def _factorise(self, vm, va, f, ref: Chunk) -> None:
        """Take the Newton Jacobian at the state (one step) and factorise it."""
        from pp_islanded.newton.unknowns import NewtonState

        model = self.model.with_set_points(
            p_ref=ref.p_ref[:, 0],
            q_ref=ref.q_ref[:, 0],
            f_ref=ref.f_ref[:, 0],
            vm_ref=ref.vm_ref[:, 0],
        )
        nb, ni, nd = model.n_bus, model.n_island, len(model.units.bus)
        st = model.limit_droop(*model.droop_pq(vm, f))
        state = NewtonState(
            model=model,
            vm=vm.copy(),
            va=va.copy(),
            f=f.copy(),
            p_fix=np.full(nd, np.nan),
            q_fix=np.full(nd, np.nan),
            p_state=st.p_state,
            q_state=st.q_state,
            pv_state=np.zeros(0, dtype=np.int8),
            q_gen=np.zeros(nb),
            p_slack=np.zeros(0),
            sig=np.zeros(ni),
            hold_isl=np.zeros(ni, dtype=bool),
            hold_bus=np.zeros(nb, dtype=bool),
            sec_hold=np.zeros(ni, dtype=bool),
            gen_bus_held=np.zeros(nb, dtype=bool),
        )
        V = vm * np.exp(1j * va)
        Ybus, dY = model.ybus_and_derivative(f)
        inj = model.droop_injection(vm, f, st.p_state, st.q_state, state.p_fix, state.q_fix)
        J = self.slots.jacobian(state, V, Ybus, dY, inj, _dsbus_dv(self.numba))
        if J.shape[0] <= DENSE_MAX:  # small: the explicit inverse, one matrix product
            self._lu = ("dense", scipy.linalg.inv(J.toarray(), check_finite=True))
        else:
            self._lu = ("sparse", splu(J.tocsc()))
        self.counts["factorisations"] += 1

    def _step(self, rhs: np.ndarray) -> np.ndarray:
        kind, lu = self._lu
        if kind == "dense":
            return lu @ rhs
        return lu.solve(np.asfortranarray(rhs))

    # ------------------------------------------------------------------ a chunk
    def solve_chunk(self, values: list[np.ndarray]) -> tuple[list[np.ndarray], np.ndarray]:
        """Solve S steps (``values``: one (S x elements) array per target).

        Returns:
            (columns, ok): the logged columns (S x columns each; rows of steps not ok are
            NaN) and which steps the block solved (the others go to the per-step path).
        """
        with one_blas_thread():
            return self._solve_chunk(values)

    def _solve_chunk(self, values: list[np.ndarray]) -> tuple[list[np.ndarray], np.ndarray]:
        bm = self.bm
        ch = bm.chunk(values)
        S = ch.s_const.shape[1]
        vm, va, f, ok = self._iterate(ch, S)
        ok &= ~bm.lossless_infeasible(ch)
        ok &= np.all(f > 0.2 * bm.f_nom, axis=0) & np.all(vm > 0, axis=0)
        if bm.limited and ok.any():
            _, _, at_p = bm.droop(vm[:, ok], f[:, ok], ch.take(ok))
            sat = bm.saturated(at_p)
            ok[np.flatnonzero(ok)[sat]] = False
        cols = np.flatnonzero(ok)
        taken = [v[cols] for v in values]
        got = self.out.results(vm[:, cols], va[:, cols], f[:, cols], ch.take(cols), taken)
        out = []
        for g in got:
            full = np.full((S, g.shape[1]), np.nan)
            full[cols] = g
            out.append(full)
        self.counts["block"] += len(cols)
        return out, ok

    def _refresh(self, vm, va, f, cha: Chunk, mis, prev, keep) -> bool:
        """Refactorise J0 at the median of the going-on steps far from done where one of
        them contracted slower than :data:`SLOW_RATE`; whether it did."""
        big = keep & (mis > 100 * self.target)
        if not big.any() or np.max(mis[big] / prev[big]) <= SLOW_RATE:
            return False
        cand = np.flatnonzero(big)
        k = int(cand[np.argsort(mis[cand])[len(cand) // 2]])
        self._factorise(vm[:, k], va[:, k], f[:, k], cha.take(np.array([k])))
        return True

    def _chord_step(self, vm, va, f, F) -> np.ndarray:
        """x <- x - J0^-1 F in place (columns of F that are 0 stay); the steps that left
        the modelled range (|V| or f <= 0: |V| set NaN)."""
        n, nb = len(self.pvpq), self.bm.nb
        dx = self._step(-np.concatenate([F.real, F.imag]))
        va[self.pvpq] += dx[:n]
        vm += dx[n : n + nb]
        f += dx[n + nb :]
        bad = (vm <= 0).any(axis=0) | (f <= 0).any(axis=0)
        if bad.any():
            vm[:, bad] = np.nan
        return bad

    def _iterate(self, ch: Chunk, S: int) -> tuple:
        """Chord Newton on all steps of the chunk; (vm, va, f, converged)."""
        bm = self.bm
        VM = np.repeat(self.vm0[:, None], S, axis=1)
        VA = np.repeat(self.va0[:, None], S, axis=1)
        FF = np.repeat(self.f0[:, None], S, axis=1)
        ok = np.zeros(S, dtype=bool)
        act = np.arange(S)
        vm, va, f, cha = VM.copy(), VA.copy(), FF.copy(), ch
        prev = None
        refresh = 0
        for it in range(MAX_ITERATION + 1):
            F = bm.residual(vm, va, f, cha)[0]
            mis = np.maximum(np.abs(F.real), np.abs(F.imag)).max(axis=0)
            finite = np.isfinite(mis)
            conv = finite & (mis < self.target)
            stop = conv | ~finite | (it == MAX_ITERATION)
            if prev is not None:  # stalled: at the rounding floor near the target, done;
                stalled = finite & (mis > 0.9 * prev)  # elsewhere (a kink): per step
                conv |= stalled & (mis < FLOOR * self.target)
                stop |= stalled & (it > 4)
            keep = ~stop
            if prev is not None and refresh < MAX_REFRESH and keep.any():
                refresh += self._refresh(vm, va, f, cha, mis, prev, keep)
            # the converged steps take this step too: from their mismatch it settles the
            # modes the mismatch barely shows (the units' Q sharing), so chunks of other
            # composition (Dask) agree with the serial run to rounding
            conv &= ~self._chord_step(vm, va, f, np.where(keep | conv, F, 0.0))
            if stop.any():
                cols = act[stop]
                VM[:, cols], VA[:, cols], FF[:, cols] = vm[:, stop], va[:, stop], f[:, stop]
                ok[cols] = conv[stop]
                act = act[keep]
                vm, va, f, mis = vm[:, keep], va[:, keep], f[:, keep], mis[keep]
                cha = cha.take(keep)
            if not len(act):
                break
            prev = mis
            self.counts["iterations"] += 1
        return VM, VA, FF, ok


def _reference(bm: BlockModel) -> Chunk:
    """The set-points of the reference model as a one-step chunk."""
    u = bm.u
    col = [a[:, None] for a in (u.p_ref, u.q_ref, u.f_ref, u.vm_ref)]
    return Chunk(bm.s0[0], None, None, *col)
