"""A converged result that no power system runs at: one ``UserWarning`` after the solve.

An island frequency more than :data:`F_BAND_PERCENT` % away from ``net.f_hz`` or a bus
voltage outside :data:`VM_BAND_PU` converges as well as any other state, but is almost
always a mistake: droop gains in the wrong unit (Hz/kW for Hz/MW, percent for a fraction)
or load far beyond the units' ratings. ``runpp_droop(check_plausibility=False)`` turns the
check off.
"""

from __future__ import annotations

import warnings

import numpy as np

#: Plausible island frequencies: within +-F_BAND_PERCENT % of net.f_hz.
F_BAND_PERCENT = 5.0
#: Plausible bus voltages [pu].
VM_BAND_PU = (0.85, 1.15)
_SHOW = 10  # buses named in the message


def implausibilities(net) -> list[str]:
    """The implausible parts of a solved net's results (``res_island``, ``res_bus``), one
    sentence each (empty: all plausible)."""
    found = []
    f_nom = float(net.f_hz)
    isl = net.get("res_island")
    if isl is not None and len(isl):
        f = isl.f_hz.values.astype(float)
        dev = (f - f_nom) / f_nom * 100.0
        for k in isl.index[np.abs(dev) > F_BAND_PERCENT]:
            d = dev[isl.index.get_loc(k)]
            found.append(
                f"island {int(k)} runs at f = {isl.f_hz.at[k]:.4g} Hz, {d:+.1f} % off net.f_hz "
                f"= {f_nom:g} Hz (plausible: +-{F_BAND_PERCENT:g} %); likely cause: droop gains "
                "in the wrong unit (mp_hz_per_mw is Hz per MW, not per kW or in percent) or "
                f"the island's load ({isl.p_load_mw.at[k]:.4g} MW) far from its units' set-points"
            )
    vm = net.res_bus.vm_pu
    lo, hi = VM_BAND_PU
    low = vm.index[(vm.values < lo)]
    high = vm.index[(vm.values > hi)]
    for buses, side, cause in (
        (
            low,
            "below",
            "overload (load beyond what the units and feeders carry) or "
            "nq_pu_per_mvar in the wrong unit",
        ),
        (
            high,
            "above",
            "vm_ref_pu or nq_pu_per_mvar in the wrong unit, or a large capacitive injection",
        ),
    ):
        if len(buses):
            extreme = vm[buses].min() if side == "below" else vm[buses].max()
            names = [int(b) for b in buses[:_SHOW]]
            more = f" and {len(buses) - _SHOW} more" if len(buses) > _SHOW else ""
            found.append(
                f"{len(buses)} bus voltage(s) {side} {lo if side == 'below' else hi:g} pu "
                f"(extreme {extreme:.4g} pu) at buses {names}{more}; likely cause: {cause}"
            )
    return found


def warn_implausible(net, options: dict) -> None:
    """One ``UserWarning`` naming every implausible island and bus of the solved net,
    unless ``options["check_plausibility"]`` is False."""
    if not options.get("check_plausibility", True):
        return
    found = implausibilities(net)
    if found:
        warnings.warn(
            "runpp_droop converged to an implausible state: "
            + "; ".join(found)
            + ". Check the inputs (pp_islanded.diagnostic(net)); "
            "check_plausibility=False silences this warning.",
            UserWarning,
            stacklevel=3,
        )
