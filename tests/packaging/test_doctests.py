"""Every docstring example in the package runs (what ``pytest --doctest-modules`` would check,
over the installed package rather than the source tree, which has no compiled core)."""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest

import surfelcore

# Modules whose import needs an optional dependency that a test environment may lack are still
# collected; the benchmark anchors (Open3D, small_gicp) are not part of the package.
MODULES = sorted(
    info.name
    for info in pkgutil.walk_packages(surfelcore.__path__, prefix="surfelcore.")
    if info.name.rsplit(".", 1)[-1] != "__main__"
)


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, verbose=False, optionflags=doctest.ELLIPSIS)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples failed in {name}"


def test_examples_exist():
    attempted = sum(
        doctest.testmod(importlib.import_module(n), verbose=False, report=False).attempted
        for n in MODULES
    )
    assert attempted >= 5
