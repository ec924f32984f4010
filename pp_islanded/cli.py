"""Command line: ``python -m pp_islanded`` (the demo) and ``python -m pp_islanded solve``.

The demo solves the study's 18-bus CIGRE island and compares it with the published PSIM
steady state. ``solve NET.json`` solves a net saved with ``pandapower.to_json`` and writes
the solved net (``--out SOLVED.json``) or its result tables (``--out RESULTS.xlsx``).

Untrusted files: the net is read with :func:`pp_islanded.load_net`, which refuses a module
outside :data:`~pp_islanded.safe_load.ALLOWED_MODULES` inside pandapower's decoder, before
it is imported. Bad input ends with a one-line message on stderr and a non-zero exit code
(:data:`EXIT_CODES`), never a traceback.

Timing: the first solve of a process compiles numba code (about 2 s): the demo reports that
first call and a second, warm one; ``solve`` warms up on the bundled CIGRE island first and
reports that time separately from the solve of the net.
"""

from __future__ import annotations

import argparse
import copy
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import pandapower as pp
import pandas as pd
from pandapower.auxiliary import LoadflowNotConverged

from pp_islanded import networks, safe_load
from pp_islanded.exceptions import DroopInputError
from pp_islanded.plotting import iteration_count
from pp_islanded.run import runpp_droop
from pp_islanded.safe_load import ALLOWED_MODULES, MAX_BYTES, NetFileError

#: Exit codes of ``solve``: 0 solved; 2 usage or unreadable file; 3 refused input; 4 no
#: convergence; 5 the output could not be written; 1 anything unexpected.
EXIT_CODES = {"ok": 0, "unexpected": 1, "file": 2, "input": 3, "convergence": 4, "output": 5}


class CliError(Exception):
    """A problem the command reports in one line (``error: ...``) with an exit code."""

    def __init__(self, message: str, code: int):
        super().__init__(message)
        self.code = code


def _one_line(err: BaseException) -> str:
    text = " ".join(str(err).split())
    return text or type(err).__name__


def load_net(path: str | Path, max_bytes: int = MAX_BYTES) -> Any:
    """:func:`pp_islanded.load_net` with its errors turned into :class:`CliError`.

    Raises:
        CliError: missing or unreadable file, not JSON (exit code 2); refused (too large,
            a module that is not allowed, a table given as a path) or not a pandapower net
            (exit code 3).
    """
    try:
        return safe_load.load_net(path, max_bytes=max_bytes)
    except NetFileError as err:
        code = EXIT_CODES["file"] if err.kind in ("file", "json") else EXIT_CODES["input"]
        raise CliError(str(err), code) from None


def warm_up() -> float:
    """Solve the bundled CIGRE island once (compiles numba code); returns the time [s]."""
    t0 = time.perf_counter()
    runpp_droop(networks.cigre_lv_residential_island())
    return time.perf_counter() - t0


def iterations(net: Any) -> int:
    """Iterations of the last solve: Newton steps or inner power flows.

    Same count as :func:`pp_islanded.plotting.iteration_count`.
    """
    return iteration_count(net)


def _solve(net: Any, algorithm: str, k: float | None = None) -> float:
    """``runpp_droop`` with the solver's errors turned into :class:`CliError`; time [s]."""
    kwargs = {} if k is None else {"k": k}
    t0 = time.perf_counter()
    try:
        runpp_droop(net, algorithm=algorithm, **kwargs)
    except DroopInputError as err:
        raise CliError(f"input refused: {_one_line(err)}", EXIT_CODES["input"]) from None
    except LoadflowNotConverged as err:
        raise CliError(f"not converged: {_one_line(err)}", EXIT_CODES["convergence"]) from None
    return time.perf_counter() - t0


def _check_out(out: str | Path) -> None:
    if Path(out).suffix.lower() not in (".json", ".xlsx"):
        raise CliError(
            f"{out}: --out must end in .json (solved net) or .xlsx (result tables)",
            EXIT_CODES["file"],
        )


def write_results(net: Any, out: str | Path) -> None:
    """Write the solved net (``.json``, pandapower JSON) or its result tables (``.xlsx``).

    The workbook has one sheet per non-empty ``res_*`` table (``res_island``,
    ``res_droop``, ``res_bus``, ``res_line``, ...) and ``res_droop_history``.

    Raises:
        CliError: another suffix, or the file cannot be written (exit code 5).
    """
    out = Path(out)
    _check_out(out)
    try:
        if out.suffix.lower() == ".json":
            pp.to_json(net, str(out))
        else:
            first = ["res_island", "res_droop", "res_bus"]
            names = first + sorted(k for k in net.keys() if k.startswith("res_") and k not in first)
            with pd.ExcelWriter(out, engine="openpyxl") as writer:
                for name in names:
                    table = net.get(name)
                    if isinstance(table, pd.DataFrame) and len(table):
                        table.to_excel(writer, sheet_name=name[:31])
    except Exception as err:  # noqa: BLE001 - OSError, missing openpyxl, ...
        raise CliError(f"{out}: cannot write ({_one_line(err)})", EXIT_CODES["output"]) from None


def _summary(net: Any) -> str:
    isl = net.res_island
    lines = [
        f"island {k}: f = {isl.f_hz.at[k]:.6f} Hz, {int(isl.n_bus.at[k])} buses, "
        f"{int(isl.n_droop.at[k])} droop units, P load {isl.p_load_mw.at[k]:.6g} MW, "
        f"losses {isl.p_loss_mw.at[k]:.6g} MW"
        for k in isl.index
    ]
    vm = net.res_bus.vm_pu.dropna()
    if len(vm):
        lines.append(
            f"bus voltages {vm.min():.6f} .. {vm.max():.6f} pu "
            f"(bus {vm.idxmin()} .. bus {vm.idxmax()})"
        )
    return "\n".join(lines)


def run_solve(args: argparse.Namespace) -> int:
    """The ``solve`` command; returns the exit code (raises :class:`CliError`)."""
    net = load_net(args.net, max_bytes=int(args.max_mib * 2**20))
    if args.out is not None:
        _check_out(args.out)
    t_warm = warm_up()
    elapsed = _solve(net, args.algorithm)
    print(
        f"{args.net}: algorithm={args.algorithm}, converged in {iterations(net)} iterations, "
        f"{elapsed * 1e3:.1f} ms (warm-up and numba compilation {t_warm:.2f} s, not included)"
    )
    print(_summary(net))
    if args.out is not None:
        write_results(net, args.out)
        print(f"wrote {args.out}")
    return EXIT_CODES["ok"]


def run_demo(args: argparse.Namespace) -> int:
    """The demo: the CIGRE island against the published PSIM table."""
    net = networks.cigre_lv_residential_island()
    ref = networks.cigre_lv_psim_reference()
    t_first = _solve(copy.deepcopy(net), args.algorithm, args.k)  # compiles numba code
    elapsed = _solve(net, args.algorithm, args.k)  # warm
    f = float(net.res_island.f_hz.iloc[0])
    print(
        f"Islanded CIGRE LV residential feeder: {len(net.bus)} buses, {len(net.line)} lines, "
        f"{len(net.load)} loads ({net.load.p_mw.sum() * 1e3:.1f} kW), {len(net.droop)} droop "
        f"units"
    )
    print(
        f"algorithm={args.algorithm}: converged in {iterations(net)} iterations, "
        f"{elapsed * 1e3:.1f} ms (first call, with numba compilation: {t_first:.2f} s)"
    )
    print()
    print(f"frequency  {f:.6f} Hz   PSIM {ref['f_hz']:.6f} Hz   diff {f - ref['f_hz']:+.2e} Hz")
    print()
    print(
        f"{'unit':<5}{'bus':<9}{'P kW':>11}{'PSIM':>11}{'diff':>10}"
        f"{'Q kVAr':>11}{'PSIM':>11}{'diff':>10}"
    )
    for idx, unit in zip(net.droop.index, ref["units"], strict=True):
        p = net.res_droop.p_mw.at[idx] * 1e3
        q = net.res_droop.q_mvar.at[idx] * 1e3
        print(
            f"{net.droop.name.at[idx]:<5}{unit['bus_name'][4:]:<9}{p:11.6f}{unit['p_kw']:11.6f}"
            f"{p - unit['p_kw']:+10.1e}{q:11.6f}{unit['q_kvar']:11.6f}"
            f"{q - unit['q_kvar']:+10.1e}"
        )
    print()
    print("bus voltages")
    print(
        net.res_bus.assign(name=net.bus.name)[
            ["name", "vm_pu", "va_degree", "p_mw", "q_mvar"]
        ].to_string(float_format="%.6f")
    )
    return EXIT_CODES["ok"]


_EPILOG = """\
commands:
  (none)   the demo: solve the islanded 18-bus CIGRE LV residential feeder (six droop
           units) and compare it with the published PSIM steady state
  solve    solve a net saved with pandapower.to_json (it needs a net.droop table or an
           ext_grid) and print the island frequencies and voltage range; with --out
           write the solved net (.json) or the result tables, one sheet each (.xlsx)

examples:
  python -m pp_islanded
  python -m pp_islanded --algorithm nested --k 2
  python -m pp_islanded solve net.json --out solved.json
  python -m pp_islanded solve net.json --algorithm nested --out results.xlsx

Times exclude the first call's numba compilation, which is reported separately.
Net files are read with pp_islanded.load_net: a module the file names outside the
allowed packages is refused before it is imported.
Exit codes: 0 solved, 2 usage, unreadable file or not JSON, 3 input refused (too large,
a module that is not allowed, a table given as a file path, not a pandapower net,
validation), 4 not converged, 5 output not written, 1 unexpected.
"""


def _format_warning(message, category, filename, lineno, line=None) -> str:
    """Warnings as one line on stderr (``warning: ...``), without the source line."""
    return f"warning: {' '.join(str(message).split())}\n"


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``python -m pp_islanded`` (demo options and ``solve``)."""
    parser = argparse.ArgumentParser(
        prog="python -m pp_islanded",
        description="Islanded (droop-controlled) microgrid power flow for pandapower.",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--algorithm", default="newton", choices=["newton", "nested"], help="demo: solver"
    )
    parser.add_argument("--k", type=float, default=1.0, help="demo: damping factor (nested)")
    sub = parser.add_subparsers(dest="command", metavar="{solve}")
    solve = sub.add_parser(
        "solve",
        help="solve a saved pandapower JSON net",
        description="Solve a pandapower JSON net with pp_islanded.runpp_droop. The file is read "
        "with pp_islanded.load_net: it may name only modules of "
        + ", ".join(ALLOWED_MODULES)
        + " (checked before each import).",
    )
    solve.add_argument("net", metavar="NET.json", help="net saved with pandapower.to_json")
    solve.add_argument("--algorithm", default="newton", choices=["newton", "nested"])
    solve.add_argument(
        "--out",
        metavar="SOLVED.json|RESULTS.xlsx",
        help="write the solved net (.json) or the res_* tables (.xlsx, one sheet each)",
    )
    solve.add_argument(
        "--max-mib",
        type=float,
        default=MAX_BYTES / 2**20,
        metavar="MIB",
        help="refuse a net file larger than this [MiB] (default %(default)g)",
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit code (see :data:`EXIT_CODES`).

    Args:
        argv: arguments without the program name; None: ``sys.argv[1:]``.
    """
    args = build_parser().parse_args(argv)
    previous, warnings.formatwarning = warnings.formatwarning, _format_warning
    try:
        if args.command == "solve":
            return run_solve(args)
        return run_demo(args)
    except CliError as err:
        print(f"error: {err}", file=sys.stderr)
        return err.code
    except BrokenPipeError:  # output piped into e.g. head
        return EXIT_CODES["unexpected"]
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
    except Exception as err:  # noqa: BLE001 - the promise: never a traceback
        print(f"error: unexpected {type(err).__name__}: {_one_line(err)}", file=sys.stderr)
        return EXIT_CODES["unexpected"]
    finally:
        warnings.formatwarning = previous
