"""The gate of the architecture change: every golden case re-solved from its stored input
gives the stored results.

Newton: all ``res_*`` tables and the iteration history (so the iteration counts too) to the
stored tolerance (1e-12). Nested: its algorithm changed after the reshaping (issue 10: a
bracketing slack-voltage search instead of the bisection, ``k="auto"``, recycled and tighter
inner flows), so its iterates, ``res_droop_history`` and iteration counts legitimately
differ; its solution moves within what the nested tolerances deliver (tol_p_mw = tol_q_mvar
= 1e-7, tol_vm_pu = 1e-8 give results within about 1e-7 of the exact solution, so two
nested solutions differ by less than :data:`NESTED_TOL`, 1e-6 in each table's own units)
and every other table is compared at that tolerance.
"""

from __future__ import annotations

import json

import numpy as np
import pandapower as pp
import pytest

from tests.golden.cases import ALGORITHMS, CASES, DATA, result_tables, solve

#: Tolerance of the nested results against the stored ones (see the module docstring).
NESTED_TOL = 1e-6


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
    tol = params["tolerance"]
    if algorithm == "nested":  # a changed algorithm: other iterates, the same solution
        tol = NESTED_TOL
        want.pop("res_droop_history")
    for table, data in want.items():
        df = got[table]
        assert [int(i) for i in df.index] == data["index"], table
        assert sorted(map(str, df.columns)) == sorted(data["columns"]), table
        for column, values in data["columns"].items():
            actual = df[column].values
            where = f"{name}/{algorithm}: {table}.{column}"
            if actual.dtype.kind in "fiu":
                np.testing.assert_allclose(
                    actual.astype(float), np.array(values, float), rtol=0, atol=tol, err_msg=where
                )
            else:
                assert [x.item() if hasattr(x, "item") else x for x in actual] == values, where
