"""The frequency-aware island model, shared by every algorithm, split by concern.

``topology`` (islands, references, slack and PV gens), ``network`` (Y(f), dY/df, branch
flows), ``loads`` (ZIP, dependent and series R-L loads), ``units`` (droop laws, the limit
rule), ``balance`` (the one clipped-sum solver), ``secondary`` (configuration),
``feasibility`` (fail-fast checks) and ``island`` (:class:`IslandModel`, their immutable
composition). The frequency law of reactances and susceptances is :func:`frequency_factor`,
used element by element by the nested algorithm too, so both see one model of the network.
"""

from pp_islanded.model.balance import balance_frequency, solve_clipped_sum
from pp_islanded.model.island import IslandModel, build_from_ppc
from pp_islanded.model.laws import frequency_factor, frequency_factor_derivative
from pp_islanded.model.loads import Loads
from pp_islanded.model.network import Branches, Network
from pp_islanded.model.secondary import Secondary
from pp_islanded.model.topology import Topology
from pp_islanded.model.units import DroopLimits, DroopState, Units

__all__ = [
    "Branches",
    "DroopLimits",
    "DroopState",
    "IslandModel",
    "Loads",
    "Network",
    "Secondary",
    "Topology",
    "Units",
    "balance_frequency",
    "build_from_ppc",
    "frequency_factor",
    "frequency_factor_derivative",
    "solve_clipped_sum",
]
