"""pp_islanded: islanded (droop-controlled) AC microgrid power flow for pandapower.

import pp_islanded as ppi
net = ppi.networks.cigre_lv_residential_island()
ppi.runpp_droop(net)
net.res_island.f_hz, net.res_droop, net.res_bus
"""

from importlib import metadata as _metadata

import pandas as pd
from pandapower.auxiliary import pandapowerNet

from pp_islanded import networks, plotting
from pp_islanded.batch import profiles_from_controllers, run_batch
from pp_islanded.convert import convert_to_droop, revert_droop
from pp_islanded.create import (
    create_droop,
    create_droop_from_limits,
    create_droops,
    create_load_dependencies,
    create_load_dependency,
    droop_gains_from_limits,
)
from pp_islanded.diagnostic import diagnostic
from pp_islanded.exceptions import (
    DroopInputError,
    ImpossibleFrequencyError,
    IslandedNotConverged,
    IslandInfeasible,
    NetInUseError,
)
from pp_islanded.run import build_model, default_options, runpp_droop
from pp_islanded.safe_load import NetFileError, UnsafeFileError, load_net

try:
    __version__ = _metadata.version("pp_islanded")
except _metadata.PackageNotFoundError:  # pragma: no cover - run from a source tree
    __version__ = "0+unknown"


def convergence_history(net: pandapowerNet) -> pd.DataFrame:
    """The iteration history of the last :func:`runpp_droop` call (``net.res_droop_history``).

    One row per Newton iteration (``newton``) or per inner power flow (``nested``); columns
    ``f_hz_<island>``, ``p_mw_<droop index>``, ``q_mvar_<droop index>``,
    ``max_mismatch_mva``; for ``newton`` the active-set pass of the droop limits
    (``limit_pass``), for ``nested`` the loop and the slack's voltage and power.
    """
    return net["res_droop_history"]


__all__ = [
    "DroopInputError",
    "ImpossibleFrequencyError",
    "IslandInfeasible",
    "IslandedNotConverged",
    "NetInUseError",
    "NetFileError",
    "UnsafeFileError",
    "build_model",
    "convergence_history",
    "convert_to_droop",
    "create_droop",
    "create_droop_from_limits",
    "create_droops",
    "create_load_dependencies",
    "create_load_dependency",
    "default_options",
    "diagnostic",
    "droop_gains_from_limits",
    "load_net",
    "networks",
    "plotting",
    "profiles_from_controllers",
    "revert_droop",
    "run_batch",
    "runpp_droop",
]
