"""Where shared data and caches live: environment overrides first, documented defaults next."""

from __future__ import annotations

import os
from pathlib import Path

SHARED_DATA_ENV = "SURFELCORE_SHARED_DATA"
CACHE_DIR_ENV = "SURFELCORE_CACHE_DIR"


def shared_data_dir() -> Path:
    """The folder of real scans shared next to the repository (``../shared/data`` of the repo).

    ``$SURFELCORE_SHARED_DATA`` overrides it. Otherwise the first existing of: the folder next to
    the source tree this file lives in (``<repo>/python/surfelcore/data/_paths.py`` ->
    ``<repo>/../shared/data``, an editable install) and ``../shared/data`` from the working
    directory (an installed package run from the repository root, as CI does). The folder may
    not exist.
    """
    env = os.environ.get(SHARED_DATA_ENV)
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
