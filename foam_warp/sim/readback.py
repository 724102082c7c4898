"""The frame's statistics in one device allocation, read back in one copy (docs/design.md#graphs-and-readbacks).

The water's counters (``Solver.frame_stats``), the blow-up guard's health and the foam's counters
are small device arrays that the frame loop reads once per frame. :class:`Readback` carves them
out of one device buffer (:meth:`Readback.zeros` gives typed views into it), so that one copy of
its used bytes brings all of them to the host (:meth:`Readback.read`); each part then reads its
values from that copy (:meth:`Readback.host`).

A part that gathered new values on the device since the last copy calls :meth:`Readback.mark`;
:meth:`Readback.fetch` copies only when something is marked. So in the frame loop the water's
statistics take the one copy and the guard and the foam read from it, while a script or test
that reads one part alone still gets fresh values.
"""
from __future__ import annotations

import numpy as np
import warp as wp

CAPACITY_BYTES = 1 << 16
_ALIGN = 16


class Readback:
    """Views of one device buffer of ``capacity_bytes`` and the host copy of its last read."""

    def __init__(self, device, capacity_bytes: int = CAPACITY_BYTES):
        self.device = wp.get_device(device)
        self._base = wp.zeros(-(-capacity_bytes // 8), dtype=wp.int64, device=self.device)
        self._used = 0
        self._parts: dict[int, tuple[int, int, np.dtype]] = {}   # view ptr -> (offset, count, numpy dtype)
        self._host: np.ndarray | None = None
        self._marked = True
        self.reads = 0
        """Copies made so far (one per frame in the frame loop)."""

    def zeros(self, count: int, dtype) -> wp.array:
        """A zeroed ``(count,)`` device array of ``dtype`` (a scalar type) inside the buffer."""
        dtype = {float: wp.float32, int: wp.int32}.get(dtype, dtype)   # what kernels make of them
        np_dtype = np.dtype(wp.dtype_to_numpy(dtype))
        offset = -(-self._used // _ALIGN) * _ALIGN
        end = offset + count * np_dtype.itemsize
        if end > self._base.size * 8:
            raise ValueError(f"frame statistics need {end} bytes, more than the readback's {self._base.size * 8}")
        view = wp.array(ptr=self._base.ptr + offset, dtype=dtype, shape=(count,), device=self.device)
        self._parts[view.ptr] = (offset, count, np_dtype)
        self._used = end
        self._marked = True
        return view

    def mark(self) -> None:
        """Something in the buffer changed on the device since the last read."""
        self._marked = True

    def read(self) -> None:
        """Copies the used bytes to the host (one copy; waits for the device's queued work)."""
        words = -(-self._used // 8)
        self._host = self._base[:words].numpy().view(np.uint8).copy()
        self._marked = False
        self.reads += 1

    def fetch(self) -> None:
        """:meth:`read` if anything was marked since the last one."""
        if self._marked or self._host is None:
            self.read()

    def host(self, view: wp.array) -> np.ndarray:
        """``view``'s values in the last read (a NumPy array of its dtype)."""
        offset, count, np_dtype = self._parts[view.ptr]
        return self._host[offset: offset + count * np_dtype.itemsize].view(np_dtype)
