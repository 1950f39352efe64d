"""The one index check of the pair sequences (``dataset[k]`` and the per-pair methods)."""

from __future__ import annotations

import operator


def _is_bool(index: object) -> bool:
    """True, np.True_ and ``torch.tensor(True)`` (whose ``__index__`` gives 1)."""
    if isinstance(index, bool):
        return True
    dtype = getattr(index, "dtype", None)  # NumPy's "bool", torch's "torch.bool"
    return dtype is not None and str(dtype).removeprefix("torch.") == "bool"


def _kind_of(index: object) -> str:
    """``index``'s type for the message; an array's or a tensor's dtype and shape too."""
    name = type(index).__name__
    dtype = getattr(index, "dtype", None)
    if dtype is None or str(dtype) == name:  # a NumPy scalar: its type names the dtype
        return name
    shape = tuple(getattr(index, "shape", ()))
    return f"{name} of dtype {dtype}" + (f", shape {shape}" if shape else "")


def item_index(index: object, length: int, kind: str = "an integer or a slice") -> int:
    """``index`` as a position in ``[0, length)``, negative counting from the end as Python's.

    An integer is whatever ``operator.index`` takes (int, NumPy integers, 0-d integer arrays
    and tensors such as ``torch.randperm(n)[i]``), except bools and arrays or tensors of one
    or more dimensions (``torch.tensor([3])`` has an ``__index__`` too).
    ``TypeError`` naming ``index`` for a non-integer (``kind`` says what is taken): True was
    item 1, and 1.5, '0', None or an array got the list's or NumPy's own message.
    ``IndexError`` (what ``Sequence`` iteration stops on) naming the index as passed and the
    length: -9 of 8 items was reported as "index -1".
    """
    position = None
    if not _is_bool(index) and getattr(index, "ndim", 0) == 0:
        try:
            position = operator.index(index)  # type: ignore[arg-type]
        except TypeError:  # no __index__, or a float array's or tensor's
            pass
    if position is None:
        raise TypeError(f"index must be {kind}, got {_kind_of(index)}")
    if not -length <= position < length:
        raise IndexError(f"index {position} out of range for {length} pairs")
    return position % length
