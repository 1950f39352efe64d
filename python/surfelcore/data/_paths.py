"""Where shared data and caches live: environment overrides first, documented defaults next."""

from __future__ import annotations

import os
import warnings
from pathlib import Path

SHARED_DATA_ENV = "SURFELCORE_DATA"
"""The one environment variable for the folder of real scans (CLI and benchmarks included)."""
DEPRECATED_SHARED_DATA_ENV = "SURFELCORE_SHARED_DATA"
"""Its old name: still read, with a DeprecationWarning, when ``SURFELCORE_DATA`` is unset."""
CACHE_DIR_ENV = "SURFELCORE_CACHE_DIR"


def _data_env() -> str | None:
    new = os.environ.get(SHARED_DATA_ENV)
    old = os.environ.get(DEPRECATED_SHARED_DATA_ENV)
    if old and not new:
        warnings.warn(
            f"${DEPRECATED_SHARED_DATA_ENV} is deprecated; set ${SHARED_DATA_ENV} instead",
            DeprecationWarning,
            stacklevel=3,
        )
        return old
    if old and new and Path(old).expanduser() != Path(new).expanduser():
        warnings.warn(
            f"${DEPRECATED_SHARED_DATA_ENV} ({old}) is deprecated and ignored: "
            f"${SHARED_DATA_ENV} ({new}) is set",
            DeprecationWarning,
            stacklevel=3,
        )
    return new or None


def shared_data_dir() -> Path:
    """The folder of real scans shared next to the repository (``../shared/data`` of the repo).

    ``$SURFELCORE_DATA`` overrides it (the old name ``$SURFELCORE_SHARED_DATA`` still works,
    with a ``DeprecationWarning``). Otherwise the first existing of: the folder next to
    the source tree this file lives in (``<repo>/python/surfelcore/data/_paths.py`` ->
    ``<repo>/../shared/data``, an editable install) and ``../shared/data`` from the working
    directory (an installed package run from the repository root, as CI does). The folder may
    not exist.
    """
    env = _data_env()
    if env:
        return Path(env).expanduser()
    candidates = [
        Path(__file__).resolve().parents[3] / ".." / "shared" / "data",
        Path.cwd() / ".." / "shared" / "data",
    ]
    for candidate in candidates:
        if candidate.is_dir():
            return candidate.resolve()
    return candidates[0].resolve()


def default_cache_dir() -> Path:
    """The user cache folder of surfelcore (created on first write, never inside the repo).

    ``$SURFELCORE_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/surfelcore``, else
    ``~/.cache/surfelcore``.
    """
    env = os.environ.get(CACHE_DIR_ENV)
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "surfelcore"
