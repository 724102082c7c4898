"""Foam re-run from an earlier run's water cache (issue 11 point 4).

``python -m foam_warp.run SCENE --water-from out/dam_break --out out/dam_break_foam2 [--set foam.KEY=...]``
reads the water of the USD cache in ``--water-from`` frame by frame (positions, velocities, ids
and accelerations of /World/Water, from the frame layers the cache's root names through its
value-clip template, ``frames/NNNN.usdc``) and runs only the foam stages: the fields rebuilt from the
particles, foam advection, the maps, the denoiser, curvature, candidates and emission, with the
scene's current foam, screen, camera and denoiser settings. It writes a complete stage whose
water is the cached water. Because a full run's foam stage reads only those cached quantities
(foam_warp/foam/water.py), a re-run with unchanged settings gives the original run's foam (bit
for bit on the CPU; on CUDA within the float tolerance of P2G's atomic sums).

Refused, with one line and exit code 2: a folder without a foam_warp run.json, a USD root or
frames, a cache without water accelerations, a cache of a different scene (the water-relevant
sections of the resolved scene differ, see ``water_sections``), a different frame rate, more
frames than the cache's root names, ``foam.every_step`` (a re-run emits once per frame), writing
into the cache's own folder, and (in foam_warp/run.py) ``--resume``. A re-run writes no
checkpoints: its state is the cache's water, which a checkpoint could not resume.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import warp as wp

from foam_warp.scene.errors import UserError
from foam_warp.simulation import Simulation

WATER_SECTIONS = ("domain", "fluid", "pressure", "solids", "emitters", "forces")
"""Sections of the resolved scene that decide the water (with time.dt and time.cfl); the seed
is left out: in a re-run it only draws the foam."""


def water_sections(resolved: dict) -> dict:
    """The part of a resolved scene (``Scene.resolved_dict()``) that decides the water."""
    out = {k: resolved.get(k) for k in WATER_SECTIONS}
    out["time"] = {k: resolved.get("time", {}).get(k) for k in ("dt", "cfl")}
    return out


class WaterCache:
    """The water of a run's output folder ``folder``: its run.json, its USD root and the frame
    layers the root's value-clip template names (``frames``: frame -> layer path)."""

    def __init__(self, folder):
        from foam_warp.io.manifest import RUN_JSON, read_manifest
        from foam_warp.io.usd_layer import WATER

        self.folder = Path(folder)
        manifest = self.folder / RUN_JSON
        if not manifest.is_file():
            raise UserError(f"--water-from: {self.folder} has no {RUN_JSON} (not a foam_warp output folder)")
        self.run = read_manifest(manifest)
        if self.run is None or not isinstance(self.run.get("scene"), dict):
            raise UserError(f"--water-from: {manifest} is not a foam_warp run manifest")
        self.resolved = self.run["scene"]
        self.frames = self._clip_frames()
        self._water = WATER

    def _clip_frames(self) -> dict[int, Path]:
        """Frame -> layer of every frame the cache's root names (``foam_warp.io.usd``: a template
        ``./frames/####.usdc`` from templateStartTime to templateEndTime)."""
        from pxr import Sdf

        from foam_warp.io.usd_layer import WORLD

        root = self.folder / f"{self.resolved.get('name')}.usda"
        layer = Sdf.Layer.FindOrOpen(str(root)) if root.is_file() else None
        if layer is None:
            raise UserError(f"--water-from: {self.folder} has no readable USD root {root.name} (was output.usd off?)")
        world = layer.GetPrimAtPath(WORLD)
        clips = world.GetInfo("clips").get("default") if world is not None and world.HasInfo("clips") else None
        if not clips or "templateAssetPath" not in clips:
            raise UserError(f"--water-from: {root} names no frames (the run wrote none)")
        template = str(clips["templateAssetPath"])
        start, end = int(clips["templateStartTime"]), int(clips["templateEndTime"])
        stride = max(1, int(clips.get("templateStride", 1)))
        pad = re.search(r"#+", template)
        if pad is None:
            raise UserError(f"--water-from: {root}: clip template {template!r} has no frame number")
        return {f: (self.folder / (template[:pad.start()] + f"{f:0{len(pad.group())}d}" + template[pad.end():]))
                for f in range(start, end + 1, stride)}

    def check(self, scene, out_dir) -> None:
        """Refuses a scene this cache cannot stand in for (module docstring)."""
        where = f"--water-from {self.folder}"
        if Path(out_dir).resolve() == self.folder.resolve():
            raise UserError(f"output.dir: {out_dir} is the cache being read ({where}); pass --out to write elsewhere")
        if scene.foam.every_step:
            raise UserError(f"foam.every_step: a re-run from a water cache emits once per frame ({where}); "
                            "set foam.every_step=false")
        cached_fps = self.resolved.get("time", {}).get("fps")
        if cached_fps != scene.time.fps:
            raise UserError(f"time.fps: the scene runs at {scene.time.fps} fps, the water cache at {cached_fps} ({where})")
        ours, theirs = water_sections(scene.resolved_dict()), water_sections(self.resolved)
        from foam_warp.io.outdir import scene_changes

        differ = [c if len(c) <= 80 else c.split(" (", 1)[0] + " (differs)" for c in scene_changes(theirs, ours)]
        if differ:
            raise UserError(f"{where}: the cache was made from a different scene: " + "; ".join(differ[:6])
                            + (" ..." if len(differ) > 6 else ""))
        missing = [f for f in range(1, scene.time.frames + 1) if f not in self.frames or not self.frames[f].is_file()]
        if missing:
            last = max((f for f in self.frames if f < missing[0]), default=0)
            raise UserError(f"time.frames: {scene.time.frames} frames asked, the cache in {self.folder} lacks frame "
                            f"{missing[0]} (it ends at frame {last}: pass --frames {last} or fewer)")
        if self._sample(1, "accelerations") is None:
            raise UserError(f"{where}: the cache has no water accelerations ({self._frame_path(1)}, "
                            f"{self._water}.accelerations): re-run the water with this version of foam_warp")

    def _frame_path(self, frame: int) -> Path:
        return self.frames[frame]

    def _sample(self, frame: int, attr: str):
        from pxr import Sdf

        layer = Sdf.Layer.FindOrOpen(str(self._frame_path(frame)))
        if layer is None:
            raise UserError(f"--water-from: {self._frame_path(frame)} cannot be read as USD")
        return layer.QueryTimeSample(self._water.AppendProperty(attr), float(frame))

    def load(self, frame: int, water, accelerations) -> None:
        """Frame ``frame``'s water into ``water`` (WaterState) and ``accelerations`` ((capacity,) vec3)."""
        arrays = {}
        for attr in ("positions", "velocities", "accelerations", "ids"):
            value = self._sample(frame, attr)
            if value is None:
                raise UserError(f"--water-from: {self._frame_path(frame)} has no {self._water}.{attr}")
            arrays[attr] = np.asarray(value)
        n = len(arrays["ids"])
        for key in ("positions", "velocities", "accelerations"):
            if arrays[key].shape != (n, 3):
                raise UserError(f"--water-from: {self._frame_path(frame)}: {self._water}.{key} holds "
                                f"{len(arrays[key])} values for {n} ids")
        if n > water.capacity:
            raise UserError(f"--water-from: frame {frame} holds {n} water particles, above this scene's capacity "
                            f"{water.capacity}")
        device = water.particle_x.device
        for dst, key, dtype in ((water.particle_x, "positions", wp.vec3), (water.particle_v, "velocities", wp.vec3),
                                (accelerations, "accelerations", wp.vec3), (water.particle_id, "ids", wp.int64)):
            if n:
                src = np.ascontiguousarray(arrays[key], dtype=np.float32 if dtype is wp.vec3 else np.int64)
                wp.copy(dst, wp.array(src, dtype=dtype, device=device), count=n)
        water.particle_count.fill_(n)


class WaterFromCache(Simulation):
    """A Simulation whose water comes from ``cache`` (a WaterCache checked against ``scene``)
    instead of the solver: each frame loads the cached water, then runs the foam stages."""

    def __init__(self, scene, cache: WaterCache, scene_path=None, device: str = "cpu", profile: bool = False):
        super().__init__(scene, scene_path=scene_path, device=device, profile=profile)
        self.cache = cache
        self.manifest_extra["water_from"] = str(cache.folder)

    def checkpoint_every(self) -> int:
        """None: a re-run's state is the cache's water (module docstring)."""
        return 0

    def _advance_water(self) -> None:
        self.cache.load(self.frame, self.solver.water, self.foam_water.accelerations)
        self._step_index += self.steps_per_frame
        self.solver.time = self._step_index * self.step_dt
