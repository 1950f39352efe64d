"""The one index check of the pair sequences (``dataset[k]`` and the per-pair methods)."""

from __future__ import annotations

import numbers


def item_index(index: object, length: int, kind: str = "an integer or a slice") -> int:
    """``index`` as a position in ``[0, length)``, negative counting from the end as Python's.

    ``TypeError`` naming ``index`` for a non-integer (``kind`` says what is taken): True was
    item 1, and 1.5, '0', None or an array got the list's or NumPy's own message.
    ``IndexError`` (what ``Sequence`` iteration stops on) naming the index as passed and the
    length: -9 of 8 items was reported as "index -1". NumPy integers are integers.
    """
    if isinstance(index, bool) or not isinstance(index, numbers.Integral):
        raise TypeError(f"index must be {kind}, got {type(index).__name__}")
    position = int(index)
    if not -length <= position < length:
        raise IndexError(f"index {position} out of range for {length} pairs")
    return position % length
