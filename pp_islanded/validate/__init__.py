"""Input validation: the one place that checks the droop table, the net and the options.

Everything downstream trusts what passes here. Each failure raises
:class:`~pp_islanded.exceptions.DroopInputError` naming the table, row and column. The
checks that need the island partition (:mod:`pp_islanded.validate.islands`) are called by
the model's builders, before any solve.
"""

from pp_islanded.validate.droop import F_REF_BAND, NUMERIC_DROOP_COLUMNS, VM_REF_BAND
from pp_islanded.validate.elements import validate_elements
from pp_islanded.validate.islands import (
    check_isochronous_units,
    check_lossless_frequency,
    check_participation,
    check_secondary_targets,
    check_voltage_holding,
)
from pp_islanded.validate.net import (
    validate_droop_rows,
    validate_load_dependency_table,
    validate_net,
    validation_refusals,
)
from pp_islanded.validate.options import (
    ALGORITHMS,
    INITS,
    LOAD_Z_MODELS,
    SECONDARY_MODES,
    TRAFO_MODELS,
    secondary_targets,
    validate_options,
)

__all__ = [
    "ALGORITHMS",
    "F_REF_BAND",
    "INITS",
    "LOAD_Z_MODELS",
    "NUMERIC_DROOP_COLUMNS",
    "SECONDARY_MODES",
    "TRAFO_MODELS",
    "VM_REF_BAND",
    "check_isochronous_units",
    "check_lossless_frequency",
    "check_participation",
    "check_secondary_targets",
    "check_voltage_holding",
    "secondary_targets",
    "validate_droop_rows",
    "validate_load_dependency_table",
    "validate_net",
    "validate_elements",
    "validate_options",
    "validation_refusals",
]
