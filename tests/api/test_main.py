"""``python -m pp_islanded`` prints the comparison with the published table."""

import subprocess
import sys

import pytest


@pytest.mark.slow  # a subprocess with a fresh interpreter
def test_main_job_prints_frequency_and_units():
    out = subprocess.run(
        [sys.executable, "-m", "pp_islanded"],
        capture_output=True,
        text=True,
        check=True,
        timeout=120,
    ).stdout
    assert "frequency  49.3687" in out and "PSIM 49.368690 Hz" in out
    for dg in range(1, 7):
        assert f"DG{dg}" in out
    assert "Bus R18" in out and "converged in" in out
