"""Writing a file atomically: into a temporary file beside it, then renamed over it.

A reader of the file (another process, a rerun after a crash or a Ctrl-C) sees the old file or
the whole new one, never half of it. ``os.replace`` swaps the name in one step, but only within
one file system (across two it fails, and a copy would not be atomic), so the temporary file
lives in the target's own folder, not in the system's temporary folder. Its data is synced
before the rename: never a renamed empty file after a power loss. On any failure, a
``KeyboardInterrupt`` included, the temporary file is removed and the target keeps what it held.

Only the standard library: ``make_surfels``, ``write_surfels`` and the command line import this
without the extras (torch).
"""

from __future__ import annotations

import contextlib
import os
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path

__all__ = ["atomic_output", "mode_to_write"]


def mode_to_write(path: Path) -> int:
    """An existing file's permissions, else what ``open`` gives a new one (0o666 & ~umask)."""
    try:
        return stat.S_IMODE(path.stat().st_mode)
    except OSError:
        umask = os.umask(0)
        os.umask(umask)
        return 0o666 & ~umask


def _naming(exc: OSError, path: Path) -> OSError:
    """``exc`` with ``path`` as its file (not the temporary file's name, or none)."""
    return type(exc)(exc.errno, exc.strerror or str(exc), str(path))


def _names_temp(exc: OSError, tmp: Path) -> bool:
    """Whether ``exc`` is about the temporary file: it names it, or no file (a failed write)."""
    name = exc.filename
    if name is None:
        return True
    try:
        return os.path.basename(os.fsdecode(name)) == tmp.name  # a random name of its own
    except TypeError:  # a file name that is no str, bytes or path
        return False


def _discard(tmp: Path) -> None:
    with contextlib.suppress(OSError):  # the error that got us here is the one to report
        tmp.unlink(missing_ok=True)


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike[str]) -> Iterator[Path]:
    """A temporary file to write ``path``'s new content to; renamed over ``path`` at the end.

    On leaving the block normally the temporary file gets the permissions ``path`` has, or
    those ``open`` would give a new file (:func:`mode_to_write`; not ``mkstemp``'s 0600), its
    data is synced to disk, and it is renamed over ``path`` (a symlink there is replaced:
    resolve it first to write through it). On an exception in the block, or in any of those
    steps, the temporary file is removed, ``path`` is left as it was, and the exception goes on.

    The temporary file is ``.surfelcore-XXXXXXXX.tmp<suffix>`` in ``path``'s folder (which
    must exist), created empty: a short name of its own, as a name built on ``path``'s (a legal
    255 characters plus a prefix) would be too long, hidden, unique to this call (two processes
    may write the same ``path`` at once: the last rename wins), and ending in ``path``'s suffix,
    which writers that take a path read (``np.savez`` appends ``.npz`` to any other name,
    ``savefig`` takes its format from it).

    An ``OSError`` about the temporary file (creating, writing, syncing or renaming it) is
    raised as one of the same type naming ``path``, the file the caller asked for; one naming
    another file is raised as it was.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> target = pathlib.Path(tempfile.mkdtemp()) / "out.txt"
    >>> with atomic_output(target) as tmp:
    ...     _ = tmp.write_text("all or nothing")
    >>> target.read_text()
    'all or nothing'
    """
    path = Path(path)
    try:
        fd, name = tempfile.mkstemp(
            prefix=".surfelcore-", suffix=f".tmp{path.suffix}", dir=path.parent
        )
    except OSError as exc:
        raise _naming(exc, path) from None
    tmp = Path(name)
    try:
        os.close(fd)
        yield tmp
        os.chmod(tmp, mode_to_write(path))  # after the write: a read-only mode may be kept
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)  # the data, then the name
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except OSError as exc:
        _discard(tmp)
        if _names_temp(exc, tmp):
            raise _naming(exc, path) from None
        raise
    except BaseException:
        _discard(tmp)
        raise
