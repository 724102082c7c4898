"""Arrays handed to a worker process through shared memory instead of a pipe.

A frame of a paper-scale run is 50-150 MB of particle arrays; pickled through a
``ProcessPoolExecutor``'s pipe that takes hundreds of ms. Instead the writer copies the arrays
into a :class:`SharedBlock` (one ``multiprocessing.shared_memory`` segment, reused frame after
frame) and sends only its name and the layout (:meth:`SharedBlock.put`); the worker maps the
same segment (:func:`arrays_from`) and reads the arrays in place. The simulating process owns
the segments and unlinks them when the run ends (the resource tracker unlinks them if it dies).
"""
from __future__ import annotations

import os
import shutil
from multiprocessing import shared_memory

import numpy as np

_ALIGN = 64
_ATTACHED: dict[str, shared_memory.SharedMemory] = {}


def shared_memory_room() -> int:
    """Free bytes of the file system behind ``multiprocessing.shared_memory`` (``/dev/shm``)."""
    return shutil.disk_usage("/dev/shm").free if os.path.isdir("/dev/shm") else 0


class SharedBlock:
    """One shared-memory segment of ``size`` bytes for a frame's arrays."""

    def __init__(self, size: int):
        self.shm = shared_memory.SharedMemory(create=True, size=max(int(size), 1))
        self.name = self.shm.name

    def put(self, arrays: dict[str, np.ndarray]) -> dict[str, tuple[int, tuple, str]]:
        """Copies ``arrays`` in; returns the layout (name -> offset, shape, dtype)."""
        layout, offset = {}, 0
        for key, a in arrays.items():
            a = np.ascontiguousarray(a)
            end = offset + a.nbytes
            if end > self.shm.size:
                raise ValueError(f"shared block of {self.shm.size} bytes cannot hold {key} ({a.nbytes} bytes at {offset})")
            np.copyto(np.ndarray(a.shape, a.dtype, buffer=self.shm.buf, offset=offset), a)
            layout[key] = (offset, a.shape, a.dtype.str)
            offset = -(-end // _ALIGN) * _ALIGN
        return layout

    def close(self) -> None:
        self.shm.close()
        self.shm.unlink()


def arrays_from(name: str, layout: dict[str, tuple[int, tuple, str]]) -> dict[str, np.ndarray]:
    """In a worker: views of the arrays ``layout`` places in the segment ``name`` (mapped once)."""
    shm = _ATTACHED.get(name)
    if shm is None:
        shm = _ATTACHED[name] = shared_memory.SharedMemory(name=name)
    return {key: np.ndarray(shape, np.dtype(dtype), buffer=shm.buf, offset=offset)
            for key, (offset, shape, dtype) in layout.items()}
