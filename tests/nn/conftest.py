"""Fixtures of the network tests: dtype-sensitive tests run in float32 and float64 (e3nn style)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import torch

torch.set_num_threads(min(2, torch.get_num_threads()))

REPO = Path(__file__).resolve().parents[2]
SHARED_DATA = Path(
    os.environ.get("SURFELCORE_DATA")
    or os.environ.get("SURFELCORE_SHARED_DATA")  # the deprecated name
    or REPO.parent / "shared" / "data"
)

# Exact-equivariance tolerance (relative to the largest output) per dtype.
TOLERANCE = {torch.float32: 1e-5, torch.float64: 1e-10}


@pytest.fixture(params=[torch.float32, torch.float64], ids=["float32", "float64"])
def dtype(request: pytest.FixtureRequest):
    """Run the test with this torch default dtype (modules and tensors built inside follow).

    Not autouse: only tests whose result depends on the dtype (they ask for ``dtype`` or
    ``tol``) run twice; the rest run once, in float32."""
    previous = torch.get_default_dtype()
    torch.set_default_dtype(request.param)
    yield request.param
    torch.set_default_dtype(previous)


@pytest.fixture
def tol(dtype: torch.dtype) -> float:
    return TOLERANCE[dtype]


@pytest.fixture(autouse=True)
def seeded() -> None:
    torch.manual_seed(0)


@pytest.fixture(scope="session")
def hdl32_pair() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """HDL-32E source and target scans ((N, 4) float32) and the reference T_target_source."""
    folder = SHARED_DATA / "hdl32"
    files = [folder / "source.bin", folder / "target.bin", folder / "T_target_source.txt"]
    for f in files:
        if not f.is_file():
            pytest.skip(f"real scan {f} is not available (../shared/data is missing)")
    src = np.fromfile(files[0], dtype=np.float32).reshape(-1, 4)
    tgt = np.fromfile(files[1], dtype=np.float32).reshape(-1, 4)
    return src, tgt, np.loadtxt(files[2])
