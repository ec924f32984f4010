"""``python -m pp_islanded`` (demo) and ``python -m pp_islanded solve`` in subprocesses
(most marked slow: a fresh interpreter costs seconds) and in this process (``cli.main``).

Expected values come from the published PSIM table (``cigre_lv_psim_reference``) and from
the files the command writes, read back with pandapower / pandas.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pandapower as pp
import pandas as pd
import pytest

import pp_islanded as ppi
from pp_islanded import cli

ROOT = Path(__file__).resolve().parents[2]
PSIM = ppi.networks.cigre_lv_psim_reference()


def _run(*args: str, pythonpath: Path | None = None) -> subprocess.CompletedProcess:
    env = dict(os.environ, MPLBACKEND="Agg")
    path = [str(ROOT)] + ([str(pythonpath)] if pythonpath is not None else [])
    env["PYTHONPATH"] = os.pathsep.join(path + [env.get("PYTHONPATH", "")])
    return subprocess.run(
        [sys.executable, "-m", "pp_islanded", *args],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
        env=env,
    )


def _one_line_error(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode != 0
    assert "Traceback" not in proc.stderr
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, proc.stderr
    return errors[0]


@pytest.fixture(scope="module")
def cigre_json(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("nets") / "cigre.json"
    pp.to_json(ppi.networks.cigre_lv_residential_island(), str(path))
    return path


@pytest.mark.slow  # a subprocess with a fresh interpreter (~3-8 s)
def test_help_explains_demo_and_solve():
    proc = _run("--help")
    assert proc.returncode == 0
    for text in ("solve", "demo", "--out", ".xlsx", "numba", "Exit codes"):
        assert text in proc.stdout
    sub = _run("solve", "--help")
    assert sub.returncode == 0 and "NET.json" in sub.stdout and "--algorithm" in sub.stdout


@pytest.mark.slow
def test_demo_reports_compilation_apart_and_psim_frequency():
    proc = _run()
    assert proc.returncode == 0, proc.stderr
    assert "converged in 3 iterations" in proc.stdout  # 3 Newton steps on CIGRE
    assert "first call, with numba compilation" in proc.stdout
    assert f"PSIM {PSIM['f_hz']:.6f} Hz" in proc.stdout


@pytest.mark.slow  # a subprocess with a fresh interpreter (~3-8 s)
def test_solve_writes_solved_net(cigre_json, tmp_path):
    out = tmp_path / "solved.json"
    proc = _run("solve", str(cigre_json), "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "converged in 3 iterations" in proc.stdout and "warm-up" in proc.stdout
    solved = pp.from_json(str(out))
    assert solved.res_island.f_hz.iloc[0] == pytest.approx(PSIM["f_hz"], abs=6e-5)
    p_kw = solved.res_droop.p_mw.to_numpy() * 1e3
    assert p_kw == pytest.approx([u["p_kw"] for u in PSIM["units"]], abs=1e-3)


@pytest.mark.slow
def test_solve_nested_writes_excel(cigre_json, tmp_path):
    out = tmp_path / "results.xlsx"
    proc = _run("solve", str(cigre_json), "--algorithm", "nested", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    sheets = pd.read_excel(out, sheet_name=None, index_col=0)
    assert {"res_island", "res_droop", "res_bus", "res_line", "res_droop_history"} <= set(sheets)
    assert sheets["res_island"].f_hz.iloc[0] == pytest.approx(PSIM["f_hz"], abs=6e-5)
    q_kvar = sheets["res_droop"].q_mvar.to_numpy() * 1e3
    assert q_kvar == pytest.approx([u["q_kvar"] for u in PSIM["units"]], abs=5e-3)
    assert len(sheets["res_bus"]) == 18


def test_missing_file(tmp_path):
    line = _one_line_error(_run("solve", str(tmp_path / "nothing.json")))
    assert "nothing.json" in line and "no such file" in line


@pytest.mark.slow  # a subprocess with a fresh interpreter (~3-8 s)
def test_not_json(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("this is { not json")
    line = _one_line_error(_run("solve", str(bad)))
    assert "bad.json" in line and "not a JSON file" in line


@pytest.mark.slow  # a subprocess with a fresh interpreter (~3-8 s)
def test_json_but_not_a_net(tmp_path):
    path = tmp_path / "list.json"
    path.write_text("[1, 2, 3]")
    assert "not a pandapower net" in _one_line_error(_run("solve", str(path)))


@pytest.mark.slow  # a subprocess with a fresh interpreter (~3-8 s)
def test_bad_out_suffix(cigre_json, tmp_path):
    line = _one_line_error(_run("solve", str(cigre_json), "--out", str(tmp_path / "r.csv")))
    assert ".xlsx" in line and ".json" in line


def _negative_mp_json(tmp_path: Path) -> Path:
    net = ppi.networks.cigre_lv_residential_island()
    net.droop.loc[net.droop.index[2], "mp_hz_per_mw"] = -1.0
    path = tmp_path / "negative_mp.json"
    pp.to_json(net, str(path))
    return path


@pytest.mark.slow  # a subprocess with a fresh interpreter and its numba warm-up (~5-15 s)
def test_validation_refusal_names_the_column(tmp_path):
    proc = _run("solve", str(_negative_mp_json(tmp_path)))
    line = _one_line_error(proc)
    assert proc.returncode == 3
    assert "net.droop" in line and "mp_hz_per_mw" in line


def test_validation_refusal_names_the_column_in_process(tmp_path, capsys):
    """The same refusal through ``cli.main`` (the subprocess test above is slow)."""
    code = cli.main(["solve", str(_negative_mp_json(tmp_path))])
    err = capsys.readouterr().err
    proc = subprocess.CompletedProcess([], code, stderr=err)
    line = _one_line_error(proc)
    assert code == 3
    assert "net.droop" in line and "mp_hz_per_mw" in line


@pytest.mark.slow  # a subprocess with a fresh interpreter (~3-8 s)
def test_no_convergence_is_one_line(tmp_path):
    net = ppi.networks.cigre_lv_residential_island()
    net.droop["p_max_mw"] = 0.001  # 6 kW of units for 194 kW of load: infeasible
    path = tmp_path / "infeasible.json"
    pp.to_json(net, str(path))
    proc = _run("solve", str(path))
    line = _one_line_error(proc)
    assert proc.returncode == 4
    assert "not converged" in line and "island 0" in line.lower()


def _planted(tmp_path: Path, cigre_json: Path) -> tuple[Path, Path, Path]:
    """A module with a side effect on the path and a net file that names it."""
    marker = tmp_path / "marker.txt"
    plant = tmp_path / "plant"
    plant.mkdir()
    (plant / "planted_mod.py").write_text(
        f"open({str(marker)!r}, 'w').write('ran')\nclass Thing:\n    pass\n"
    )
    doc = json.loads(cigre_json.read_text())
    # nested the way pandapower nests: an object in a cell of a table's _object JSON text
    thing = {"_module": "planted_mod", "_class": "Thing", "_object": "{}"}
    doc["_object"]["extra"] = {
        "_module": "pandas.core.frame",
        "_class": "DataFrame",
        "_object": json.dumps({"columns": ["a"], "index": [0], "data": [[thing]]}),
        "orient": "split",
    }
    path = tmp_path / "planted.json"
    path.write_text(json.dumps(doc))
    return plant, marker, path


def test_planted_module_never_runs(cigre_json, tmp_path):
    plant, marker, path = _planted(tmp_path, cigre_json)
    proc = _run("solve", str(path), pythonpath=plant)
    line = _one_line_error(proc)
    assert proc.returncode == 3
    assert "'planted_mod'" in line
    assert not marker.exists()


@pytest.mark.slow  # a subprocess with a fresh interpreter (~3-8 s)
def test_planted_module_would_run_through_pandapower(cigre_json, tmp_path):
    """The threat the check exists for: pandapower imports the module, then refuses."""
    plant, marker, path = _planted(tmp_path, cigre_json)
    code = (
        "import sys, pandapower as pp\n"
        f"sys.path.insert(0, {str(plant)!r})\n"
        "try:\n"
        f"    pp.from_json({str(path)!r})\n"
        "except Exception:\n"
        "    pass\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120, capture_output=True)
    assert marker.exists()
    marker.unlink()
    proc = _run("solve", str(path), pythonpath=plant)
    assert "'planted_mod'" in _one_line_error(proc)
    assert not marker.exists()
