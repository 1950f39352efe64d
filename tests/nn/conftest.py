"""Fixtures of the network tests: dtype-sensitive tests run in float32 and float64 (e3nn style)."""

from __future__ import annotations

import pytest
import torch

torch.set_num_threads(min(2, torch.get_num_threads()))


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
