"""The README's worked examples run: every ```python block that imports pp_islanded is
executed on its own (blocks that continue an earlier snippet are reference, not examples)."""

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[2] / "README.md"
BLOCKS = [
    b
    for b in re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    if re.search(r"^import pp_islanded", b, flags=re.M)
]


def test_readme_has_examples():
    assert len(BLOCKS) >= 2


@pytest.mark.parametrize("code", BLOCKS, ids=[f"block{i}" for i in range(len(BLOCKS))])
def test_readme_example_runs(code, capsys):
    assert re.search(r"^assert ", code, flags=re.M), "an example must check its result"
    namespace = {"__name__": "readme_example"}
    exec(compile(code, str(README), "exec"), namespace)
    net = namespace["net"]  # every example solves a net
    assert net.converged
    assert net.res_island.f_hz.notna().all() and len(net.res_droop) == len(net.droop)
