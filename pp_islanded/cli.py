"""Command line: ``python -m pp_islanded`` (the demo) and ``python -m pp_islanded solve``.

The demo solves the study's 18-bus CIGRE island and compares it with the published PSIM
steady state. ``solve NET.json`` solves a net saved with ``pandapower.to_json`` and writes
the solved net (``--out SOLVED.json``) or its result tables (``--out RESULTS.xlsx``).

Untrusted files: pandapower's JSON reader imports every module a file names (``_module``)
before it checks the class, so :func:`check_modules` refuses any module outside
:data:`ALLOWED_MODULES` before pandapower sees the file. Bad input ends with a one-line
message on stderr and a non-zero exit code (:data:`EXIT_CODES`), never a traceback.

Timing: the first solve of a process compiles numba code (about 2 s): the demo reports that
first call and a second, warm one; ``solve`` warms up on the bundled CIGRE island first and
reports that time separately from the solve of the net.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

#: Top-level packages whose modules a net file may name (their submodules too).
ALLOWED_MODULES = (
    "pandapower",
    "pandas",
    "numpy",
    "shapely",
    "geopandas",
    "networkx",
    "pp_islanded",
)

#: Exit codes of ``solve``: 0 solved; 2 usage or unreadable file; 3 refused input; 4 no
#: convergence; 5 the output could not be written; 1 anything unexpected.
EXIT_CODES = {"ok": 0, "unexpected": 1, "file": 2, "input": 3, "convergence": 4, "output": 5}


class CliError(Exception):
    """A problem the command reports in one line (``error: ...``) with an exit code."""

    def __init__(self, message: str, code: int):
        super().__init__(message)
        self.code = code


def _modules(obj: Any) -> Iterator[Any]:
    """Every ``_module`` value in a decoded JSON document, nested JSON strings included."""
    stack = [obj]
    while stack:
        item = stack.pop()
        if isinstance(item, dict):
            if "_module" in item:
                yield item["_module"]
            stack.extend(item.values())
        elif isinstance(item, list):
            stack.extend(item)
        elif isinstance(item, str) and item[:1] in ("{", "[") and "_module" in item:
            try:
                stack.append(json.loads(item))
            except ValueError:
                continue


def module_allowed(name: Any) -> bool:
    """True when ``name`` is one of :data:`ALLOWED_MODULES` or a submodule of one."""
    if not isinstance(name, str):
        return False
    return any(name == top or name.startswith(top + ".") for top in ALLOWED_MODULES)


def check_modules(document: Any) -> None:
    """Refuse a decoded net file that names a module outside :data:`ALLOWED_MODULES`.

    Args:
        document: the file's content as decoded by :func:`json.loads` (no pandapower hook).

    Raises:
        CliError: naming the first module that is not allowed (exit code 3).
    """
    for name in _modules(document):
        if not module_allowed(name):
            raise CliError(
                f"refusing the file: it names module {name!r}, which is not one of "
                f"{', '.join(ALLOWED_MODULES)} (pandapower would import it)",
                EXIT_CODES["input"],
            )


def _one_line(err: BaseException) -> str:
    text = " ".join(str(err).split())
    return text or type(err).__name__


def load_net(path: str | Path) -> Any:
    """Read a pandapower JSON net after checking the modules it names.

    Raises:
        CliError: missing or unreadable file, not JSON, a module not allowed, or not a
            pandapower net.
    """
    import pandapower as pp

    path = Path(path)
    if not path.is_file():
        raise CliError(f"{path}: no such file", EXIT_CODES["file"])
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise CliError(
            f"{path}: cannot read the file ({_one_line(err)})", EXIT_CODES["file"]
        ) from None
    try:
        document = json.loads(text)
    except ValueError as err:
        raise CliError(f"{path}: not a JSON file ({_one_line(err)})", EXIT_CODES["file"]) from None
    check_modules(document)
    try:
        net = pp.from_json_string(text)
    except Exception as err:  # noqa: BLE001 - pandapower raises many kinds
        raise CliError(
            f"{path}: not a pandapower net ({type(err).__name__}: {_one_line(err)})",
            EXIT_CODES["input"],
        ) from None
    if not isinstance(net, pp.pandapowerNet):
        raise CliError(
            f"{path}: not a pandapower net (a {type(net).__name__})", EXIT_CODES["input"]
        )
    return net


def warm_up() -> float:
    """Solve the bundled CIGRE island once (compiles numba code); returns the time [s]."""
    import pp_islanded as ppi

    t0 = time.perf_counter()
    ppi.runpp_droop(ppi.networks.cigre_lv_residential_island())
    return time.perf_counter() - t0


def iterations(net: Any) -> int:
    """Iterations of the last solve: Newton steps or inner power flows.

    Same count as :func:`pp_islanded.plotting.iteration_count`.
    """
    from pp_islanded.plotting import iteration_count

    return iteration_count(net)


def _solve(net: Any, algorithm: str, k: float | None = None) -> float:
    """``runpp_droop`` with the solver's errors turned into :class:`CliError`; time [s]."""
    from pandapower.auxiliary import LoadflowNotConverged

    import pp_islanded as ppi

    kwargs = {} if k is None else {"k": k}
    t0 = time.perf_counter()
    try:
        ppi.runpp_droop(net, algorithm=algorithm, **kwargs)
    except ppi.DroopInputError as err:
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
    import pandapower as pp
    import pandas as pd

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
    net = load_net(args.net)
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
    import pp_islanded as ppi

    net = ppi.networks.cigre_lv_residential_island()
    ref = ppi.networks.cigre_lv_psim_reference()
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
Exit codes: 0 solved, 2 usage or unreadable file, 3 input refused (a module the file
names that is not allowed, not a pandapower net, validation), 4 not converged,
5 output not written, 1 unexpected.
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
        description="Solve a pandapower JSON net with pp_islanded.runpp_droop. Only files "
        "whose modules belong to " + ", ".join(ALLOWED_MODULES) + " are read.",
    )
    solve.add_argument("net", metavar="NET.json", help="net saved with pandapower.to_json")
    solve.add_argument("--algorithm", default="newton", choices=["newton", "nested"])
    solve.add_argument(
        "--out",
        metavar="SOLVED.json|RESULTS.xlsx",
        help="write the solved net (.json) or the res_* tables (.xlsx, one sheet each)",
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
