"""A fixed-size ring of rows whose newest rows are always one contiguous numpy view.

Every row is written twice, at ``k % capacity`` and ``k % capacity + capacity``, so the last
``capacity`` rows are the slice ``[s, s + capacity)`` of a (2 capacity) x columns array: the
page reads its plot columns as views, nothing is rebuilt per frame.
"""

from __future__ import annotations

import numpy as np


class Ring:
    """The last ``capacity`` rows of ``n_cols`` floats appended; ``view()`` is (rows x columns)."""

    def __init__(self, capacity: int, n_cols: int) -> None:
        if capacity < 1 or n_cols < 1:
            raise ValueError(f"Ring: capacity {capacity} and n_cols {n_cols} must be at least 1")
        self.capacity = capacity
        self.count = 0  #: rows appended since creation (the absolute index of the next row)
        self._buf = np.zeros((2 * capacity, n_cols))

    def append(self, row) -> None:
        i = self.count % self.capacity
        self._buf[i] = row
        self._buf[i + self.capacity] = row
        self.count += 1

    def extend(self, rows: np.ndarray) -> None:
        """Append the rows of a (n x columns) array, oldest first (slices, no index arrays)."""
        cap, buf = self.capacity, self._buf
        kept = rows[-cap:]
        i = (self.count + len(rows) - len(kept)) % cap
        head = min(len(kept), cap - i)  # up to the ring's end, the rest from its start
        for at, part in ((i, kept[:head]), (0, kept[head:])):
            if len(part):
                buf[at : at + len(part)] = part
                buf[at + cap : at + cap + len(part)] = part
        self.count += len(rows)

    def __len__(self) -> int:
        return min(self.count, self.capacity)

    def view(self) -> np.ndarray:
        """The rows held, oldest first: a read-only view (valid until the next append)."""
        end = self.capacity + self.count % self.capacity
        v = self._buf[end - len(self) : end]
        v.flags.writeable = False
        return v

    def every(self, stride: int) -> np.ndarray:
        """The held rows whose absolute index is a multiple of ``stride``: a strided view whose
        rows stay the same from frame to frame (a plot of fewer points that does not shimmer)."""
        first = self.count - len(self)
        return self.view()[(-first) % stride :: stride]


__all__ = ["Ring"]
