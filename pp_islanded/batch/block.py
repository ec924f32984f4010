"""The block path of ``run_batch``: many steps solved together by a chord Newton method.

After the first step of a batch (or of a Dask chunk) is solved through the
:class:`~pp_islanded.batch.solver.StepSolver` (the engine's pipeline, which caches the
model, and the :class:`~pp_islanded.batch.fast.FastPath` confirmed on it),
:meth:`BlockSolver.create` takes over where the model allows it
(:func:`block_model.unsupported`) and the block reproduces that step's logged columns. A
chunk of S steps is then one set of arrays with a trailing step axis
(:class:`~pp_islanded.batch.block_model.BlockModel`), the iterate the slot map of
:class:`~pp_islanded.newton.unknowns.Unknowns` with a step axis
(:mod:`pp_islanded.batch.block_state`: held slots carry an isochronous unit's P, a
voltage-holding unit's Q, a secondary signal); the Newton Jacobian of the slot map
(:meth:`pp_islanded.newton.unknowns.Unknowns.jacobian`) is taken once per active set of
the held slots at a solved state and factorised once (the explicit inverse for small nets,
SuperLU else), and ``x <- x - J0^-1 F(x)`` runs for all steps together, one triangular
solve with S right-hand sides per iteration; J0 is refreshed at a representative state
when the contraction is slow. Every step iterates below the mismatch a warm-started single
solve reaches (:meth:`~pp_islanded.engine.Engine.warm_tolerance`), so it equals a separate
``runpp_droop`` of it, and then takes one more step, so chunks of other composition agree
to rounding. Steps that do not converge within the budget, are infeasible (an island with
every unit at a P limit, lossless demand beyond the limits), leave the modelled range
(f <= 0.2 f_nom, NaN) go back to the per-step path unchanged
(:func:`~pp_islanded.batch.steps.run_steps`).
"""

from __future__ import annotations

import contextlib
import functools
from dataclasses import replace

import numpy as np
import scipy.linalg
from scipy.sparse.linalg import splu

from pp_islanded.batch.block_model import BlockModel, Chunk, unsupported
from pp_islanded.batch.block_results import BlockColumns
from pp_islanded.batch.block_state import Pattern, held, iterate_of, store, take
from pp_islanded.newton.solve import dsbus_dv_of
from pp_islanded.newton.unknowns import NewtonState, Unknowns

#: The explicit (dense) inverse of J0 up to this many unknowns, SuperLU above.
DENSE_MAX = 400
#: Chord iterations per chunk and Jacobian refreshes within them.
MAX_ITERATION = 40
MAX_REFRESH = 4
#: Rounds of re-solving the steps whose held slots the limit rule moves (active sets).
MAX_ROUNDS = 3
#: Factorised Jacobians kept (one per active set of the held slots met).
MAX_PATTERNS = 16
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


class BlockSolver:
    """Solves chunks of steps of a :class:`~pp_islanded.batch.solver.StepSolver`'s net.

    Use :meth:`create`; ``counts`` holds the steps solved by the block (``"block"``) and
    the chord iterations / Jacobian factorisations it took.
    """

    def __init__(self, bm: BlockModel, start: dict, target_mva: float, numba: bool):
        self.bm = bm
        self.out = BlockColumns(bm)
        self.model = model = bm.model
        vm0 = np.asarray(start["vm"], float)
        f0 = np.asarray(start["f_island"], float)
        # the rounding floor of the mismatch: eps x the largest sum of |Y_ij| |V_i| |V_j|
        y_abs = abs(model.ybus(f0)).sum(axis=1).max()
        floor = ROUNDING * np.finfo(float).eps * float(y_abs) * float(np.max(vm0)) ** 2
        self.target = max(TIGHTER * target_mva / bm.base, floor)
        self.numba = numba
        self.chunk = chunk_steps(bm.nb, bm.nbr)
        self.slots = Unknowns(model)
        self.iso, self.vfix = model.units.iso, model.units.vfix
        self.counts = {"block": 0, "iterations": 0, "factorisations": 0}
        self._lus: dict[bytes, tuple] = {}
        # the reference step settled in the block: its held P, Q and signals, its pattern
        ref = _reference(bm)
        x1, pat = self._reference_state(ref, vm0, np.asarray(start["va"], float), f0)
        self.x0, self.pat0 = x1, pat
        x0, ok, which, pats = self._solve_patterns(x1, ref, pat)
        if not ok[0]:
            raise RuntimeError("the reference step does not settle on the block path")
        self.x0, self.pat0 = x0, pats[which[0]]

    def _reference_state(self, ref: Chunk, vm, va, f) -> tuple[NewtonState, Pattern]:
        """The one-step iterate of the reference solution (vm, va, f) and its pattern: the
        limit rule there at the secondary signals of the lossless balance (as the single
        solve's start), an isochronous unit holding where f is its f_ref, a
        voltage-holding unit where |V| is its vm_ref (the held slots' exact values)."""
        model, units = self.model, self.model.units
        sig = np.zeros(model.n_island)
        if model.secondary.any:
            sig = model.secondary.signal(model.secondary_balance(model.lossless_demand())[0])
        shifted = model.with_secondary_signal(sig)
        rule = shifted.limit_droop(*shifted.droop_pq(vm, f))
        p_state = np.where(self.iso & (f[units.island] == units.f_ref), 0, rule.p_state)
        q_state = np.where(self.vfix & (vm[units.bus] == units.vm_ref), 0, rule.q_state)
        pat = Pattern.of(p_state, q_state, model.secondary_holding(p_state), self.iso, self.vfix)
        nd = len(units.bus)
        one = NewtonState(
            model=model,
            vm=vm[:, None].copy(),
            va=va[:, None].copy(),
            f=f[:, None].copy(),
            p_fix=np.full((nd, 1), np.nan),
            q_fix=np.full((nd, 1), np.nan),
            p_state=pat.p_state,
            q_state=pat.q_state,
            pv_state=np.zeros(0, dtype=np.int8),
            q_gen=np.zeros((model.n_bus, 1)),  # the gens' Q and the slacks' P: settled
            p_slack=np.zeros((len(model.topology.slack_bus), 1)),
            sig=sig[:, None].copy(),
            hold_isl=np.zeros(0, dtype=bool),
            hold_bus=np.zeros(0, dtype=bool),
            sec_hold=np.zeros(0, dtype=bool),
            gen_bus_held=np.zeros(0, dtype=bool),
        )
        st = iterate_of(self.bm.steps_model(ref), one, pat, 1)
        self.slots.hold(st, units.p_ref, units.q_ref)
        return st, pat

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
        features = unsupported(entry.model, solver.options)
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
    def _factorise(self, pat: Pattern, one: NewtonState, ch: Chunk) -> None:
        """Take the Newton Jacobian of the slot map in the active set ``pat`` at the first
        step of the iterate ``one`` (set-points of ``ch``) and factorise it."""
        model = self.model.with_set_points(
            p_ref=ch.p_ref[:, 0], q_ref=ch.q_ref[:, 0], f_ref=ch.f_ref[:, 0], vm_ref=ch.vm_ref[:, 0]
        )
        sig = one.sig[:, 0].copy()
        if model.secondary.any:
            model = model.with_secondary_signal(sig)
        nb, ni = model.n_bus, model.n_island
        state = NewtonState(
            model=model,
            vm=one.vm[:, 0].copy(),
            va=one.va[:, 0].copy(),
            f=one.f[:, 0].copy(),
            p_fix=one.p_fix[:, 0].copy(),
            q_fix=one.q_fix[:, 0].copy(),
            p_state=pat.p_state.copy(),
            q_state=pat.q_state.copy(),
            pv_state=np.zeros(len(model.topology.pv_bus), dtype=np.int8),
            q_gen=one.q_gen[:, 0].copy(),
            p_slack=one.p_slack[:, 0].copy(),
            sig=sig,
            hold_isl=np.zeros(ni, dtype=bool),
            hold_bus=np.zeros(nb, dtype=bool),
            sec_hold=np.zeros(ni, dtype=bool),
            gen_bus_held=np.zeros(nb, dtype=bool),
        )
        self.slots.hold(state, model.units.p_ref, model.units.q_ref)
        Ybus, dY = model.ybus_and_derivative(state.f)
        inj = model.droop_injection(
            state.vm, state.f, state.p_state, state.q_state, state.p_fix, state.q_fix
        )
        J = self.slots.jacobian(state, state.voltage, Ybus, dY, inj, dsbus_dv_of(self.numba))
        if len(self._lus) >= MAX_PATTERNS and pat.key not in self._lus:
            self._lus = {k: v for k, v in self._lus.items() if k == self.pat0.key}
        if J.shape[0] <= DENSE_MAX:  # small: the explicit inverse, one matrix product
            self._lus[pat.key] = ("dense", scipy.linalg.inv(J.toarray(), check_finite=True))
        else:
            self._lus[pat.key] = ("sparse", splu(J.tocsc()))
        self.counts["factorisations"] += 1

    def _step(self, pat: Pattern, rhs: np.ndarray) -> np.ndarray:
        kind, lu = self._lus[pat.key]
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
        st = iterate_of(bm.steps_model(ch), self.x0, self.pat0, S)
        self.slots.hold(st, st.model.units.p_ref, st.model.units.q_ref)  # per-step f_ref ...
        sol, ok, which, pats = self._solve_patterns(st, ch, self.pat0)
        # each step's held unknowns and the states of its final active set
        p_kept = np.stack([np.where(self.iso, p.p_state, 0) for p in pats], axis=1)
        q_kept = np.stack([np.where(self.vfix, p.q_state, 0) for p in pats], axis=1)
        chs = replace(
            ch,
            p_fix=sol.p_fix,
            q_fix=sol.q_fix,
            sig=sol.sig,
            p_state=p_kept[:, which].astype(np.int8),
            q_state=q_kept[:, which].astype(np.int8),
        )
        ok &= ~bm.lossless_infeasible(ch)
        ok &= np.all(sol.f > 0.2 * bm.f_nom, axis=0) & np.all(sol.vm > 0, axis=0)
        if bm.limited and ok.any():
            _, _, at_p = bm.droop(sol.vm[:, ok], sol.f[:, ok], chs.take(ok))
            sat = bm.saturated(at_p)
            ok[np.flatnonzero(ok)[sat]] = False
        cols = np.flatnonzero(ok)
        vm, va, f = sol.vm, sol.va, sol.f
        taken = [v[cols] for v in values]
        got = self.out.results(vm[:, cols], va[:, cols], f[:, cols], chs.take(cols), taken)
        out = []
        for g in got:
            full = np.full((S, g.shape[1]), np.nan)
            full[cols] = g
            out.append(full)
        self.counts["block"] += len(cols)
        return out, ok

    def _solve_patterns(self, st: NewtonState, ch: Chunk, pat: Pattern) -> tuple:
        """Solve the iterate ``st`` (the steps of ``ch``) in the active set ``pat``; steps
        whose held slots the limit rule then moves (:meth:`BlockModel.moved`: an
        isochronous unit past a P limit, one back from it, a secondary island whose
        participants all reach their limits) are solved again in their new active set,
        grouped by it, at most :data:`MAX_ROUNDS` times; those still moving are not ok.

        Returns:
            (solution, ok, which, patterns): the solved iterate, the steps solved, the
            position in ``patterns`` of each step's final active set.
        """
        S = st.vm.shape[1]
        sol = take(st, slice(None))
        ok = np.zeros(S, dtype=bool)
        which = np.zeros(S, dtype=np.int64)
        pats = [pat]
        todo = [(np.arange(S), st, 0)]
        for _ in range(MAX_ROUNDS):
            nxt = []
            for cols, st_g, i in todo:
                ch_g = ch.take(cols)
                out, ok_g = self._iterate(st_g, ch_g, pats[i])
                store(sol, cols, out)
                which[cols] = i
                chh = held(ch_g, out, pats[i], self.iso, self.vfix)
                moved, new, holding = self.bm.moved(out.vm, out.f, chh, pats[i].sec_hold)
                ok[cols] = ok_g & ~moved
                # a step that did not converge in its set may in the set its rule names
                # (secondary control holding f with every participant at a limit)
                finite = np.isfinite(out.vm).all(axis=0) & np.isfinite(out.f).all(axis=0)
                for new_pat, m in self._regroup(new, holding, moved & finite):
                    pats.append(new_pat)
                    nxt.append((cols[m], self._rehold(out, ch_g, chh, new_pat, m), len(pats) - 1))
            todo = nxt
            if not todo:
                break
        return sol, ok, which, pats

    def _regroup(self, new, holding: np.ndarray, moved: np.ndarray):
        """The moved steps grouped by their next active set: (pattern, step mask) pairs."""
        groups: dict[bytes, tuple] = {}
        for j in np.flatnonzero(moved):
            pat = Pattern.of(
                new.p_state[:, j], new.q_state[:, j], holding[:, j], self.iso, self.vfix
            )
            if pat.key not in groups:
                groups[pat.key] = (pat, np.zeros(len(moved), dtype=bool))
            groups[pat.key][1][j] = True
        return list(groups.values())

    def _rehold(self, out: NewtonState, ch: Chunk, chh: Chunk, pat: Pattern, m) -> NewtonState:
        """The steps ``m`` of the solved iterate ``out`` in the active set ``pat``: the
        slots it holds take their unknowns (a newly held P / Q from the units' present
        injection; :meth:`Unknowns.hold`)."""
        p_now, q_now, _ = self.bm.droop(out.vm, out.f, chh)
        sub = take(out, m)
        sub.model = self.bm.steps_model(ch.take(m))
        sub.p_state, sub.q_state = pat.p_state.copy(), pat.q_state.copy()
        sub.hold_isl, sub.hold_bus = sub.hold_isl.copy(), sub.hold_bus.copy()
        sub.sec_hold, sub.gen_bus_held = sub.sec_hold.copy(), sub.gen_bus_held.copy()
        self.slots.hold(sub, p_now[:, m], q_now[:, m])
        return sub

    def _refresh(self, cur: NewtonState, cha: Chunk, pat: Pattern, mis, prev, keep) -> bool:
        """Refactorise J0 at the median of the going-on steps far from done where one of
        them contracted slower than :data:`SLOW_RATE`; whether it did."""
        big = keep & (mis > 100 * self.target)
        if not big.any() or np.max(mis[big] / prev[big]) <= SLOW_RATE:
            return False
        cand = np.flatnonzero(big)
        k = np.array([int(cand[np.argsort(mis[cand])[len(cand) // 2]])])
        self._factorise(pat, take(cur, k), cha.take(k))
        return True

    def _chord_step(self, st: NewtonState, F: np.ndarray, pat: Pattern) -> np.ndarray:
        """x <- x - J0^-1 F on the slots' unknowns in place (columns of F that are 0
        stay); the steps that left the modelled range (|V| or f <= 0: |V| set NaN)."""
        self.slots.apply(st, self._step(pat, -np.concatenate([F.real, F.imag])))
        bad = (st.vm <= 0).any(axis=0) | (st.f <= 0).any(axis=0)
        if bad.any():
            st.vm[:, bad] = np.nan
        return bad

    def _iterate(self, st: NewtonState, ch: Chunk, pat: Pattern) -> tuple[NewtonState, np.ndarray]:
        """Chord Newton on all steps of the iterate ``st`` (of the chunk ``ch``) in the
        active set ``pat``; (solved iterate, converged)."""
        bm = self.bm
        S = st.vm.shape[1]
        if pat.key not in self._lus:
            self._factorise(pat, take(st, [0]), ch.take([0]))
        out = take(st, slice(None))
        cur = take(st, slice(None))
        ok = np.zeros(S, dtype=bool)
        act = np.arange(S)
        cha = ch
        prev = None
        refresh = 0
        for it in range(MAX_ITERATION + 1):
            F = bm.residual(cur.vm, cur.va, cur.f, held(cha, cur, pat, self.iso, self.vfix))[0]
            if self.slots.has_gens:  # ext_grids and PV gens: their P, Q are slot unknowns
                F = F - self.slots.s_gen(cur)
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
                refresh += self._refresh(cur, cha, pat, mis, prev, keep)
            # the converged steps take this step too: from their mismatch it settles the
            # modes the mismatch barely shows (the units' Q sharing), so chunks of other
            # composition (Dask) agree with the serial run to rounding
            conv &= ~self._chord_step(cur, np.where(keep | conv, F, 0.0), pat)
            if stop.any():
                store(out, act[stop], cur, stop)
                ok[act[stop]] = conv[stop]
                act = act[keep]
                cur, cha, mis = take(cur, keep), cha.take(keep), mis[keep]
            if not len(act):
                break
            prev = mis
            self.counts["iterations"] += 1
        return out, ok


def _reference(bm: BlockModel) -> Chunk:
    """The set-points of the reference model as a one-step chunk."""
    u = bm.u
    col = [a[:, None] for a in (u.p_ref, u.q_ref, u.f_ref, u.vm_ref)]
    s_i, s_z = (bm.s0[1], bm.s0[2]) if bm.zip else (None, None)
    return Chunk(bm.s0[0], s_i, s_z, *col)
