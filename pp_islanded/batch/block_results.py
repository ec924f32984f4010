"""The logged result columns of the block path: the one result writer on a chunk of steps.

:class:`BlockColumns` turns the states of a chunk of solved steps of a
:class:`~pp_islanded.batch.block_model.BlockModel` (|V|, angle, f with a trailing step
axis) into the writer's solved state (:class:`~pp_islanded.results.writer.Steps`: the
result ppc's rows, the branch flows and the units' powers from the block's residual, the
terminal powers of :func:`~pp_islanded.virtual_impedance.terminal_power`, the steps' element
inputs from the profiles), lets the recycle path's writer
(:class:`~pp_islanded.results.writer.FastWriter`) compute the logged tables only, and maps
their rows to the logged columns (steps x columns, as
:meth:`~pp_islanded.batch.fast.FastPath.extract`).
"""

from __future__ import annotations

import numpy as np
from pandapower.pypower.idx_brch import PF, PT, QF, QT
from pandapower.pypower.idx_bus import VA, VM
from pandapower.pypower.idx_gen import PG, QG
from pandapower.results_bus import _set_buses_out_of_service

from pp_islanded.batch.block_model import PQ_SIGN, BlockModel, Chunk
from pp_islanded.results.solved import split_gen_injection
from pp_islanded.results.steps import Steps, tables_for
from pp_islanded.virtual_impedance import terminal_power


def _indices(mask_or_rows) -> np.ndarray:
    """Positions of a boolean mask, or the positions themselves."""
    a = np.asarray(mask_or_rows)
    return np.flatnonzero(a) if a.dtype == bool else a.astype(np.int64)


class BlockColumns:
    """The logged columns of the step solver's :class:`~pp_islanded.batch.fast.FastPath`
    for chunks of the block model ``bm`` (its writer, its column rows)."""

    def __init__(self, bm: BlockModel):
        self.bm = bm
        self.fast = fast = bm.fast
        model = bm.model
        internal = model.ppci["internal"]
        self.gen_is = _indices(internal.get("gen_is", []))  # the ppc rows of the ppci gens
        self.branch_is = _indices(internal["branch_is"])
        ppc = {"bus": model.ppc["bus"].copy()}
        _set_buses_out_of_service(ppc)  # as the single solve's result ppc
        # the result ppc's rows outside the ppci keep the model's values (pandapower's
        # _copy_results_ppci_to_ppc): fixed while the model's topology is
        self.bus_rest = ppc["bus"][bm.nb :, (VM, VA)].real
        self.branch = model.ppc["branch"][:, (PF, QF, PT, QT)].real
        self.gen = model.ppc["gen"][:, (PG, QG)].real
        self.want = fast.want
        net = fast.net
        # the element inputs the writer reads (where it computes their tables), the
        # profiled rows replaced per step
        need = tables_for(self.want)
        self.inputs = {
            table: {
                c: net[table][c].to_numpy(np.float64).copy() for c in ("p_mw", "q_mvar", "scaling")
            }
            for table in {t.table for t in bm.targets if t.table in PQ_SIGN}
            if f"res_{table}" in need
        }

    def _inputs(self, values: list[np.ndarray]) -> dict:
        """Each profiled element table's p_mw, q_mvar, scaling per step (rows x S)."""
        S = values[0].shape[0] if values else 0
        out = {
            table: {c: np.repeat(v[:, None], S, axis=1) for c, v in cols.items()}
            for table, cols in self.inputs.items()
        }
        for t, v in zip(self.bm.targets, values, strict=True):
            if t.table in out:
                out[t.table][t.column][t.rows] = v.T
        return out

    def steps(
        self, vm: np.ndarray, va: np.ndarray, f: np.ndarray, ch: Chunk, values: list[np.ndarray]
    ) -> Steps:
        """The writer's solved state of the chunk's steps (``vm``, ``va`` [rad]: n_bus x S,
        ``f``: n_island x S; ``values``: the steps' profile values, S x elements each)."""
        bm = self.bm
        model, base, nb = bm.model, bm.base, bm.nb
        S = vm.shape[1]
        s_res, p, q, _, (s_f, s_t) = bm.residual(vm, va, f, ch, flows=True)
        states = bm.unit_states(vm, f, ch)[3]  # the units' limit states
        V = vm * np.exp(1j * va)
        bus = np.empty((2, len(self.bus_rest) + nb, S))
        if np.abs(va).max(initial=0.0) > np.pi:  # angles as np.angle(V): within +-180 deg
            va = np.angle(V)
        bus[0, :nb], bus[1, :nb] = vm, np.rad2deg(va)
        bus[:, nb:] = self.bus_rest.T[:, :, None]
        branch = np.empty((4, len(self.branch), S))
        if len(self.branch_is) < len(self.branch):  # out of service: the model's values
            branch[:] = self.branch.T[:, :, None]
        for k, s in enumerate((s_f.real, s_f.imag, s_t.real, s_t.imag)):
            branch[k, self.branch_is] = s * base
        gen = np.repeat(self.gen.T[:, :, None], S, axis=2)
        s_grid = np.zeros((model.n_island, S), dtype=complex)
        if len(self.gen_is):  # what balances each bus beside the loads and units: the gens'
            s_grid = self._gens(s_res, gen)
        p_t, q_t = terminal_power(model, None, None, p, q, s_to=s_t)
        return Steps(
            model=model,
            V=V,
            f=f,
            vm=bus[0],
            va=bus[1],
            pf=branch[0],
            qf=branch[1],
            pt=branch[2],
            qt=branch[3],
            pg=gen[0],
            qg=gen[1],
            s_from=s_f,
            s_to=s_t,
            p_mw=p_t * base,
            q_mvar=q_t * base,
            p_int=p * base,
            q_int=q * base,
            p_state=states.p_state.astype(np.int8),
            q_state=states.q_state.astype(np.int8),
            p_grid=s_grid,
            inputs=self._inputs(values) if self.inputs else None,
            dep_p0=ch.dep_p0,
            dep_q0=ch.dep_q0,
            rl_z=ch.rl_z,
        )

    def _gens(self, s_res: np.ndarray, gen: np.ndarray) -> np.ndarray:
        """The ext_grids' and gens' PG, QG [MW, MVAr] of each step into ``gen`` (2 x ppc
        gens x S) from their injection ``s_res`` [pu] (ppci buses x S), split per step as
        the single solve splits it (:func:`~pp_islanded.results.split_gen_injection`);
        returns the slack elements' P + jQ [MVA] per island and step."""
        model = self.bm.model
        out = np.empty((model.n_island, s_res.shape[1]), dtype=complex)
        for s in range(s_res.shape[1]):
            g = model.ppci["gen"].copy()
            out[:, s] = split_gen_injection(model, model.ppci, g, s_res[:, s])
            gen[0, self.gen_is, s] = g[:, PG].real
            gen[1, self.gen_is, s] = g[:, QG].real
        return out

    def results(
        self, vm: np.ndarray, va: np.ndarray, f: np.ndarray, ch: Chunk, values: list[np.ndarray]
    ) -> list[np.ndarray]:
        """The logged columns (steps x columns, as ``FastPath.extract``) of solved steps
        (``values``: their profile values, S x elements per target)."""
        fast = self.fast
        st = self.steps(vm, va, f, ch, values)
        return fast.logged(fast.writer.step_values(fast.net, st, self.want), vm.shape[1])
