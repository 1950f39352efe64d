"""The checked-in type stubs are what pybind11-stubgen generates from the built binding.

If this fails after a binding change, regenerate them with ``make stubs`` and commit the result.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

import surfelcore

pytest.importorskip("pybind11_stubgen", reason="pip install 'surfelcore[test]'")

PACKAGE = Path(surfelcore.__file__).parent
SOURCE = Path(__file__).parents[2] / "python" / "surfelcore"


@pytest.mark.parametrize("module", ["_core", "_pcl"])
def test_stub_matches_binding(module, tmp_path):
    subprocess.run(
        [sys.executable, "-m", "pybind11_stubgen", f"surfelcore.{module}", "-o", str(tmp_path)],
        check=True,
        capture_output=True,
    )
    generated = (tmp_path / "surfelcore" / f"{module}.pyi").read_text()
    checked_in = SOURCE / f"{module}.pyi"
    assert checked_in.exists(), f"{checked_in} missing: run `make stubs`"
    assert checked_in.read_text() == generated, f"{checked_in.name} is stale: run `make stubs`"
