"""Optional dependencies: one message that names the extra to install.

``pip install surfelcore`` gives the surfel core (NumPy only). The network, the simulator and the
evaluation need more; each subpackage calls :func:`require` first, so a missing package is one
line saying which extra brings it, not a traceback from deep inside an import chain.
"""

from __future__ import annotations

import importlib.util

# module -> the extra that installs it (pyproject.toml [project.optional-dependencies])
_EXTRA_OF = {
    "torch": "nn",
    "scipy": "nn",
    "trimesh": "sim",
    "embreex": "sim",
    "matplotlib": "eval",
    "tqdm": "nn",
    "open3d": "bench",
}


class MissingExtraError(ImportError):
    """An optional dependency is not installed; the message names the extra."""


def require(*modules: str, feature: str) -> None:
    """Raise :class:`MissingExtraError` unless every one of ``modules`` can be imported.

    >>> require("numpy", feature="surfels")
    """
    missing = [m for m in modules if importlib.util.find_spec(m) is None]
    if missing:
        extras = sorted({_EXTRA_OF.get(m, "all") for m in missing})
        hint = " ".join(f"'surfelcore[{e}]'" for e in extras)
        raise MissingExtraError(
            f"{feature} needs {', '.join(missing)}: pip install {hint} "
            "(install torch==2.13.0 first for the CPU build)"
        )
