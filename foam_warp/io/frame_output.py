"""Step 13 of the frame loop: a frame's files, written on the writer thread from a host snapshot.

``FrameOutputs.submit`` runs on the simulation's thread: it copies the frame's particles (and
maps and preview image, when written) into a free host snapshot (:mod:`foam_warp.io.writer`) and
queues the frame. The writer thread then writes, for each frame in order, ``maps/NNNN.exr`` and
its ``_D``/``_F`` PNGs, ``preview/NNNN.png`` and ``frames/NNNN.usdc``, each atomically; when they
are all complete it hands the frame to the publisher thread, which appends the frame's record to
``frames.jsonl`` and moves the USD root's end time to the frame (each flushed to disk, off the
thread that feeds the layer workers). So nothing names a frame whose files are not complete, and after a crash the
root and the records end at the last complete frame (a kill between the append and the root's
rename leaves the records one frame ahead; both name complete files).

On CUDA the frame layers are built and exported by worker processes (:func:`layer_workers`), several
frames at once: pxr holds the GIL while it converts arrays and exports a layer (tens of ms per
million particles), which in the simulation's process would stall the thread that launches the
simulation's kernels. The writer thread copies the frame's arrays out of the snapshot into one
shared-memory block per worker (:mod:`foam_warp.io.shm`; a pipe would take hundreds of ms per
frame), hands the block to a worker and passes the frames on to the publisher strictly in order as
their layers complete (and, when it has nothing else to do, every 0.1 s). Without shared memory (an OSError creating it) the writer thread writes the layers. On the CPU,
where the simulation runs its kernels on the cores the workers would need, the writer thread
writes the layers itself.

Checkpoints (``submit_checkpoint``) go to a thread of their own, which saves one once every frame up
to it is published, while the frames after it go on being written.
"""
from __future__ import annotations

import collections
import contextlib
import os
import threading
import time
from pathlib import Path

import numpy as np

from ..sim_state import FOAM_KINDS  # the USD prototype names, in kind order (foam.foam_kind indexes them)
from .exr import MAP_CHANNELS
from .manifest import RECORDS, append_record, keep_records
from .writer import BackgroundWriter, HostSnapshots

MAX_LAYER_WORKERS = 8
"""Most worker processes writing USD frame layers on CUDA (see the module docstring and
:func:`layer_workers`)."""
WATER_ARRAYS = ("positions", "velocities", "ids", "accelerations")
"""Water arrays of a frame, by ``write_frame_layer``'s key (snapshot ``water.<key>``; sources:
:func:`water_arrays`)."""
FOAM_ARRAYS = {"positions": "foam_x", "velocities": "foam_v", "ids": "foam_id", "kinds": "foam_kind",
               "age": "foam_age", "lifetime": "foam_lifetime"}
"""Foam arrays of a frame: key -> ``FoamState`` field (snapshot ``foam.<key>``; age and lifetime
become the instances' scales)."""


def water_arrays(sim) -> dict:
    """``WATER_ARRAYS``' device arrays in ``sim``: the water particles' x, v and ids, and the
    accelerations the foam stage computed from their last step (``FoamWater``)."""
    w = sim.solver.water
    return {"positions": w.particle_x, "velocities": w.particle_v, "ids": w.particle_id,
            "accelerations": sim.foam_water.accelerations}


def layer_workers(device) -> int:
    """Worker processes for the USD frame layers of a run on ``device`` (a Warp device or its
    name, ``cpu`` / ``cuda:N``): the environment variable
    ``FOAM_WARP_LAYER_WORKERS`` if set (0: the writer thread writes them), else on a GPU half the
    CPUs this process may use, from 2 to ``MAX_LAYER_WORKERS``, and none on the CPU.

    A paper-scale layer (1.6M water particles, 58 MB) costs pxr 210-360 ms of one core (numpy to
    ``Vt`` conversion and export, about half each; H100 hosts, ``benchmarks.writer_layer``), and
    eight workers write one every 61-103 ms there, about the disk's fsynced rate: more workers
    would not be faster on such a disk."""
    value = os.environ.get("FOAM_WARP_LAYER_WORKERS")
    if value is not None:
        try:
            return max(0, int(value))
        except ValueError:
            from ..scene.errors import UserError

            raise UserError(f"FOAM_WARP_LAYER_WORKERS: expected a whole number, got {value!r}") from None
    is_cuda = device.startswith("cuda") if isinstance(device, str) else device.is_cuda
    if not is_cuda:
        return 0
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 2)
    return max(2, min(MAX_LAYER_WORKERS, cpus // 2))


def per_frame_files(output, name: str, checkpoints: bool) -> list[str]:
    """Patterns (``str.format(frame=k)``) of the files frame k of a run with ``output`` writes."""
    out = []
    if output.usd:
        out.append("frames/{frame:04d}.usdc")
    if output.maps:
        out += ["maps/{frame:04d}.exr"] + (["maps/{frame:04d}_D.png", "maps/{frame:04d}_F.png"] if output.preview else [])
    if output.preview:
        out.append("preview/{frame:04d}.png")
    if checkpoints:
        out.append("checkpoints/{frame:04d}.npz")
    return out


def run_files(output, name: str) -> list[str]:
    """The files a run writes once (relative to ``output.dir``)."""
    out = ["run.json", RECORDS]
    if output.usd:
        out += [f"{name}.usda", f"{name}.topology.usda", "frames/manifest.usda"]
    return out


class FrameOutputs:
    """The writer of one simulation's frames (``sim``: a ``Simulation``); see the module docstring.

    ``resume_frame``: the frame a resumed run continues after (its USD frames up to it are kept).
    """

    def __init__(self, sim, resume_frame: int | None = None):
        self.sim = sim
        self.output = sim.scene.output
        self.out_dir = Path(self.output.dir)
        self.device = sim.device
        self.records_path = self.out_dir / RECORDS
        templates = {f"water.{k}": a for k, a in water_arrays(sim).items()}
        if sim.foam is not None:
            templates |= {f"foam.{k}": getattr(sim.foam.foam, a) for k, a in FOAM_ARRAYS.items()}
        if self.output.maps:
            templates |= {f"map_{c}": a for c, a in sim.screen.channel_arrays().items()}
        self._preview = None
        if self.output.preview:
            from .preview import draw_preview

            self._preview = lambda: draw_preview(sim.camera, sim.solver.water, sim.foam.foam if sim.foam else None,
                                                 sim.device).rgb
            templates["preview"] = self._preview()
        if not self.output.usd:     # only what the files written need
            templates = {k: v for k, v in templates.items() if k.startswith(("map_", "preview"))}
        self.usd = self._open_usd(resume_frame) if self.output.usd else None
        if resume_frame is not None:
            # Right after the root stopped naming the frames past the checkpoint: a kill between the
            # two leaves the records ahead of the root, as one between a frame's append and its root.
            keep_records(self.records_path, resume_frame)
        self._pool = None
        self._blocks: collections.deque = collections.deque()      # free shared-memory blocks
        self._all_blocks: list = []
        workers = layer_workers(self.device) if self.usd is not None else 0
        if workers:
            workers = self._start_workers(workers, templates)
        self._max_inflight = max(workers, 1)
        self._inflight: collections.deque = collections.deque()   # (frame, layer future or None, record, t0, block)
        if resume_frame is not None:   # after the root stopped naming the frames past the checkpoint
            from .outdir import earlier_run, remove_run_files

            remove_run_files(self.out_dir, earlier_run(self.out_dir) or {}, after_frame=resume_frame,
                             keep_usd_frames=True)
        self.snapshots = HostSnapshots(templates, self.device)
        self._published = threading.Condition()   # notified as last_published moves
        self._publisher = BackgroundWriter(depth=64, name="foam_warp-publisher")
        self.writer = BackgroundWriter(idle=lambda: self._reap(0))   # when idle, hands on finished layers
        self._ckpt_snapshots = self._ckpt_writer = None   # made at the first checkpoint
        self.last_published = resume_frame or 0
        self.write_ms: list[float] = []
        """Per frame, ms from the writer thread taking the frame to publishing it."""

    def _start_workers(self, workers: int, templates: dict) -> int:
        """Starts the layer-writing processes, one shared-memory block each (sized for the particle
        arrays at capacity), as many of ``workers`` as ``/dev/shm`` has room for; none, and the
        layers written here, if not one fits or shared memory fails. Returns how many started."""
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        from .shm import SharedBlock, shared_memory_room
        from .usd_layer import ignore_signals

        # The particle arrays at capacity: foam kinds and scales take the bytes of its ages and lifetimes.
        size = sum(a.capacity for k, a in templates.items() if k.startswith(("water.", "foam."))) + 64 * len(templates)
        try:
            room = shared_memory_room()
            fit = int(room // (1.1 * size))   # a tmpfs past its size kills the process (SIGBUS)
            if fit < 1:
                raise OSError(f"{room / 2**20:.0f} MiB free in /dev/shm, {size / 2**20:.0f} MiB needed")
            if fit < workers:
                import warnings

                warnings.warn(f"/dev/shm has room for {fit} of {workers} USD writer processes "
                              f"({room / 2**20:.0f} MiB free, {size / 2**20:.0f} MiB each); using {fit}",
                              RuntimeWarning, stacklevel=3)
                workers = fit
            self._all_blocks = [SharedBlock(size) for _ in range(workers)]
        except OSError as e:
            import warnings

            warnings.warn(f"no shared memory for the USD writer processes ({e}); writing the layers in the "
                          "simulation's process", RuntimeWarning, stacklevel=3)
            for b in self._all_blocks:
                b.close()
            self._all_blocks = []
            return 0
        self._blocks.extend(self._all_blocks)
        self._pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                                         initializer=ignore_signals)
        for _ in range(workers):   # every worker starts (and imports pxr) now, not at the first frames
            self._pool.submit(time.sleep, 0)
        return workers

    def _open_usd(self, resume_frame):
        from .usd import UsdWriter

        sim = self.sim
        solids = []
        for i, name in enumerate(sim.solver.solids.names):
            points, counts, indices = sim.solver.solids.mesh(i)
            solids.append({"name": name, "points": points, "face_vertex_counts": counts,
                           "face_vertex_indices": indices})
        return UsdWriter(
            self.out_dir, sim.scene.name, fps=sim.scene.time.fps, start_frame=1,
            camera=sim.camera.usd_camera_params(), solids=solids, foam_kinds=FOAM_KINDS,
            water_radius=0.5 * sim.solver.grid.dx, foam_radius=0.15 * sim.solver.grid.dx,
            resume=resume_frame is not None, last_frame=resume_frame,
        )

    def submit(self, record: dict) -> None:
        """Snapshots frame ``record["frame"]`` (the state the simulation holds now) and queues it."""
        sim = self.sim
        frame = int(record["frame"])
        snap = self.snapshots.acquire(self.writer)
        sources = {}
        if "water.positions" in self.snapshots.names:
            n = int(record["particles"])
            sources |= {f"water.{k}": (a, n) for k, a in water_arrays(sim).items()}
        if "foam.positions" in self.snapshots.names:
            m = int(record["foam"]["foam_count"])
            sources |= {f"foam.{k}": (getattr(sim.foam.foam, a), m) for k, a in FOAM_ARRAYS.items()}
        if self.output.maps:
            sources |= {f"map_{c}": (a, None) for c, a in sim.screen.channel_arrays().items()}
        if self._preview is not None:
            sources["preview"] = (self._preview(), None)
        try:
            snap.fill(sources, self.device)
        except BaseException:
            self.snapshots.release(snap)
            raise
        t = frame * sim.frame_dt
        transforms = [sim.solver.solids.transform_at(i, t) for i in range(sim.solver.solids.count)]
        self.writer.submit(self._write, frame, snap, transforms, dict(record),
                           on_done=lambda: self.snapshots.release(snap))

    def submit_checkpoint(self, record: dict) -> None:
        """Snapshots the whole state of the simulation at frame ``record["frame"]`` (the current
        one; particle arrays up to their live counts) into the checkpoint's host memory and
        queues it (:mod:`foam_warp.checkpoint`); waits while the previous checkpoint is still being saved."""
        from ..sim_state import SimState

        state = SimState(self.sim)
        arrays = state.arrays
        if self._ckpt_writer is None:
            self._ckpt_snapshots = HostSnapshots(arrays, self.device, slots=1)
            self._ckpt_writer = BackgroundWriter(depth=1, name="foam_warp-checkpoint")
        snap = self._ckpt_snapshots.acquire(self._ckpt_writer)
        try:
            counts = state.live_counts(record)
            snap.fill({k: (a, counts.get(k)) for k, a in arrays.items()}, self.device)
        except BaseException:
            self._ckpt_snapshots.release(snap)
            raise
        self._ckpt_writer.submit(self._save_checkpoint, self.sim.frame, snap, state.host(),
                                 on_done=lambda: self._ckpt_snapshots.release(snap))

    def _save_checkpoint(self, frame: int, snap, scalars: dict) -> None:
        """On the checkpoint thread: waits until every frame up to ``frame`` is published, so that
        a checkpoint on disk always follows complete frames (``--resume`` keeps them), while the
        writer thread goes on with the frames after it; none is saved if the writer stopped first."""
        from ..checkpoint import write_checkpoint

        with self._published:
            while self.last_published < frame:
                if self.writer.failed or self._publisher.stopped:   # nothing more will be published
                    return
                self._published.wait(0.1)
        write_checkpoint(self.out_dir, frame, {k: snap.view(k) for k in snap.buffers} | scalars)

    def close(self) -> None:
        """Writes every queued frame, joins the writer thread and the layer workers; re-raises
        the first error."""
        try:
            if not self.writer.closed:
                try:
                    self.writer.submit(self._reap, None)
                finally:
                    try:
                        self.writer.close()
                    finally:
                        try:
                            self._publisher.close()
                        finally:
                            if self._ckpt_writer is not None:
                                self._ckpt_writer.close()
            self.writer.check()
            self._publisher.check()
        finally:
            if self._pool is not None:
                self._pool.shutdown(wait=True, cancel_futures=True)
            for block in self._all_blocks:
                block.close()
            if self.usd is not None:
                self.usd.close()

    # --- on the writer thread ---
    def _write(self, frame: int, snap, transforms: list, record: dict) -> None:
        try:
            self._write_frame(frame, snap, transforms, record)
        except BaseException:
            # The frames before this one whose files complete are published first; a later
            # layer's error is not reported over this one.
            with contextlib.suppress(Exception):
                self._reap(None)
            raise

    def _write_frame(self, frame: int, snap, transforms: list, record: dict) -> None:
        t0 = time.perf_counter()
        if self.output.maps:
            self._write_maps(frame, {c: snap.view(f"map_{c}") for c in MAP_CHANNELS})
        if self._preview is not None:
            from .preview import write_preview

            write_preview(self.out_dir / "preview" / f"{frame:04d}.png", snap.view("preview"))
        layer = block = None
        if self.usd is not None:
            water, foam = self._water(snap), self._foam(snap)
            if self._pool is None:
                self.usd.write_layer(frame, water, foam, transforms)
            else:            # copied into shared memory: the snapshot goes back when this job returns
                from .usd_layer import write_shared_frame_layer

                while not self._blocks:
                    self._reap(1)
                block = self._blocks.popleft()
                arrays = {f"water.{k}": v for k, v in water.items()}
                arrays |= {f"foam.{k}": v for k, v in (foam or {}).items()}
                layout = block.put(arrays)
                layer = self._pool.submit(write_shared_frame_layer, self.usd.layer_spec, frame, block.name, layout,
                                          transforms)
        self._inflight.append((frame, layer, record, t0, block))
        self._reap(len(self._inflight) - self._max_inflight)

    def _reap(self, at_least: int | None) -> None:
        """Hands the oldest frames whose layers are complete to the publisher thread (in order,
        freeing their shared-memory blocks), waiting for the oldest ``at_least`` of them (None:
        all, at close). A worker's error is raised here, after the frames before it are handed on."""
        while self._inflight:
            frame, layer, record, t0, block = self._inflight[0]
            if layer is not None:
                if at_least is not None and at_least <= 0 and not layer.done():
                    break
                layer.result()
                self._blocks.append(block)
            self._inflight.popleft()
            self._publisher.submit(self._publish, frame, record, t0)
            if at_least is not None:
                at_least -= 1

    # --- on the publisher thread ---
    def _publish(self, frame: int, record: dict, t0: float) -> None:
        """Publishes a complete frame: its record first, then the root's end time (each flushed
        to disk; here, so that those fsyncs never hold up the feeding of the layer workers)."""
        append_record(self.records_path, record)
        if self.usd is not None:
            self.usd.publish(frame)
        with self._published:
            self.last_published = frame
            self._published.notify_all()
        self.write_ms.append((time.perf_counter() - t0) * 1e3)

    @staticmethod
    def _water(snap) -> dict:
        return {k: snap.view(f"water.{k}") for k in WATER_ARRAYS}

    @staticmethod
    def _foam(snap) -> dict | None:
        if "foam.positions" not in snap.buffers:
            return None
        from ..foam.system import foam_scales

        foam = {k: snap.view(f"foam.{k}") for k in FOAM_ARRAYS}
        foam["scales"] = foam_scales(foam.pop("age"), foam.pop("lifetime"))
        return foam

    def _write_maps(self, frame: int, ch: dict[str, np.ndarray]) -> None:
        from . import exr

        maps_dir = self.out_dir / "maps"
        maps_dir.mkdir(parents=True, exist_ok=True)
        exr.write_maps(maps_dir / f"{frame:04d}.exr", ch, self.sim.camera.P)
        if self.output.preview:
            mask = ch["M"] > 0
            accel = ch["Dstar"] / self.sim.step_dt  # the acceleration the foam criterion reads
            d_hi = float(np.percentile(accel[mask], 99)) if mask.any() else 1.0
            exr.write_false_colour_png(maps_dir / f"{frame:04d}_D.png", accel, mask, 0.0, max(d_hi, 1e-6),
                                       "acceleration D*/dt (m/s^2)")
            f = ch["F"][mask]
            f_hi = max(float(np.percentile(np.abs(f), 99)) if f.size else 1.0, 1e-6)
            exr.write_false_colour_png(maps_dir / f"{frame:04d}_F.png", ch["F"], mask, -f_hi, f_hi,
                                       "mean curvature F* (1/m)")
