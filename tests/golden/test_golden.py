"""The gate of the architecture change: every golden case re-solved from its stored input
gives the stored results.

Newton: all ``res_*`` tables and the iteration history (so the iteration counts too) to
:data:`NEWTON_TOL` in pu, Hz, MW, MVAr, kA (x 100 in percent, x 180/pi in degrees). The data
were stored at 1e-12; issue 13's dense LAPACK solve of the Newton step on small nets moved
the last bits by up to 1.1e-12 pu and 3.8e-11 % (1e-12 relative).
Nested: its algorithm changed after the reshaping (issue 10: a
bracketing slack-voltage search instead of the bisection, ``k="auto"``, recycled and tighter
inner flows), so its iterates, ``res_droop_history`` and iteration counts legitimately
differ; its solution moves within what the nested tolerances deliver (tol_p_mw = tol_q_mvar
= 1e-7, tol_vm_pu = 1e-8 give results within about 1e-7 of the exact solution, so two
nested solutions differ by less than :data:`NESTED_TOL`, 1e-6 pu / Hz / MW / MVAr, scaled
for percent and degree columns) and every other table is compared at that tolerance.
"""

from __future__ import annotations

import json

import numpy as np
import pandapower as pp
import pytest

from tests.golden.cases import ALGORITHMS, CASES, DATA, result_tables, solve

#: Tolerance of the nested results against the stored ones (see the module docstring), in
#: pu, Hz, MW, MVAr, kA; columns in percent and degrees get the same relative accuracy.
NESTED_TOL = 1e-6
#: Newton against the stored results (the stored tolerance, 1e-12, widened by the LU change).
NEWTON_TOL = 1e-11


def _in_unit(tol: float, column: str) -> float:
    """``tol`` in the column's unit (percent: x 100; degrees: x 180/pi)."""
    if column.endswith("_percent"):
        return 100.0 * tol
    if column.endswith("_degree"):
        return 180.0 / np.pi * tol
    return tol


def _nested_tol(column: str) -> float:
    """NESTED_TOL in the column's unit; frequencies 1e-5 Hz (the slack's P residual maps to
    f by tol_p / sum(1/mp) of the units still on their laws, which with units at limits
    exceeds 1e-6 Hz)."""
    if column.startswith("f_") and column.endswith("_hz"):
        return 10.0 * NESTED_TOL
    return _in_unit(NESTED_TOL, column)


def _expected(name: str, algorithm: str) -> dict:
    return json.loads((DATA / name / f"output_{algorithm}.json").read_text())


@pytest.mark.parametrize(
    "algorithm",
    [pytest.param(a, marks=[pytest.mark.slow] if a == "nested" else []) for a in ALGORITHMS],
)
@pytest.mark.parametrize("name", sorted(CASES))
def test_golden(name, algorithm):
    params = json.loads((DATA / name / "params.json").read_text())
    assert params["options"] == json.loads(json.dumps(CASES[name][1]))
    net = solve(name, algorithm, pp.from_json(str(DATA / name / "input.json")))
    got = result_tables(net)
    want = _expected(name, algorithm)
    assert sorted(got) == sorted(want)
    tol = max(params["tolerance"], NEWTON_TOL)
    if algorithm == "nested":  # a changed algorithm: other iterates, the same solution
        want.pop("res_droop_history")
    for table, data in want.items():
        df = got[table]
        assert [int(i) for i in df.index] == data["index"], table
        assert sorted(map(str, df.columns)) == sorted(data["columns"]), table
        for column, values in data["columns"].items():
            actual = df[column].values
            where = f"{name}/{algorithm}: {table}.{column}"
            if actual.dtype.kind in "fiu":
                atol = _in_unit(tol, column) if algorithm == "newton" else _nested_tol(column)
                np.testing.assert_allclose(
                    actual.astype(float), np.array(values, float), rtol=0, atol=atol, err_msg=where
                )
            else:
                assert [x.item() if hasattr(x, "item") else x for x in actual] == values, where
