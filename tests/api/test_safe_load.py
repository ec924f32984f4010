"""``pp_islanded.load_net`` and ``solve`` against crafted net files.

Every crafted file starts from a real ``pandapower.to_json`` of the CIGRE island and names
a planted module (a file in tmp_path whose import writes a marker file) the way that got it
imported through the old text scan, or otherwise tries to make the reader do more than
decode a net. Loads run in fresh subprocesses, so an import is a real one: a test fails if
the marker exists, if the load was not refused with the expected error or exit code, or if
``--out`` was written.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pandapower as pp
import pytest
from pandapower.toolbox import nets_equal

import pp_islanded as ppi

ROOT = Path(__file__).resolve().parents[2]


def _plant(plant: Path, name: str, marker: Path) -> None:
    (plant / f"{name}.py").write_text(
        f"open({str(marker)!r}, 'w').write('ran')\n"
        "from pandapower.io_utils import JSONSerializableClass\n"
        "class Thing(JSONSerializableClass):\n    pass\n"
    )


def _obj(module: str, cls: str = "Thing", obj: str = "{}") -> dict:
    return {"_module": module, "_class": cls, "_object": obj}


def _frame_text(cell, **kwargs) -> str:
    """A DataFrame's ``_object`` (orient split) with one object column holding ``cell``."""
    return json.dumps({"columns": ["a"], "index": [0], "data": [[cell]]}, **kwargs)


def _frame(text: str) -> dict:
    return {
        "_module": "pandas.core.frame",
        "_class": "DataFrame",
        "_object": text,
        "orient": "split",
    }


def _extra(case: str, name: str, tmp: Path) -> object:
    """The crafted object put into the net as ``net.extra`` (or a whole file's text)."""
    planted = _obj(name)
    if case == "plain":  # a module outside the list, named outright
        return planted
    if case == "prefix":  # 'numpyevil' is not 'numpy'
        return _obj("numpyevil")
    if case == "main":  # an allowed package's __main__ runs a program when imported
        return _obj("numpy.f2py.__main__", "main")
    if case == "space":  # a serialised pandapower object whose _object starts with a space
        inner = " " + json.dumps({"x": planted})
        return _obj("pandapower.control.basic_controller", "Controller", inner)
    if case == "escape":  # the key spelled with a JSON escape inside a nested string
        text = _frame_text(planted).replace('"_module"', '"\\u005fmodule"')
        assert "_module" not in text
        return _frame(text)
    if case == "cell":  # an object dict in a nested DataFrame's cell, a raw tab in the text
        text = _frame_text({**planted, "note": "a\tb"}).replace("\\t", "\t")
        assert "\t" in text  # pandas reads it, json.loads (strict) does not
        return _frame(text)
    if case == "net_string":  # a net inside the net as a string: pandapower decodes it apart
        inner = json.dumps({"bus": planted}).replace('"_module"', '"\\u005fmodule"')
        return _obj("pandapower.auxiliary", "pandapowerNet", inner)
    if case in ("path", "path_clean"):  # a DataFrame given as a path to another file
        other = tmp / "other.json"
        cell = planted if case == "path" else "secret"
        other.write_text(_frame_text(cell))
        return _frame(str(other))
    raise AssertionError(case)


CASES = ["plain", "prefix", "main", "space", "escape", "cell", "net_string", "path", "path_clean"]


@pytest.fixture(scope="module")
def cigre_doc() -> dict:
    return json.loads(pp.to_json(ppi.networks.cigre_lv_residential_island()))


def _crafted(case: str, cigre_doc: dict, tmp: Path) -> tuple[Path, Path, Path]:
    """The crafted file, its planted module's marker and the plant directory."""
    plant = tmp / "plant"
    plant.mkdir(exist_ok=True)
    name = f"planted_{case}"
    marker = tmp / f"{name}.ran"
    _plant(plant, name, marker)
    _plant(plant, "numpyevil", marker)
    path = tmp / f"{case}.json"
    if case == "deep":
        path.write_text("[" * 200_000 + "]" * 200_000)
        return path, marker, plant
    doc = json.loads(json.dumps(cigre_doc))
    doc["_object"]["extra"] = _extra(case, name, tmp)
    path.write_text(json.dumps(doc))
    return path, marker, plant


def _python(args: list[str], plants: list[Path]) -> subprocess.CompletedProcess:
    """``python ARGS`` in a fresh interpreter with the worktree and ``plants`` on the path."""
    env = dict(os.environ, MPLBACKEND="Agg")
    path = [str(ROOT), *map(str, plants), env.get("PYTHONPATH", "")]
    env["PYTHONPATH"] = os.pathsep.join(path)
    return subprocess.run(
        [sys.executable, *args], capture_output=True, text=True, timeout=300, cwd=ROOT, env=env
    )


_LOAD_ALL = """
import json, sys
import pp_islanded as ppi
out = {}
for case, path in json.loads(sys.argv[1]).items():
    try:
        ppi.load_net(path)
        out[case] = ["loaded", ""]
    except BaseException as err:  # SystemExit: numpy.f2py.__main__ ran f2py
        out[case] = [type(err).__name__, str(err)]
print(json.dumps(out))
"""


def test_load_net_refuses_every_crafted_file(cigre_doc, tmp_path):
    cases = [*CASES, "deep"]
    files, markers = {}, []
    for case in cases:
        (tmp_path / case).mkdir()
        path, marker, plant = _crafted(case, cigre_doc, tmp_path / case)
        files[case] = str(path)
        markers.append(marker)
    # every planted module on the path of one fresh interpreter
    plants = [tmp_path / case / "plant" for case in cases]
    proc = _python(["-c", _LOAD_ALL, json.dumps(files)], plants)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout.splitlines()[-1])
    assert [m.name for m in markers if m.exists()] == []
    assert result.pop("deep") == [
        "NetFileError",
        f"{files['deep']}: not a JSON file (nested too deeply)",
    ]
    for case, (error, message) in result.items():
        assert error == "UnsafeFileError", (case, message)
        assert message.startswith(f"{files[case]}: refusing the file: "), (case, message)
    assert "'numpyevil'" in result["prefix"][1]
    assert "'numpy.f2py.__main__'" in result["main"][1]
    for case in ("plain", "space", "escape", "cell", "net_string"):
        assert f"'planted_{case}'" in result[case][1], case
    for case in ("path", "path_clean"):
        assert "other.json" in result[case][1] and "not as JSON text" in result[case][1]


def _solve(path: Path, out: Path, plant: Path, *extra: str) -> subprocess.CompletedProcess:
    return _python(["-m", "pp_islanded", "solve", str(path), "--out", str(out), *extra], [plant])


@pytest.mark.slow  # a fresh interpreter per file (~3-8 s each)
@pytest.mark.parametrize("case", [*CASES, "deep"])
def test_solve_refuses_crafted_file_writes_nothing(case, cigre_doc, tmp_path):
    path, marker, plant = _crafted(case, cigre_doc, tmp_path)
    out = tmp_path / "solved.json"
    proc = _solve(path, out, plant)
    assert not marker.exists()
    assert not out.exists()
    assert "Traceback" not in proc.stderr and "f2py" not in proc.stdout
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, proc.stderr
    if case == "deep":
        assert proc.returncode == 2 and "not a JSON file" in errors[0]
    else:
        assert proc.returncode == 3 and "refusing the file" in errors[0], errors[0]


def test_oversize_file_refused_unread(tmp_path):
    path = tmp_path / "net.json"
    pp.to_json(ppi.networks.cigre_lv_residential_island(), str(path))
    size = path.stat().st_size
    with pytest.raises(ppi.UnsafeFileError) as info:
        ppi.load_net(path, max_bytes=size - 1)
    assert f"{size:,} bytes" in str(info.value) and f"{size - 1:,} bytes" in str(info.value)
    assert info.value.kind == "refused"
    assert len(ppi.load_net(path, max_bytes=size).bus) == 18


@pytest.mark.slow  # a subprocess with a fresh interpreter (~3-8 s)
def test_solve_oversize_exit_3(tmp_path):
    path = tmp_path / "net.json"
    pp.to_json(ppi.networks.cigre_lv_residential_island(), str(path))
    out = tmp_path / "solved.json"
    proc = _solve(path, out, tmp_path, "--max-mib", "0.01")
    assert proc.returncode == 3 and not out.exists()
    assert "more than the cap of 10,485 bytes" in proc.stderr


@pytest.mark.parametrize(
    "name",
    [
        "numpy.f2py.__main__",
        "pandapower.__main__",
        "pp_islanded.__main__",
        "pandas.__init__",
        "numpyevil",
        "numpy..linalg",
        "numpy.",
        "numpy.linalg.",
        "numpy.lin\u0430lg",  # a Cyrillic a
    ],
)
def test_module_refused(name):
    assert not ppi.safe_load.module_allowed(name)


@pytest.mark.parametrize("name", ["numpy", "numpy.linalg", "pandas.core.frame", "builtins"])
def test_module_allowed(name):
    assert ppi.safe_load.module_allowed(name)


def test_builtin_function_refused(tmp_path):
    doc = json.loads(pp.to_json(ppi.networks.cigre_lv_residential_island()))
    doc["_object"]["extra"] = _obj("builtins", "function", "eval")
    path = tmp_path / "eval.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(ppi.UnsafeFileError, match="built-in function 'eval'"):
        ppi.load_net(path)


def test_genuine_file_loads_equal(tmp_path):
    """A droop net with geodata (``bus.geo``, ``line.geo`` GeoJSON) and a controller."""
    import pandapower.control as control
    import pandapower.timeseries as ts
    import pandas as pd

    net = ppi.networks.cigre_lv_residential_island()
    assert net.bus.geo.notna().all()
    profiles = ts.DFData(pd.DataFrame({"p": [0.01, 0.02]}))
    control.ConstControl(
        net, "load", "p_mw", element_index=[0], data_source=profiles, profile_name=["p"]
    )
    path = tmp_path / "net.json"
    pp.to_json(net, str(path))
    loaded = ppi.load_net(path)
    assert nets_equal(net, loaded, check_only_results=False)
    assert nets_equal(loaded, pp.from_json(str(path)), check_only_results=False)
    assert type(loaded.controller.object.iloc[0]) is control.ConstControl


@pytest.mark.parametrize(
    ("text", "kind", "message"),
    [
        ("this is { not json", "json", "not a JSON file"),
        ("[1, 2, 3]", "net", "not a pandapower net (a list)"),
    ],
)
def test_not_json_not_a_net(tmp_path, text, kind, message):
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(ppi.NetFileError) as info:
        ppi.load_net(path)
    assert info.value.kind == kind and message in str(info.value)
    with pytest.raises(ppi.NetFileError, match="no such file"):
        ppi.load_net(tmp_path / "missing.json")


def test_every_decoding_handler_reviewed():
    """pandapower's handlers kept as they are, pp_islanded's overrides; nothing else (a
    handler a later pandapower adds must be read before it is kept)."""
    from pandapower.io_utils import FromSerializableRegistry

    handlers = {
        key: method.__qualname__
        for key, method in ppi.safe_load.SafeRegistry.from_serializable.registry.items()
    }
    ours = {k: v for k, v in handlers.items() if v.startswith("SafeRegistry.")}
    assert sorted(ours) == [
        ("", ""),
        ("DataFrame", "pandas"),
        ("DataFrame", "pandas.core.frame"),
        ("Series", "pandas"),
        ("Series", "pandas.core.series"),
        ("function", ""),
        ("pandapowerNet", "pandapower.auxiliary"),
    ]
    kept = {k: v for k, v in handlers.items() if k not in ours}
    assert kept == {
        ("MultiGraph", "networkx"): "FromSerializableRegistry.networkx",
        ("SplineCharacteristic", "pandapower.control.util.characteristic"): (
            "FromSerializableRegistry.splinecharacteristic"
        ),
        ("LogSplineCharacteristic", "pandapower.control.util.characteristic"): (
            "FromSerializableRegistry.logsplinecharacteristic"
        ),
        ("method", ""): "FromSerializableRegistry.method",
        ("bool", "numpy"): "FromSerializableRegistry.bool_handling",
        ("array", "numpy"): "FromSerializableRegistry.array_handling",
        ("GeoDataFrame", "geopandas.geodataframe"): "FromSerializableRegistry.geoDataFrame",
        ("", "shapely"): "FromSerializableRegistry.shapely",
    }
    assert set(FromSerializableRegistry.from_serializable.registry) == set(handlers)
