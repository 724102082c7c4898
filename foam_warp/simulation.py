"""The frame loop of docs/design.md#the-frame (the paper's Algorithm 1) over the stage components.

``Simulation`` owns the water's producer (the FLIP solver, or a re-run's cached water), the
screen maps, the denoiser, the foam system and the writers. It reads as the algorithm: every
step the water moves (steps 1-4); every output frame (or every step with ``foam.every_step``)
the foam is advected once per step of that interval through the grid velocity rebuilt from the
water's particles (step 12, from what the USD cache holds: foam_warp/foam/water.py), and the
water is projected, denoised, its curvature taken and foam emitted (steps 5-11); every output
frame the blow-up guard checks the state (``foam_warp.guard``) and the frame is handed to the
writer thread (step 13, ``foam_warp.io.frame_output``), every ``output.checkpoint_every``
frames with a checkpoint (``foam_warp.checkpoint``).

At frame 1 the run says, in one warning, when its view cannot show foam: the camera starts inside
a solid (a host check at build time), sees no water (a count of the depth map's covered nodes,
gathered into the frame's one readback at that frame only), or, with foam on, sees no foam
candidate (the foam's triangle count of that readback is 0: C* is 0 everywhere in view) in a
scene that nothing will stir later (no emitter, force field or moving solid, and the water
slower than the Weber ramp's lower end).

On CUDA the device work of a foam interval (the field rebuild; the advection steps) replays as
two CUDA graphs (``FlipSolver.graphs``), beside the water step's graph (which ends with the
water's accelerations, ``FlipSolver.step``'s ``after``): the interval's end step
is a device index set by one memset before them, and the foam's clock is computed from it on the
device. The maps, the denoiser and the emission run eagerly (the network denoiser is torch).
"""
from __future__ import annotations

import functools
import time
import warnings
from pathlib import Path
from typing import Callable, Iterator

import numpy as np
import warp as wp

from .guard import BlowUpGuard
from .kernels import frame_stats
from .kernels.solid_index import solid_index
from .screen.camera import Camera
from .screen.maps import ScreenMaps
from .sim.solver import FlipSolver
from .stage_clock import StageClock
from .statistics import FrameStats



def steps_per_frame(time_config) -> int:
    """Steps of one output frame: ``1 / fps`` over ``dt``, rounded, at least 1."""
    return max(1, int(round(1.0 / time_config.fps / time_config.dt)))


class Simulation:
    """A scene, built on one device, advanced frame by frame and written to ``output.dir``.

    ``write_outputs=False`` runs the same stages without writing files (training data).
    ``profile=True`` synchronises the device around every stage for exact stage times
    (``StageClock``).
    ``resume_frame``: continue the run in ``output.dir`` from its checkpoint of that frame
    (``foam_warp.io.outdir.prepare`` finds it and checks the scene).
    ``water_from``: a ``WaterCache`` whose frames are the water (a foam re-run,
    foam_warp/foam/rerun.py): ``solver`` is then its ``CachedWater``, not a ``FlipSolver``.
    """

    def __init__(self, scene, scene_path: str | Path | None = None, device: str = "cpu",
                 write_outputs: bool = True, resume_frame: int | None = None, profile: bool = False,
                 water_from=None):
        self.scene = scene
        self.scene_path = Path(scene_path) if scene_path else None
        self.device = wp.get_device(device)
        self.write_outputs = write_outputs
        self.out_dir = Path(scene.output.dir)
        self.clock = StageClock(self.device, profile=profile)

        scene_dir = self.scene_path.parent if self.scene_path else Path(".")
        self.cache = water_from
        """A re-run's water cache (foam_warp/foam/rerun.py), None for a run that steps the water."""
        if water_from is None:
            self.solver = FlipSolver(scene, self.device, scene_dir=scene_dir)
        else:
            from .foam.rerun import CachedWater

            self.solver = CachedWater(scene, water_from, self.device, scene_dir)
        self.camera = Camera(scene.camera, scene.screen)
        self.screen = ScreenMaps(self.camera, scene.screen, self.solver.grid.dx,
                                 self.solver.water.capacity, self.device)
        self.denoiser = self._build_denoiser(scene.denoiser)
        self.foam = None
        if scene.foam.enabled:
            from .foam.system import FoamSystem

            self.foam = FoamSystem(scene.foam, self.solver.grid, self.camera, scene.seed, self.device,
                                   gravity=scene.fluid.gravity, readback=self.solver.readback)
        from .foam.water import FoamWater

        self.foam_water = FoamWater(self.solver.grid, self.solver.water.capacity, self.solver.solids,
                                    self.solver.forces, self.solver.workspace, self.device,
                                    with_fields=self.foam is not None)

        self.writes_curvature = write_outputs and bool(scene.output.maps)
        """Step 7's F* is made only for the maps it is written to: the emission reads the crest
        curvature instead (docs/design.md#foam-emission)."""
        self.frame_dt = 1.0 / scene.time.fps
        self.steps_per_frame = steps_per_frame(scene.time)
        self.step_dt = self.frame_dt / self.steps_per_frame
        # The water's accelerations (what the cache stores for the foam) ride in the step's graph.
        self._set_accelerations = None if water_from is not None else functools.partial(
            self.foam_water.set_accelerations, self.solver.scratch.particle_dv_sum, self.solver.water.particle_count,
            self.step_dt)
        self.guard = BlowUpGuard(scene, self.solver, self.foam, self.frame_dt, self.step_dt,
                                 accelerations=self.foam_water.accelerations)
        self.frame = 0
        self.frame_records: list[dict] = []
        self.writer_ms: list[float] = []
        self.status = "new"
        self.manifest_extra: dict = {} if water_from is None else {"water_from": str(water_from.folder)}
        """Keys added to run.json's top level (a re-run names its water cache)."""
        self.resume_frame = resume_frame
        if resume_frame is not None:
            from .checkpoint import checkpoint_path, restore
            from .io.manifest import RECORDS, read_records

            restore(self, checkpoint_path(self.out_dir, resume_frame))
            # the file keeps the later records until the writer has moved the root back (FrameOutputs)
            self.frame_records = [r for r in read_records(self.out_dir / RECORDS) if int(r["frame"]) <= self.frame]
        self._step_index = self.frame * self.steps_per_frame
        """Steps done so far (the foam's clock and, with ``foam.every_step``, its emission keys)."""
        self._covered = self.solver.readback.zeros(1, wp.int32)
        """Map nodes the water covers, counted at frame 1 only (``_first_frame_warning``)."""
        self._camera_solid = self._solid_holding_camera()

    def _build_denoiser(self, config):
        if config.kind == "network":
            from .denoise.infer import MapDenoiser

            return MapDenoiser(config.checkpoint, str(self.device), shape=self.screen.maps.accel.shape)
        return None

    # Algorithm 1, steps 5-11: screen maps, denoising, curvature, foam emission.
    def _project_and_emit(self, key: int, elapsed: float) -> None:
        """The maps from the water and, with foam, the emission of the ``elapsed`` s since the
        last one (``key``: the emission's random streams)."""
        water = self.solver.water
        self.foam_water.update_dv(water, self.step_dt)
        with self.clock("splat"):
            self.screen.project(water.particle_x, self.foam_water.dv, water.particle_count)
        with self.clock("denoise"):
            if self.denoiser is not None:
                self.denoiser(self.screen.maps, self.camera)
            else:
                self.screen.filter(self.scene.denoiser.kind)
        if self.writes_curvature:
            with self.clock("curvature"):
                self.screen.curvature()
        if self.foam is not None:
            with self.clock("foam_emit"):
                self.foam.emit(self.screen.maps, self.foam_water.fields, key, elapsed, self.step_dt,
                               self.solver.solids, self.foam_water.clock)

    def _foam_interval(self, key: int, steps: int) -> None:
        """Steps 12 and 5-11 over the last ``steps`` steps, from the water's cached quantities
        only (foam_warp/foam/water.py): the fields rebuilt from the particles at the interval's
        end, the foam advected ``steps`` times through them (the solids at each step's end), then
        the maps and the emission. The first two are graphs on CUDA (module docstring)."""
        fw, dt, graphs = self.foam_water, self.step_dt, self.solver.graphs
        fw.end_step.fill_(self._step_index)   # outside the graphs: it changes every interval
        with self.clock("foam_field"):
            graphs.run(("foam_field", dt), functools.partial(fw.rebuild, self.solver.water, dt))
        with self.clock("foam_advect"):
            graphs.run(("foam_advect", steps, dt), functools.partial(self._advect_foam, steps))
        self._project_and_emit(key, steps * dt)

    def _advect_foam(self, steps: int) -> None:
        """``steps`` foam steps through the rebuilt fields, the solids at each step's end."""
        fw = self.foam_water
        for k in range(steps):
            fw.set_clock(steps - 1 - k, self.step_dt)
            self.foam.advance(self.step_dt, fw.fields, self.solver.solids, fw.clock)

    def _advance_water(self) -> None:
        """The frame's water: ``steps_per_frame`` solver steps, each ending with the water's
        accelerations (in the step's graph on CUDA), or for a re-run the cached frame."""
        if self.cache is not None:
            self.solver.load(self.frame, self.foam_water.accelerations)
            self._step_index += self.steps_per_frame
            self.solver.time = self._step_index * self.step_dt
            return
        for _ in range(self.steps_per_frame):
            with self.clock("flip_step"):
                self.solver.step(self.step_dt, after=self._set_accelerations)
            self._step_index += 1
            if self.foam is not None and self.scene.foam.every_step:
                self._foam_interval(self._step_index, 1)

    def advance_frame(self) -> dict:
        """Advances one output frame (``steps_per_frame`` steps) and returns its statistics,
        the blow-up guard's measures among them (``guard.check`` judges them).

        Synchronisation point: the statistics are read back once per frame.
        """
        self.frame += 1
        t0 = time.perf_counter()
        flip_ms_before = self.clock.total_ms.get("flip_step", 0.0)
        self._advance_water()
        if self.foam is None:
            self._project_and_emit(self.frame, self.frame_dt)
        elif not self.scene.foam.every_step:
            self._foam_interval(self.frame, self.steps_per_frame)
        self.guard.measure()
        if self.foam is not None:
            self.foam.gather_stats()
        if self.frame == 1:
            frame_stats.count_covered(self.screen.maps.mask, self._covered)
        stats = self.solver.frame_stats()  # the frame's one readback copy: its wall time ends here
        wall_ms = (time.perf_counter() - t0) * 1e3
        self.clock.flush()  # resolves this frame's events: only now is its flip_step time known
        flip_ms = self.clock.total_ms.get("flip_step", 0.0) - flip_ms_before
        record = FrameStats(
            frame=self.frame, time=self.frame * self.frame_dt, wall_ms=wall_ms,
            ms_per_step=wall_ms / self.steps_per_frame,
            flip_ms_per_step=flip_ms / self.steps_per_frame,   # the water step alone (steps 1-4)
            water=stats, health=self.guard.read(),
            foam=self.foam.frame_stats() if self.foam is not None else None,
        ).record()
        if self.frame == 1:
            message = self._first_frame_warning(record)
            if message:
                warnings.warn(f"frame 1: {message}", RuntimeWarning, stacklevel=2)
        self.frame_records.append(record)
        return record

    def _solid_holding_camera(self) -> int:
        """The index of the solid the camera starts inside (at t = 0), or -1."""
        solids = self.solver.solids
        if not solids.count:
            return -1
        return int(solid_index(solids.params, 0.0, [self.scene.camera.position], self.device)[0])

    def _first_frame_warning(self, record: dict) -> str | None:
        """Why frame 1 shows no foam, if it can be told (module docstring): the first that applies."""
        if self._camera_solid >= 0:
            i = self._camera_solid
            position = ", ".join(f"{v:.4g}" for v in self.scene.camera.position)
            return (f"camera.position [{position}] lies inside solids[{i}] ({self.solver.solids.names[i]}) at t = 0; "
                    "the maps see the water through the solid; move the camera out of it")
        if not record["particles"] and not self.scene.emitters:
            return ("the scene holds no water (fluid.blocks seeds none and no emitter adds any), so there is "
                    "nothing to simulate or foam; add a block under fluid.blocks or an emitter")
        if record["particles"] and int(self.solver.readback.host(self._covered)[0]) == 0:
            return ("the camera sees no water (its depth map is empty), so no foam can be emitted; "
                    "point camera.position and camera.look_at at the water")
        if self.foam is None:
            return None
        foam = self.scene.foam
        if foam.rate == 0 or foam.max_particles == 0:
            key = "foam.rate" if foam.rate == 0 else "foam.max_particles"
            return f"foam is enabled, but {key} is 0, so no foam can be emitted"
        if record["particles"] and record["foam"]["foam_triangles"] == 0 and self._quiet(record):
            return (f"foam is enabled, but no water in view is a foam candidate (C* is 0 everywhere: no crest "
                    f"curved beyond foam.curvature's {foam.curvature[0]:g} 1/m accelerates beyond "
                    f"foam.acceleration's {foam.acceleration[0]:g} m/s^2), and nothing in the scene will stir "
                    f"the water, so no foam is emitted")
        return None

    def _quiet(self, record: dict) -> bool:
        """Nothing will set the water moving after frame 1: no emitter, force field or moving solid,
        and the water slower than the Weber ramp's lower end. A scene that starts calm and is
        stirred later (an emitter, a paddle) gets no warning for its calm first frame."""
        from .kernels.foam_emit import SURFACE_TENSION, WATER_DENSITY, WEBER_LENGTH

        sc = self.scene
        moving = any(s.motion.type != "static" for s in sc.solids)
        slowest_foaming = (sc.foam.weber[0] * SURFACE_TENSION / (WATER_DENSITY * WEBER_LENGTH)) ** 0.5
        return not (sc.emitters or sc.forces or moving) and record["max_water_speed"] < slowest_foaming

    def frames(self) -> Iterator[dict]:
        """Advances the scene one output frame at a time (without writing or checking)."""
        while self.frame < self.scene.time.frames:
            yield self.advance_frame()

    def run(self, progress: Callable[[dict], None] | None = None) -> list[dict]:
        """Runs every frame of the scene (from the checkpoint when resuming), each checked by the
        blow-up guard and handed to the writer thread as it completes.

        Raises ``guard.BlowUp`` at a frame that blew up (nothing of it is written), and lets
        KeyboardInterrupt through; in both cases the frames before are written first and
        ``run.json`` says how the run ended (``status``)."""
        outputs = None
        if self.write_outputs:
            from .io.frame_output import FrameOutputs

            self.out_dir.mkdir(parents=True, exist_ok=True)
            self.status = "running"
            self._write_manifest()
            outputs = FrameOutputs(self, resume_frame=self.resume_frame)
        every = self.checkpoint_every()
        self.status = "interrupted"
        try:
            for record in self.frames():
                self.guard.check(record)
                if outputs is not None:
                    with self.clock("write_submit"):
                        outputs.submit(record)
                        if every and record["frame"] % every == 0:
                            outputs.submit_checkpoint(record)
                if progress is not None:
                    progress({
                        "frame": record["frame"], "flip_ms_per_step": record["flip_ms_per_step"],
                        "particles": record["particles"],
                        "foam": record["foam"]["foam_count"] if self.foam else 0,
                        "pressure_iterations": max(record["pressure_iterations"], default=0),
                    })
            self.status = "complete"
        except BaseException as e:
            from .guard import BlowUp

            if isinstance(e, BlowUp):
                self.status = "blew_up"
            elif not isinstance(e, KeyboardInterrupt):
                self.status = "failed"
            raise
        finally:
            if outputs is not None:
                try:
                    outputs.close()
                except BaseException:
                    if self.status == "complete":
                        self.status = "failed"
                    raise
                finally:   # the manifest describes the frames written, not those simulated
                    self.writer_ms = outputs.write_ms
                    self.frame_records = [r for r in self.frame_records if r["frame"] <= outputs.last_published]
                    self._write_manifest()
        return self.frame_records

    def _write_manifest(self) -> None:
        from .io.frame_output import per_frame_files, run_files
        from .io.manifest import RECORDS, write_manifest

        out = self.scene.output
        last = self.frame_records[-1] if self.frame_records else {}
        write_manifest(
            self.out_dir / "run.json",
            scene_resolved=self.scene.resolved_dict(),
            scene_hash=self.scene.scene_hash(),
            device=f"{self.device.alias} ({self.device.name})",
            stage_timings=self.stage_timings(),
            solver_stats=self.solver_summary(),
            # While running, the frames done are frames.jsonl's (run.json is not rewritten per frame).
            counts={"records": RECORDS} if self.status == "running" else {
                "frames": len(self.frame_records), "particles": last.get("particles", 0),
                "foam": last.get("foam", {}).get("foam_count", 0), "records": RECORDS},
            extra={"scene_path": str(self.scene_path) if self.scene_path else None,
                   "steps_per_frame": self.steps_per_frame, "step_dt": self.step_dt,
                   "grid": {"shape": list(self.solver.grid.shape), "dx": self.solver.grid.dx},
                   "speed_bound": {"bound": self.guard.bound, **self.guard.terms},
                   "status": self.status, "complete": self.status == "complete",
                   "outputs": {"files": run_files(out, self.scene.name),
                               "per_frame": per_frame_files(out, self.scene.name, bool(self.checkpoint_every()))}}
            | self.manifest_extra,
        )

    def checkpoint_every(self) -> int:
        """Frames between checkpoints (``output.checkpoint_every``; 0: none, and none for a re-run,
        whose state is the cache's water)."""
        return int(self.scene.output.checkpoint_every) if self.cache is None else 0

    def stage_timings(self) -> dict:
        """Milliseconds per stage (``StageClock.summary``) and the writer thread's: run.json's ``stage_timings``."""
        return self.clock.summary() | self._writer_timing()

    def _writer_timing(self) -> dict:
        """The writer thread's time per frame (beside the simulation, not in its frame time)."""
        ms = self.writer_ms
        return {"writer_thread": {"total_ms": sum(ms), "calls": len(ms), "mean_ms": sum(ms) / len(ms)}} if ms else {}

    def solver_summary(self) -> dict:
        """Pressure-solve totals over the frames so far (per frame: ``frames.jsonl``)."""
        iters = [i for r in self.frame_records for i in r["pressure_iterations"]]
        res = [x for r in self.frame_records for x in r["pressure_residuals"]]
        return {
            "preconditioner": self.scene.pressure.preconditioner,
            "tolerance": self.scene.pressure.tolerance,
            "solves": len(iters),
            "iterations_mean": float(np.mean(iters)) if iters else 0.0,
            "iterations_max": int(max(iters)) if iters else 0,
            "residual_max": float(max(res)) if res else 0.0,
            "failed_solves": int(sum(r["pressure_failures"] for r in self.frame_records)),
        }
