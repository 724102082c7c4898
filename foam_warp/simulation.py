"""The frame loop of DESIGN.md section 1 (the paper's Algorithm 1) over the stage components.

``Simulation`` owns the FLIP solver, the screen maps, the denoiser, the foam system and
the writers. It reads as the algorithm: every step the water moves (steps 1-4); every
output frame (or every step with ``foam.every_step``) the foam is advected once per step of
that interval through the grid velocity rebuilt from the water's particles (step 12, from
what the USD cache holds: foam_warp/foam/water.py), and the water is projected, denoised, its
curvature taken and foam emitted (steps 5-11); every output frame the frame is written
(step 13).
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Callable, Iterator

import numpy as np
import warp as wp

from .screen.camera import Camera
from .screen.maps import ScreenMaps
from .sim.solver import FlipSolver

FOAM_KINDS = ["spray", "surface_foam", "bubble"]


class StageClock:
    """Wall-clock milliseconds per named stage, synchronising the device around each stage.

    Timing costs one device synchronisation per stage and frame; it is what ``run.json``
    reports as per-stage timings.
    """

    def __init__(self, device):
        self.device = device
        self.total_ms: dict[str, float] = {}
        self.calls: dict[str, int] = {}

    def __call__(self, name: str):
        clock = self

        class _Scope:
            def __enter__(self):
                wp.synchronize_device(clock.device)
                self.t0 = time.perf_counter()

            def __exit__(self, *exc):
                wp.synchronize_device(clock.device)
                dt = (time.perf_counter() - self.t0) * 1e3
                clock.total_ms[name] = clock.total_ms.get(name, 0.0) + dt
                clock.calls[name] = clock.calls.get(name, 0) + 1

        return _Scope()

    def summary(self) -> dict:
        return {
            k: {"total_ms": v, "calls": self.calls[k], "mean_ms": v / self.calls[k]}
            for k, v in self.total_ms.items()
        }


class Simulation:
    """A scene, built on one device, advanced frame by frame and written to ``output.dir``.

    ``write_outputs=False`` runs the same stages without writing files (training data).
    """

    def __init__(self, scene, scene_path: str | Path | None = None, device: str = "cpu",
                 overwrite: bool = False, write_outputs: bool = True):
        self.scene = scene
        self.scene_path = Path(scene_path) if scene_path else None
        self.device = wp.get_device(device)
        self.write_outputs = write_outputs
        self.out_dir = Path(scene.output.dir)
        self.clock = StageClock(self.device)

        scene_dir = self.scene_path.parent if self.scene_path else Path(".")
        self.solver = FlipSolver(scene, self.device, scene_dir=scene_dir)
        self.camera = Camera(scene.camera, scene.screen)
        self.screen = ScreenMaps(self.camera, scene.screen, self.solver.grid.dx,
                                 self.solver.water.capacity, self.device)
        self.denoiser = self._build_denoiser(scene.denoiser)
        self.foam = None
        if scene.foam.enabled:
            from .foam.system import FoamSystem

            self.foam = FoamSystem(scene.foam, self.solver.grid, self.camera, scene.seed, self.device,
                                   gravity=scene.fluid.gravity)
        from .foam.water import FoamWater

        self.foam_water = FoamWater(self.solver.grid, self.solver.water.capacity, self.solver.solids, self.device)

        self.frame_dt = 1.0 / scene.time.fps
        self.steps_per_frame = max(1, int(round(self.frame_dt / scene.time.dt)))
        self.step_dt = self.frame_dt / self.steps_per_frame
        self.frame = 0
        self.frame_records: list[dict] = []
        self._writer = None
        self._step_index = 0
        self.manifest_extra: dict = {}
        """Keys added to run.json's extra section (a re-run names its water cache)."""

    def _build_denoiser(self, config):
        if config.kind == "network":
            from .denoise.infer import MapDenoiser

            return MapDenoiser(config.checkpoint, str(self.device))
        return None

    # Algorithm 1, steps 5-11: screen maps, denoising, curvature, foam emission.
    def _project_and_emit(self, key: int, elapsed: float) -> None:
        """The maps from the water and, with foam, the emission of the ``elapsed`` s since the
        last one (``key``: the emission's random streams)."""
        water = self.solver.water
        self.foam_water.update_dv(water.particle_count, self.step_dt)
        with self.clock("splat"):
            self.screen.project(water.particle_x, self.foam_water.dv, water.particle_count)
        with self.clock("denoise"):
            if self.denoiser is not None:
                self.denoiser(self.screen.maps)
            else:
                self.screen.filter(self.scene.denoiser.kind)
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
        the maps and the emission."""
        fw = self.foam_water
        with self.clock("foam_field"):
            fw.rebuild(self.solver.water, self._step_index * self.step_dt)
        with self.clock("foam_advect"):
            for k in range(steps):
                fw.clock.fill_((self._step_index - (steps - 1 - k)) * self.step_dt)
                self.foam.advance(self.step_dt, fw.fields, self.solver.solids, fw.clock)
        self._project_and_emit(key, steps * self.step_dt)

    def _advance_water(self) -> None:
        """The frame's water: ``steps_per_frame`` solver steps (a re-run from a cache loads the
        frame instead, foam_warp/foam/rerun.py)."""
        for _ in range(self.steps_per_frame):
            with self.clock("flip_step"):
                self.solver.step(self.step_dt)
            self._step_index += 1
            self.foam_water.set_accelerations(self.solver.scratch.particle_dv_sum, self.solver.water.particle_count,
                                              self.step_dt)
            if self.foam is not None and self.scene.foam.every_step:
                self._foam_interval(self._step_index, 1)

    def advance_frame(self) -> dict:
        """Advances one output frame (``steps_per_frame`` steps) and returns its statistics.

        Synchronisation point: the statistics are read back once per frame.
        """
        self.frame += 1
        t0 = time.perf_counter()
        self._advance_water()
        if self.foam is None:
            self._project_and_emit(self.frame, self.frame_dt)
        elif not self.scene.foam.every_step:
            self._foam_interval(self.frame, self.steps_per_frame)
        wall_ms = (time.perf_counter() - t0) * 1e3
        stats = self.solver.frame_stats()
        record = {
            "frame": self.frame,
            "time": self.frame * self.frame_dt,
            "wall_ms": wall_ms,
            "ms_per_step": wall_ms / self.steps_per_frame,
            "particles": int(stats["particle_count"]),
            "substeps": stats["substeps"],
            "pressure_iterations": [int(i) for i in stats["pressure_iterations"]],
            "pressure_residuals": [float(r) for r in stats["pressure_residuals"]],
            "pressure_failures": int(stats["failed_solves"]),
            "emitted": int(stats["emitted"]),
            "dropped": int(stats["dropped"]),
        }
        if self.foam is not None:
            record["foam"] = self.foam.frame_stats()
        self.frame_records.append(record)
        return record

    def frames(self) -> Iterator[dict]:
        """Advances the scene one output frame at a time (without writing)."""
        while self.frame < self.scene.time.frames:
            yield self.advance_frame()

    # Step 13: the frame's files.
    def _open_writer(self):
        from .io.usd import UsdWriter

        solids = []
        for i, name in enumerate(self.solver.solids.names):
            points, counts, indices = self.solver.solids.mesh(i)
            solids.append({"name": name, "points": points, "face_vertex_counts": counts,
                           "face_vertex_indices": indices})
        return UsdWriter(
            self.out_dir, self.scene.name, fps=self.scene.time.fps, start_frame=1,
            end_frame=self.scene.time.frames, camera=self.camera.usd_camera_params(), solids=solids,
            foam_kinds=FOAM_KINDS, water_radius=0.5 * self.solver.grid.dx,
            foam_radius=0.15 * self.solver.grid.dx,
        )

    def _write_frame(self, frame: int) -> None:
        out = self.scene.output
        if out.usd:
            if self._writer is None:
                self._writer = self._open_writer()
            n = int(self.frame_records[-1]["particles"])
            water = self.solver.water
            water_np = {
                "positions": water.particle_x.numpy()[:n],
                "velocities": water.particle_v.numpy()[:n],
                "ids": water.particle_id.numpy()[:n],
                "accelerations": self.foam_water.accelerations.numpy()[:n],
            }
            foam_np = self.foam.host_arrays() if self.foam is not None else None
            t = frame * self.frame_dt
            transforms = [self.solver.solids.transform_at(i, t) for i in range(self.solver.solids.count)]
            self._writer.write_frame(frame, water_np, foam_np, transforms)
        if out.maps:
            self._write_maps(frame)
        if out.preview:
            self._write_preview(frame)

    def _write_maps(self, frame: int) -> None:
        from .io import exr

        ch = self.screen.channels()
        maps_dir = self.out_dir / "maps"
        maps_dir.mkdir(parents=True, exist_ok=True)
        exr.write_maps(maps_dir / f"{frame:04d}.exr", ch, self.camera.P)
        if self.scene.output.preview:
            mask = ch["M"] > 0
            accel = ch["Dstar"] / self.step_dt  # the acceleration the foam criterion reads
            d_hi = float(np.percentile(accel[mask], 99)) if mask.any() else 1.0
            exr.write_false_colour_png(maps_dir / f"{frame:04d}_D.png", accel, mask, 0.0, max(d_hi, 1e-6),
                                       "acceleration D*/dt (m/s^2)")
            f = ch["F"][mask]
            f_hi = max(float(np.percentile(np.abs(f), 99)) if f.size else 1.0, 1e-6)
            exr.write_false_colour_png(maps_dir / f"{frame:04d}_F.png", ch["F"], mask, -f_hi, f_hi,
                                       "mean curvature F* (1/m)")

    def _write_preview(self, frame: int) -> None:
        from .io.preview import render_preview, write_preview

        rgb = render_preview(self.camera, self.solver.water, self.foam.foam if self.foam else None, self.device)
        write_preview(self.out_dir / "preview" / f"{frame:04d}.png", rgb)

    def _write_manifest(self, done: bool) -> None:
        from .io.manifest import write_manifest

        write_manifest(
            self.out_dir / "run.json",
            scene_resolved=self.scene.resolved_dict(),
            scene_hash=self.scene.scene_hash(),
            device=f"{self.device.alias} ({self.device.name})",
            stage_timings=self.clock.summary(),
            solver_stats=self.solver_summary(),
            counts=[{k: r[k] for k in ("frame", "particles", "emitted", "dropped", "ms_per_step")}
                    | ({"foam": r["foam"]} if "foam" in r else {}) for r in self.frame_records],
            extra={"scene_path": str(self.scene_path) if self.scene_path else None,
                   "steps_per_frame": self.steps_per_frame, "step_dt": self.step_dt,
                   "grid": {"shape": list(self.solver.grid.shape), "dx": self.solver.grid.dx},
                   "complete": done} | self.manifest_extra,
        )

    def solver_summary(self) -> dict:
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
            "per_frame": [{"frame": r["frame"], "substeps": r["substeps"], "iterations": r["pressure_iterations"],
                           "residuals": r["pressure_residuals"]} for r in self.frame_records],
        }

    def run(self, progress: Callable[[dict], None] | None = None) -> list[dict]:
        """Runs every frame of the scene, writing each as it completes."""
        if self.write_outputs:
            self.out_dir.mkdir(parents=True, exist_ok=True)
        try:
            for record in self.frames():
                if self.write_outputs:
                    with self.clock("write"):
                        self._write_frame(record["frame"])
                    self._write_manifest(done=False)
                if progress is not None:
                    progress({
                        "frame": record["frame"], "ms_per_step": record["ms_per_step"],
                        "particles": record["particles"],
                        "foam": record["foam"]["foam_count"] if self.foam else 0,
                        "pressure_iterations": max(record["pressure_iterations"], default=0),
                    })
        finally:
            if self._writer is not None:
                self._writer.close()
        if self.write_outputs:
            self._write_manifest(done=True)
        return self.frame_records
