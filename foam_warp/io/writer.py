"""Writing beside the simulation: host snapshots of a frame and one writer thread (docs/design.md#writer-threads-and-layer-workers).

The frame loop copies what a frame writes (particles, maps, the preview image) from the device
into one of two preallocated host snapshots (:class:`HostSnapshots`; pinned memory on CUDA, so
the copies are asynchronous on the device's stream and an event marks their end) and hands the
snapshot to :class:`BackgroundWriter`, whose one thread writes the files in submission order
while the simulation computes the next frame. The queue is bounded: when the writer falls two
frames behind, the simulation waits for it. An error on the writer thread is raised again on
the simulation's thread at its next submit or at close; close drains the queue and joins the
thread (also after Ctrl-C, so every frame already simulated is written before the process ends).
"""
from __future__ import annotations

import queue
import threading
import time
from typing import Callable

import warp as wp

QUEUE_DEPTH = 2
"""Jobs (frames, checkpoints) that may wait for the writer; also the number of host snapshots."""
_POLL_S = 0.1
_EVENT_POLL_S = 2e-4


class WriterError(RuntimeError):
    """The writer thread stopped on an error (the original is its ``__cause__``)."""


class Snapshot:
    """One set of host buffers (name -> host ``wp.array`` shaped like its device source) and
    the counts and device event of the copies last made into it."""

    def __init__(self, buffers: dict[str, wp.array]):
        self.buffers = buffers
        self.counts: dict[str, int] = {}
        self.event = None

    def fill(self, sources: dict[str, tuple[wp.array, int | None]], device) -> None:
        """Copies the first ``count`` entries (``None``: all) of each named device array in.

        On CUDA the copies are queued on the device's stream and ``event`` marks their end;
        on the CPU they are done on return (``.numpy()`` of a CPU array is a view, hence a copy)."""
        self.counts = {}
        for name, (src, count) in sources.items():
            dst = self.buffers[name]
            if count is None:          # the whole array (maps, images, checkpoints)
                if src.size:
                    wp.copy(dst, src)
                n = src.shape[0]
            else:                      # the live head of a 1D particle array
                n = int(count)
                if n:
                    wp.copy(dst, src, count=n)
            self.counts[name] = n
        device = wp.get_device(device)
        self.event = wp.get_stream(device).record_event() if device.is_cuda else None

    def view(self, name: str):
        """The copied rows of ``name`` as a NumPy view of the host buffer (valid until released).
        Waits for the copies first (the writer thread calls this).

        It polls the event instead of ``wp.synchronize_event``, which refuses while any thread
        captures a graph on the device: the simulation's thread captures its step graphs while
        this thread writes the frames before, and Warp's thread-local capture mode allows other
        threads to query events meanwhile."""
        if self.event is not None:
            while not self.event.is_complete:
                time.sleep(_EVENT_POLL_S)
            self.event = None
        return self.buffers[name].numpy()[: self.counts[name]]


class HostSnapshots:
    """``slots`` preallocated :class:`Snapshot` s for device arrays like ``templates`` (name ->
    device array). Host memory is pinned when the device is a GPU."""

    def __init__(self, templates: dict[str, wp.array], device, slots: int = QUEUE_DEPTH):
        self.device = wp.get_device(device)
        pinned = self.device.is_cuda
        self.names = set(templates)
        self._free: queue.Queue[Snapshot] = queue.Queue()
        for _ in range(slots):
            self._free.put(Snapshot({name: wp.empty(a.shape, dtype=a.dtype, device="cpu", pinned=pinned)
                                     for name, a in templates.items()}))

    def acquire(self, writer: "BackgroundWriter") -> Snapshot:
        """A free snapshot; waits while the writer holds them all (re-raising its error, if any)."""
        while True:
            writer.check()
            try:
                return self._free.get(timeout=_POLL_S)
            except queue.Empty:
                continue

    def release(self, snapshot: Snapshot) -> None:
        self._free.put(snapshot)


class BackgroundWriter:
    """One thread running submitted jobs (callables) in order; at most ``depth`` wait."""

    def __init__(self, depth: int = QUEUE_DEPTH, name: str = "foam_warp-writer", idle: Callable | None = None):
        """``idle``: called on the thread every ``_POLL_S`` while no job waits (its error is the writer's)."""
        self._jobs: queue.Queue = queue.Queue(maxsize=depth)
        self._idle = idle
        self._error: BaseException | None = None
        self._closed = False
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while True:
            try:
                job = self._jobs.get(timeout=_POLL_S) if self._idle is not None else self._jobs.get()
            except queue.Empty:
                try:
                    if self._error is None:
                        self._idle()
                except BaseException as e:  # noqa: BLE001 - handed to the main thread
                    self._error = e
                continue
            if job is None:
                return
            fn, args, on_done = job
            try:
                if self._error is None:   # after an error the remaining jobs are dropped
                    fn(*args)
            except BaseException as e:  # noqa: BLE001 - handed to the main thread
                self._error = e
            finally:
                if on_done is not None:
                    on_done()

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def failed(self) -> bool:
        """Whether a job (or the idle callback) raised: the later jobs are dropped."""
        return self._error is not None

    @property
    def stopped(self) -> bool:
        """Whether the thread stopped on an error or has ended (after :meth:`close`)."""
        return self._error is not None or not self._thread.is_alive()

    def check(self) -> None:
        """Raises :class:`WriterError` (from the writer's exception) if the writer stopped on one."""
        if isinstance(self._error, WriterError):   # a writer it submits to stopped (the publisher)
            raise self._error
        if self._error is not None:
            raise WriterError(f"writing outputs failed: {self._error}") from self._error

    def submit(self, fn: Callable, *args, on_done: Callable | None = None) -> None:
        """Queues ``fn(*args)`` (then ``on_done()``, also after an error); waits while the queue is full."""
        if self._closed:
            raise RuntimeError("the writer is closed")
        while True:
            self.check()
            try:
                self._jobs.put((fn, args, on_done), timeout=_POLL_S)
                return
            except queue.Full:
                continue

    def close(self) -> None:
        """Runs the queued jobs, stops and joins the thread (idempotent); re-raises its error."""
        if not self._closed:
            self._closed = True
            self._jobs.put(None)
            self._thread.join()
        self.check()
