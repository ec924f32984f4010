"""IslandModel: the immutable composition of the parts, and its builder.

Built once per call from pandapower's own conversion (:mod:`pp_islanded.ppc.pd2ppc`):
:class:`Topology` (islands, references, slack and PV gens), :class:`Network` (Y(f), dY/df,
branch flows), :class:`Loads` (S, dS/d|V|, dS/df), :class:`Units` (droop laws and the
limit rule) and :class:`Secondary` (configuration). The model never changes once built:
everything a solve changes (active set, secondary signal, iterates) lives in the solver's
state, and a model with other set-points is a new model sharing the unchanged parts
(:meth:`IslandModel.with_set_points`, :meth:`IslandModel.with_secondary_signal`). The
methods below are the solvers' vocabulary; each delegates to the part that owns it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike
from pandapower.auxiliary import pandapowerNet
from pandapower.pypower.idx_bus import PD, QD
from scipy.sparse import csr_matrix

from pp_islanded.model import feasibility
from pp_islanded.model.balance import balance_frequency
from pp_islanded.model.frozen import freeze_array
from pp_islanded.model.loads import Loads, build_loads
from pp_islanded.model.network import Network, build_branches, build_network
from pp_islanded.model.secondary import Secondary, build_secondary
from pp_islanded.model.topology import Topology, build_topology
from pp_islanded.model.units import DroopState, Units, build_units
from pp_islanded.sparse import matvec
from pp_islanded.validate.islands import check_lossless_frequency
from pp_islanded.virtual_impedance import VirtualImpedances


@dataclass(frozen=True, eq=False)
class IslandModel:
    """Frequency-aware model of the energised islands of a net (ppci indexing, per unit).

    Attributes:
        net: the net it was built from (read only); ppc, ppci: pandapower's conversion
            (never written: result writing works on copies).
        base_mva [MVA], f_nom [Hz]: ``net.sn_mva`` as ppci's base, ``net.f_hz``.
        topology, network, loads, units, secondary: the parts (see the module docstring).
    """

    net: pandapowerNet
    ppc: dict
    ppci: dict
    base_mva: float
    f_nom: float
    topology: Topology
    network: Network
    loads: Loads
    units: Units
    secondary: Secondary

    # -- sizes
    @property
    def n_bus(self) -> int:
        """Number of ppci buses (internal buses of virtual impedances included)."""
        return self.topology.n_bus

    @property
    def n_island(self) -> int:
        """Number of energised islands."""
        return self.topology.n_island

    # -- new models with other set-points
    def with_set_points(self, **set_points: np.ndarray) -> IslandModel:
        """A new model with other droop set-points, sharing every unchanged part.

        Args:
            **set_points: any of ``p_ref``, ``q_ref`` [pu], ``f_ref`` [Hz], ``vm_ref`` [pu],
                one value per unit; ``p_ref`` also becomes the set-point secondary control
                shifts.

        Returns:
            The new :class:`IslandModel` (this one is unchanged).
        """
        unknown = set(set_points) - {"p_ref", "q_ref", "f_ref", "vm_ref"}
        if unknown:
            raise TypeError(f"unknown set-points {sorted(unknown)}")
        values = {k: np.array(v, dtype=float) for k, v in set_points.items()}
        secondary = self.secondary
        if "p_ref" in values:
            secondary = replace(secondary, p_ref0=np.array(values["p_ref"]))
        return replace(self, units=replace(self.units, **values), secondary=secondary)

    def with_injections(
        self,
        delta_mva: np.ndarray | None = None,
        *,
        net: pandapowerNet | None = None,
        load_z_model: str = "admittance",
        **set_points: np.ndarray,
    ) -> IslandModel:
        """A new model with other load/sgen/storage injections and droop set-points,
        sharing topology and network with this one (:mod:`pp_islanded.engine.cache`).

        Args:
            delta_mva: change of the consumption per ppc bus [MW + j Mvar, load sign]
                (pandapower's PD + j QD) since this model was built (None: no change).
            net: the net whose ``load`` table (p_mw, q_mvar, scaling) the ZIP and dependent
                load shares are rebuilt from (with ``delta_mva``; same topology).
            load_z_model: "admittance" or "series_rl", as in the build.
            **set_points: as :meth:`with_set_points`.

        Returns:
            The new :class:`IslandModel` (this one is unchanged).

        Raises:
            DroopInputError: the set-points leave no lossless frequency (as the build).
        """
        model = self.with_set_points(**set_points) if set_points else self
        if delta_mva is not None and net is not None:
            ppc, ppci = dict(self.ppc), dict(self.ppci)
            ppc["bus"] = self.ppc["bus"].copy()
            ppc["bus"][:, PD] += delta_mva.real
            ppc["bus"][:, QD] += delta_mva.imag
            nb = self.ppci["bus"].shape[0]
            ppci["bus"] = self.ppci["bus"].copy()
            ppci["bus"][:, PD] += delta_mva.real[:nb]
            ppci["bus"][:, QD] += delta_mva.imag[:nb]
            loads = build_loads(net, ppci, self.topology.bus_island, load_z_model)
            model = replace(model, ppc=ppc, ppci=ppci, loads=loads)
        if set_points or delta_mva is not None:
            f_lossless = model.lossless_balance[1]
            units = model.units
            check_lossless_frequency(units.index, units.island, f_lossless, ~model.secondary.island)
        return model

    def with_secondary_signal(self, s_island: np.ndarray) -> IslandModel:
        """A new model whose units' p_ref is shifted by the secondary signals ``s_island``
        [pu per island, 0 outside secondary islands]: p_ref0_d + alpha_d s_k."""
        p_ref = self.secondary.shifted_p_ref(self.units, s_island)
        return replace(self, units=replace(self.units, p_ref=p_ref))

    # -- network
    def ybus(self, f_island: ArrayLike) -> csr_matrix:
        """Y_bus at the island frequencies ``f_island`` [Hz] (csr, pu)."""
        return self.network.ybus(f_island)

    def ybus_and_derivative(self, f_island: ArrayLike) -> tuple[csr_matrix, csr_matrix]:
        """Y_bus(f) and dY_bus/df [pu/Hz] (island k's block with respect to f_k)."""
        return self.network.ybus_and_derivative(f_island)

    def branch_admittances(self, f_island: ArrayLike, derivative: bool = False) -> tuple:
        """Branch admittance vectors (Yff, Yft, Ytf, Ytt) [pu] (and d/df [pu/Hz])."""
        return self.network.branch_admittances(f_island, derivative)

    def branch_flows(self, V: np.ndarray, f_island: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Complex power [pu] entering each branch at its from and to end."""
        return self.network.branch_flows(V, f_island)

    def ppci_to_pp_bus(self) -> np.ndarray:
        """The (first) pandapower bus of each ppci bus (-1: internal buses)."""
        return self.topology.ppci_to_pp_bus()

    # -- injections
    def load_injection(self, vm: np.ndarray, f_island: ArrayLike | None = None) -> np.ndarray:
        """Injection of the loads per bus [pu, generator sign] at ``vm`` [pu], ``f_island``
        [Hz] (None: f_nom)."""
        return self.loads.injection(vm, f_island)

    def bus_residual(
        self,
        V: np.ndarray,
        f_island: ArrayLike,
        p_d: np.ndarray,
        q_d: np.ndarray,
        Ybus: csr_matrix | None = None,
        s_other: np.ndarray | None = None,
    ) -> np.ndarray:
        """Bus mismatch [pu]: F = V conj(Y_bus(f) V) - (S_load(|V|, f) + C (p_d + j q_d) +
        s_other), with the droop units injecting ``p_d + j q_d`` [pu] and ``s_other`` [pu
        per bus] further injections (ext_grids, gens; None: none). ``Ybus``: Y_bus(f) when
        known."""
        if Ybus is None:
            Ybus = self.ybus(f_island)
        s_spec = self.load_injection(np.abs(V), f_island) + matvec(self.units.C, p_d + 1j * q_d)
        if s_other is not None:
            s_spec = s_spec + s_other
        return V * np.conj(matvec(Ybus, V)) - s_spec

    def mismatch(
        self,
        V: np.ndarray,
        f_island: ArrayLike,
        Ybus: csr_matrix | None = None,
        p_state: np.ndarray | None = None,
        q_state: np.ndarray | None = None,
        p_fix: np.ndarray | None = None,
        q_fix: np.ndarray | None = None,
        s_gen: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Complex bus mismatch F [pu] and the droop units' (P, Q) [pu] at (V, f): the
        residual every solver drives to zero.

        The units inject per the active set ``p_state``, ``q_state``; None: the limit rule
        at (V, f) (:meth:`limit_droop`). ``p_fix``, ``q_fix`` [pu]: the P of isochronous and
        the Q of voltage-holding units (NaN where not holding). ``s_gen`` [pu, per bus]:
        the injection of ext_grids and gens (None: none).
        """
        p_d, q_d = self.droop_injection(np.abs(V), f_island, p_state, q_state, p_fix, q_fix)[:2]
        return self.bus_residual(V, f_island, p_d, q_d, Ybus, s_gen), p_d, q_d

    # -- droop units
    def droop_pq(
        self,
        vm: np.ndarray,
        f_island: ArrayLike,
        p_fix: np.ndarray | None = None,
        q_fix: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """P and Q [pu] of each unit from its droop laws (:meth:`Units.droop_pq`)."""
        return self.units.droop_pq(vm, f_island, p_fix, q_fix)

    def limit_droop(
        self,
        p_law: np.ndarray,
        q_law: np.ndarray,
        p_state: np.ndarray | None = None,
        q_state: np.ndarray | None = None,
        tol: float = 0.0,
    ) -> DroopState:
        """The limit rule of the droop units (:meth:`Units.limit_droop`)."""
        return self.units.limit_droop(p_law, q_law, p_state, q_state, tol)

    def droop_injection(
        self,
        vm: np.ndarray,
        f_island: ArrayLike,
        p_state: np.ndarray | None = None,
        q_state: np.ndarray | None = None,
        p_fix: np.ndarray | None = None,
        q_fix: np.ndarray | None = None,
    ) -> tuple[np.ndarray, ...]:
        """P, Q [pu] for a fixed active set and their derivatives
        (:meth:`Units.droop_injection`)."""
        return self.units.droop_injection(vm, f_island, p_state, q_state, p_fix, q_fix)

    # -- balances
    def lossless_demand(self) -> np.ndarray:
        """Active power demand [pu] on the droop units of each island without losses: the
        loads at 1 pu minus the fixed P of the PV gens."""
        top = self.topology
        s = self.load_injection(np.ones(self.n_bus))
        demand = -np.bincount(top.bus_island, weights=s.real, minlength=self.n_island)
        if len(top.pv_bus):  # the PV gens' fixed P covers part of it
            demand -= np.bincount(top.pv_island, weights=top.pv_p, minlength=self.n_island)
        return demand

    @cached_property
    def lossless_balance(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(demand, f [Hz], shortfall, p_fix) [pu] of the lossless balance:
        :meth:`lossless_demand` and :meth:`balance_frequency` of it with the isochronous
        units' P. Worked out once (the model never changes); the arrays are read-only."""
        demand = self.lossless_demand()
        out = (demand, *self.balance_frequency(demand, return_p_fix=True))
        return tuple(freeze_array(a) for a in out)

    def balance_frequency(self, p_demand: np.ndarray, return_p_fix: bool = False) -> tuple:
        """Island frequencies [Hz] at which the limited units supply ``p_demand`` [pu]:
        (f, shortfall [pu]) and with ``return_p_fix`` the isochronous units' P
        (:func:`pp_islanded.model.balance.balance_frequency`)."""
        f, shortfall, p_fix = balance_frequency(
            self.units, self.topology.grid, self.f_nom, p_demand
        )
        return (f, shortfall, p_fix) if return_p_fix else (f, shortfall)

    def secondary_balance(self, p_demand: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signals s_k [pu] and restorable per island (:meth:`Secondary.balance`)."""
        return self.secondary.balance(self.units, p_demand)

    def secondary_holding(self, p_state: np.ndarray) -> np.ndarray:
        """Islands whose f is held at the secondary target (:meth:`Secondary.holding`)."""
        return self.secondary.holding(self.units, p_state)

    def secondary_unit_shift(self, p: np.ndarray, f_island: np.ndarray) -> np.ndarray:
        """Each unit's secondary shift [pu] (:meth:`Secondary.unit_shift`)."""
        return self.secondary.unit_shift(self.units, p, f_island)

    # -- feasibility
    def check_lossless_balance(self, algorithm: str) -> None:
        """Raise ``IslandInfeasible`` where the lossless demand lies beyond the limits."""
        feasibility.check_lossless_balance(self, algorithm)

    def check_saturation(
        self,
        p_state: np.ndarray,
        p: np.ndarray,
        *,
        algorithm: str,
        iterations: int,
        f_hz: ArrayLike,
    ) -> None:
        """Raise ``IslandInfeasible`` where every unit of an island sits at a P limit."""
        feasibility.check_saturation(
            self, p_state, p, algorithm=algorithm, iterations=iterations, f_hz=f_hz
        )

    def q_saturation_note(self, q_state: np.ndarray, q: np.ndarray) -> str:
        """A sentence for a failure message where an island's units all sit at a Q limit."""
        return feasibility.q_saturation_note(self, q_state, q)


def build_from_ppc(
    net: pandapowerNet,
    ppc: dict,
    ppci: dict,
    droop: pd.DataFrame,
    trafo_model: str,
    load_z_model: str = "admittance",
    virtual: VirtualImpedances | None = None,
    f_target: np.ndarray | Callable[[int], np.ndarray] | None = None,
    participation: np.ndarray | None = None,
) -> IslandModel:
    """Build the :class:`IslandModel` from pandapower's conversion of ``net``.

    Args:
        net, ppc, ppci: the converted net (:func:`pp_islanded.ppc.pd2ppc.pd2ppc_islanded`).
        droop: the validated in-service droop rows.
        trafo_model: "t" or "pi"; load_z_model: "admittance" or "series_rl".
        virtual: the units' virtual impedances (None: none).
        f_target: secondary control's target [Hz] per island, or a function of the number
            of islands that returns it (None: off).
        participation: secondary participation per unit (None: NaN, 1/mp).

    Raises:
        DroopInputError: the checks of :mod:`pp_islanded.validate.islands`.
    """
    base = float(ppci["baseMVA"])
    br = build_branches(net, ppc, ppci, trafo_model)
    lookup = np.array(net["_pd2ppc_lookups"]["bus"])
    term_bus = lookup[droop.bus.values.astype(np.int64)]
    topology = build_topology(net, ppci, br.f_bus, br.t_bus, term_bus)
    units = build_units(droop, lookup, topology, base, virtual)
    if callable(f_target):
        f_target = f_target(topology.n_island)
    model = IslandModel(
        net=net,
        ppc=ppc,
        ppci=ppci,
        base_mva=base,
        f_nom=float(net.f_hz),
        topology=topology,
        network=build_network(net, ppc, ppci, trafo_model, topology.bus_island, br),
        loads=build_loads(net, ppci, topology.bus_island, load_z_model),
        units=units,
        secondary=build_secondary(units, topology.grid, base, f_target, participation),
    )
    check_lossless_frequency(
        units.index, units.island, model.lossless_balance[1], ~model.secondary.island
    )
    return model
