"""The one index check of the pair sequences (``dataset[k]`` and the per-pair methods), and
its integer rule (:func:`integer_value`), which ``PerturbedPairs``' seed shares."""

from __future__ import annotations

import operator


def _is_bool(index: object) -> bool:
    """True, np.True_ and ``torch.tensor(True)`` (whose ``__index__`` gives 1)."""
    if isinstance(index, bool):
        return True
    dtype = getattr(index, "dtype", None)  # NumPy's "bool", torch's "torch.bool"
    return dtype is not None and str(dtype).removeprefix("torch.") == "bool"


def _kind_of(value: object) -> str:
    """``value``'s type for the message; an array's or a tensor's dtype and shape too."""
    name = type(value).__name__
    dtype = getattr(value, "dtype", None)
    if dtype is None or str(dtype) == name:  # a NumPy scalar: its type names the dtype
        return name
    shape = tuple(getattr(value, "shape", ()))
    return f"{name} of dtype {dtype}" + (f", shape {shape}" if shape else "")


def integer_value(value: object, name: str, kind: str = "an integer") -> int:
    """``value`` as a Python int: whatever ``operator.index`` takes (int, NumPy integers, 0-d
    integer arrays and tensors such as ``torch.randperm(n)[i]``), except bools and arrays or
    tensors of one or more dimensions (``torch.tensor([3])`` has an ``__index__`` too); else
    ``TypeError`` naming ``name`` (``kind`` says what is taken) and the value's type, dtype
    and shape. The integer rule of :func:`item_index` and of ``PerturbedPairs``' seed."""
    out = None
    if not _is_bool(value) and getattr(value, "ndim", 0) == 0:
        try:
            out = operator.index(value)  # type: ignore[arg-type]
        except TypeError:  # no __index__, or a float array's or tensor's
            pass
    if out is None:
        raise TypeError(f"{name} must be {kind}, got {_kind_of(value)}")
    return int(out)  # an int subclass's (IntEnum) own value, as int() gave the seed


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
    position = integer_value(index, "index", kind)
    if not -length <= position < length:
        raise IndexError(f"index {position} out of range for {length} pairs")
    return position % length
