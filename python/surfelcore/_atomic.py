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
import secrets
import stat
from collections.abc import Iterator
from pathlib import Path

__all__ = ["atomic_output"]

_TEMP_TRIES = 100  # names drawn before giving up (mkstemp's own bound is larger, never reached)


def _create_temp(folder: Path, suffix: str) -> tuple[Path, int]:
    """A new empty file ``.surfelcore-XXXXXXXX.tmp<suffix>`` in ``folder`` (created, never
    opened over an existing one) and the mode ``open`` gives a new file there.

    Created with mode 0o666 so that the kernel applies the process's umask: its mode then *is*
    what ``open`` would give. (Reading the umask with ``os.umask(0)`` and setting it back, as
    this did, left a moment in which a file or folder any other thread created got 0o666 /
    0o777.) The file is then made 0o600 while it is written."""
    for _ in range(_TEMP_TRIES):
        tmp = folder / f".surfelcore-{secrets.token_hex(4)}.tmp{suffix}"
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o666)
        except FileExistsError:
            continue
        try:
            new_mode = stat.S_IMODE(os.fstat(fd).st_mode)
            os.fchmod(fd, 0o600)
        except BaseException:
            os.close(fd)
            _discard(tmp)
            raise
        os.close(fd)
        return tmp, new_mode
    raise FileExistsError(17, f"no free temporary name after {_TEMP_TRIES} tries", str(folder))


def _naming(exc: OSError, path: Path) -> OSError:
    """``exc`` with ``path`` as its file (not the temporary file's name, or none); as it is
    when it has no errno to build one from (``OSError("message")``)."""
    if exc.errno is None:
        return exc
    try:
        return type(exc)(exc.errno, exc.strerror or str(exc), str(path))
    except TypeError:  # a subclass with a constructor of its own
        return OSError(exc.errno, exc.strerror or str(exc), str(path))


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


def _finish(tmp: Path, mode: int) -> None:
    """Sync ``tmp``'s data, then give it ``mode``: in that order, so that a mode without the
    owner's read bit (0o200, 0o000: kept from an existing target) does not lock us out."""
    fd = os.open(tmp, os.O_RDONLY | os.O_CLOEXEC)
    try:
        os.fsync(fd)  # the data, then the name
        os.fchmod(fd, mode)
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike[str]) -> Iterator[Path]:
    """A temporary file to write ``path``'s new content to; renamed over ``path`` at the end.

    On leaving the block normally the temporary file's data is synced to disk, it gets the
    permissions ``path`` has, or those ``open`` would give a new file (not the 0o600 it is
    written with), and it is renamed over ``path`` (a symlink there is replaced:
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
        tmp, new_mode = _create_temp(path.parent, path.suffix)
    except OSError as exc:
        raise _naming(exc, path) from None
    try:
        yield tmp
        try:
            mode = stat.S_IMODE(path.stat().st_mode)  # an existing file's permissions
        except OSError:
            mode = new_mode
        _finish(tmp, mode)
        os.replace(tmp, path)
    except OSError as exc:
        _discard(tmp)
        if _names_temp(exc, tmp):
            raise _naming(exc, path) from None
        raise
    except BaseException:
        _discard(tmp)
        raise
