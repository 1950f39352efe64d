"""Fork safety: a forked child runs surfelcore's OpenMP and torch stages on one thread.

GNU libgomp does not survive ``fork()``: the child inherits the parent's bookkeeping of its
thread pool but none of its threads, so the first parallel region with more than one thread
waits forever on workers that do not exist (a hang, not an error). torch's intra-op pool (also
OpenMP on Linux) has the same problem, which is why ``register`` hung in a forked child even
with ``num_threads=1``: ``load_model`` builds the network with torch's own thread count before
``register`` sets it. A region of one thread never touches the pool, so it is safe.

``multiprocessing``'s default start method on Linux is ``fork`` and users run ``Pool.map`` over
scans, so the hook below makes that work: in a forked child every thread count the library
resolves (the default and an explicit ``num_threads`` alike) becomes 1, and torch is set to
one intra-op thread. Results do not depend on ``num_threads`` (bitwise), so this only changes
speed, and a pool of workers already uses the cores. Processes started with ``spawn`` or
``forkserver`` are fresh interpreters and keep every thread.
"""

from __future__ import annotations

import os
import sys

__all__ = ["in_forked_child", "thread_limit"]

_forked = False


def in_forked_child() -> bool:
    """True in a process made by ``os.fork()`` after surfelcore was imported."""
    return _forked


def thread_limit(num_threads: int) -> int:
    """``num_threads``, or 1 in a forked child (see the module docstring)."""
    return 1 if _forked else num_threads


def _after_fork_in_child() -> None:
    global _forked
    _forked = True
    torch = sys.modules.get("torch")  # never import torch here: it may not be wanted
    if torch is not None:
        try:
            torch.set_num_threads(1)
        except Exception:  # noqa: BLE001 - a hook must not break the fork; the worst is a slow child
            pass


os.register_at_fork(after_in_child=_after_fork_in_child)
