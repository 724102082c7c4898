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

A damaged cache ends cleanly too: its ``run.json`` is read defensively, and its root stage and
every frame layer the re-run needs are opened before anything runs (a damaged one is refused,
exit code 2, naming the file). A frame whose water cannot be read when its turn comes (a value
USD cannot decode, arrays of the wrong shape or not finite, more particles than the scene holds)
stops the run with :class:`CacheFrameError`: one line naming the file, exit code 1, the frames
before written, as when writing a frame fails.

The cached water is a producer of the water state like the solver (``CachedWater``, passed to
``Simulation`` as ``water_from``): the frame loop is the same, and no pressure solver, multigrid
or emitter stepping is built for it.
"""
from __future__ import annotations

import math
import re
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import warp as wp

from foam_warp.io.writer import WriterError
from foam_warp.scene.errors import UserError
from foam_warp.simulation import Simulation
from foam_warp.statistics import WaterStats

WATER_SECTIONS = ("domain", "fluid", "pressure", "solids", "emitters", "forces")
"""Sections of the resolved scene that decide the water (with time.dt and time.cfl); the seed
is left out: in a re-run it only draws the foam."""


class CacheFrameError(WriterError):
    """A frame of the water cache that cannot be read when the re-run reaches it: ``str()`` is
    ``<file>: --water-from frame N: <reason>``. Reported like a failed write (one line, exit
    code 1, the frames before stay written)."""


def water_sections(resolved: dict) -> dict:
    """The part of a resolved scene (``Scene.resolved_dict()``) that decides the water."""
    out = {k: resolved.get(k) for k in WATER_SECTIONS}
    time = resolved.get("time")
    out["time"] = {k: time.get(k) if isinstance(time, dict) else None for k in ("dt", "cfl")}
    return out


class ClipFrames(Mapping):
    """Frame -> layer path of a value-clip template (``./frames/####.usdc``) from ``start`` to
    ``end`` by ``stride``, computed on demand (a damaged root may name any range)."""

    def __init__(self, folder: Path, template: str, start: int, end: int, stride: int):
        pad = re.search(r"#+", template)
        self._folder, self._head, self._tail = folder, template[:pad.start()], template[pad.end():]
        self._digits, self._range = len(pad.group()), range(start, end + 1, stride)

    def __getitem__(self, frame: int) -> Path:
        if frame not in self._range:
            raise KeyError(frame)
        return self._folder / f"{self._head}{frame:0{self._digits}d}{self._tail}"

    def __iter__(self):
        return iter(self._range)

    def __len__(self) -> int:
        return len(self._range)

    @property
    def first(self) -> int:
        return self._range.start

    @property
    def end(self) -> int:
        """The last frame the template names (the range is not walked)."""
        return self._range[-1] if self._range else 0

    def last(self, upto: int) -> int:
        """The last frame named at or before ``upto`` (0 if none), without walking the range."""
        r = self._range
        if not r or r.start > upto:
            return 0
        return r.start + (min(upto, self.end) - r.start) // r.step * r.step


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
        if self.run is None:
            raise UserError(f"{manifest}: --water-from: not a foam_warp run manifest")
        self.resolved = self.run.get("scene")
        if not isinstance(self.resolved, dict):
            raise UserError(f"{manifest}: scene: is {type(self.resolved).__name__}, not a mapping "
                            "(--water-from reads the cache's scene from it)")
        self.name = self.resolved.get("name")
        if not isinstance(self.name, str) or not self.name or "/" in self.name or self.name in (".", ".."):
            raise UserError(f"{manifest}: scene.name: {self.name!r} is not a scene name (--water-from reads "
                            "the cache's root stage <name>.usda)")
        self.frames = self._clip_frames()
        self._water = WATER

    def _clip_frames(self) -> ClipFrames:
        """The frames the cache's root names (``foam_warp.io.usd``: a template
        ``./frames/####.usdc`` from templateStartTime to templateEndTime)."""
        from foam_warp.io.usd_layer import WORLD, LayerReadError, read_layer

        root = self.folder / f"{self.name}.usda"
        if not root.is_file():
            raise UserError(f"--water-from: {self.folder} has no USD root {root.name} (was output.usd off?)")
        try:
            layer = read_layer(root)
        except LayerReadError as e:
            raise UserError(f"{root}: --water-from root stage: {e.reason}") from None
        world = layer.GetPrimAtPath(WORLD)
        clips = world.GetInfo("clips") if world is not None and world.HasInfo("clips") else None
        clips = clips.get("default") if isinstance(clips, dict) else None
        if not isinstance(clips, dict) or "templateAssetPath" not in clips:
            raise UserError(f"{root}: --water-from root stage: names no frames (the run wrote none)")
        template = clips["templateAssetPath"]
        template = str(getattr(template, "path", template))
        times = {}
        for key, default in (("templateStartTime", None), ("templateEndTime", None), ("templateStride", 1)):
            value = clips.get(key, default)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or value != int(value):
                raise UserError(f"{root}: clips.default.{key}: {value!r} is not a whole number of frames")
            times[key] = int(value)
        if times["templateStride"] < 1:
            raise UserError(f"{root}: clips.default.templateStride: {times['templateStride']} must be >= 1")
        if re.search(r"#+", template) is None:
            raise UserError(f"{root}: clips.default.templateAssetPath: {template!r} has no frame number")
        return ClipFrames(self.folder, template, times["templateStartTime"], times["templateEndTime"],
                          times["templateStride"])

    def check(self, scene, out_dir) -> None:
        """Refuses a scene this cache cannot stand in for (module docstring), and a cache whose
        root or frame layers USD cannot open."""
        from foam_warp.io.manifest import summary_value

        where = f"--water-from {self.folder}"
        if Path(out_dir).resolve() == self.folder.resolve():
            raise UserError(f"output.dir: {out_dir} is the cache being read ({where}); pass --out to write elsewhere")
        if scene.foam.every_step:
            raise UserError(f"foam.every_step: a re-run from a water cache emits once per frame ({where}); "
                            "set foam.every_step=false")
        cached_fps = summary_value(self.resolved, "time.fps", (int, float))
        if cached_fps != scene.time.fps:
            raise UserError(f"time.fps: the scene runs at {scene.time.fps} fps, the water cache at {cached_fps} ({where})")
        ours, theirs = water_sections(scene.resolved_dict()), water_sections(self.resolved)
        from foam_warp.io.outdir import scene_changes

        differ = [c if len(c) <= 80 else c.split(" (", 1)[0] + " (differs)" for c in scene_changes(theirs, ours)]
        if differ:
            raise UserError(f"{where}: the cache was made from a different scene: " + "; ".join(differ[:6])
                            + (" ..." if len(differ) > 6 else ""))
        missing = next((f for f in range(1, scene.time.frames + 1)
                        if f not in self.frames or not self.frames[f].is_file()), None)
        if missing is not None and missing in self.frames:   # named by the root, but not there
            raise UserError(f"{self.frames[missing]}: --water-from frame {missing}: the cache's root names frames "
                            f"{self.frames.first}-{self.frames.end}, but this layer is missing or not a file "
                            "(a damaged cache)")
        if missing is not None:   # every frame before it is in the cache
            raise UserError(f"time.frames: {scene.time.frames} frames asked, the cache in {self.folder} lacks frame "
                            f"{missing} (it ends at frame {missing - 1}: pass --frames {missing - 1} or fewer)")
        from foam_warp.io.usd_layer import LayerReadError, query_sample, read_layer

        for frame in range(1, scene.time.frames + 1):
            try:
                layer = read_layer(self.frames[frame])
                if frame == 1:
                    accelerations = query_sample(layer, self._water.AppendProperty("accelerations"), 1.0)
            except LayerReadError as e:
                raise UserError(f"{self.frames[frame]}: --water-from frame {frame}: {e.reason}") from None
        if accelerations is None:
            raise UserError(f"{where}: the cache has no water accelerations ({self.frames[1]}, "
                            f"{self._water}.accelerations): re-run the water with this version of foam_warp")

    def load(self, frame: int, water, accelerations) -> None:
        """Frame ``frame``'s water into ``water`` (WaterState) and ``accelerations`` ((capacity,) vec3);
        CacheFrameError when it cannot be read (module docstring)."""
        from foam_warp.io.usd_layer import LayerReadError

        path = self.frames[frame]
        try:
            arrays = self._read_water(frame, water.capacity)
        except LayerReadError as e:
            raise CacheFrameError(f"{path}: --water-from frame {frame}: {e.reason}") from None
        except ValueError as e:
            raise CacheFrameError(f"{path}: --water-from frame {frame}: {e}") from None
        n = len(arrays["ids"])
        device = water.particle_x.device
        for dst, key, dtype in ((water.particle_x, "positions", wp.vec3), (water.particle_v, "velocities", wp.vec3),
                                (accelerations, "accelerations", wp.vec3), (water.particle_id, "ids", wp.int64)):
            if n:
                wp.copy(dst, wp.array(arrays[key], dtype=dtype, device=device), count=n)
        water.particle_count.fill_(n)

    def _read_water(self, frame: int, capacity: int) -> dict[str, np.ndarray]:
        """The water arrays of frame ``frame``, checked (ValueError saying what is wrong; LayerReadError
        when USD cannot read them)."""
        from foam_warp.io.usd_layer import query_sample, read_layer

        layer, arrays = read_layer(self.frames[frame]), {}
        for attr in ("ids", "positions", "velocities", "accelerations"):
            value = query_sample(layer, self._water.AppendProperty(attr), float(frame))
            if value is None:
                raise ValueError(f"{self._water}.{attr}: missing")
            a = np.asarray(value)
            name = f"{self._water}.{attr}"
            if attr == "ids":
                if a.ndim != 1 or (a.size and a.dtype.kind not in "iu"):
                    raise ValueError(f"{name}: expected a list of integers, got shape {a.shape} {a.dtype}")
                if len(a) > capacity:
                    raise ValueError(f"{name}: {len(a)} water particles, above this scene's capacity {capacity}")
                arrays[attr] = np.ascontiguousarray(a, dtype=np.int64)
                continue
            n = len(arrays["ids"])
            if a.shape != (n, 3) or (n and a.dtype.kind != "f"):
                raise ValueError(f"{name}: expected {n} vectors (one per id), got shape {a.shape} {a.dtype}")
            a = np.ascontiguousarray(a, dtype=np.float32)
            if n and not (np.isfinite(a.min()) and np.isfinite(a.max())):
                raise ValueError(f"{name}: {int(np.count_nonzero(~np.isfinite(a).all(axis=1)))} of {n} are not finite")
            arrays[attr] = a
        return arrays


class CachedWater:
    """The water of a cache as the frame loop's producer of the water state, in place of the solver
    (``Simulation(..., water_from=cache)``): each frame :meth:`load` copies the cached frame into
    ``water`` and the accelerations. It holds what the foam stages read of the water (the grid,
    solids, body forces, the water, the transfer scratch the fields are rebuilt with, the readback
    and the graph cache) and builds no pressure solver, multigrid or emitter stepping."""

    def __init__(self, scene, cache: WaterCache, device, scene_dir: Path | None = None):
        from foam_warp.sim.emitters import EmitterSet
        from foam_warp.sim.forces import BodyForces
        from foam_warp.sim.graph import GraphCache
        from foam_warp.sim.grid import Grid
        from foam_warp.sim.readback import Readback
        from foam_warp.sim.solids import SolidSet
        from foam_warp.sim.solver import water_capacity
        from foam_warp.sim.state import WaterState
        from foam_warp.workspace import Workspace

        self.cache = cache
        self.device = d = wp.get_device(device)
        fluid = scene.fluid
        self.grid = Grid.from_domain(scene.domain.lower, scene.domain.upper, scene.domain.resolution)
        self.gravity = tuple(float(g) for g in fluid.gravity)
        self.solids = SolidSet(scene.solids, self.grid, d, scene_dir or Path("."))
        emitters = EmitterSet(scene.emitters, self.grid, fluid.particles_per_cell, scene.seed, d)
        capacity, _ = water_capacity(scene, self.grid, self.solids, emitters)   # the full run's capacity
        self.water = WaterState.allocate(capacity, d)
        self.workspace = Workspace.allocate(self.grid, capacity, d)   # the foam's field rebuild
        self.forces = BodyForces(fluid.gravity, scene.forces, self.grid, d)
        self.readback = Readback(d)
        self._count = self.readback.zeros(1, wp.int32)
        self.graphs = GraphCache(d)
        self.time = 0.0
        """The host clock, s (the end of the frame loaded last)."""

    def load(self, frame: int, accelerations) -> None:
        """Frame ``frame``'s cached water into ``water`` and ``accelerations`` (CacheFrameError when it
        cannot be read)."""
        self.cache.load(frame, self.water, accelerations)

    def frame_stats(self) -> WaterStats:
        """The frame's water statistics in the frame's one readback copy: the particle count; no
        step, solve or emission ran."""
        wp.copy(self._count, self.water.particle_count)
        self.readback.read()
        return WaterStats(time=self.time, particle_count=int(self.readback.host(self._count)[0]),
                          capacity=self.water.capacity, substeps=[], pressure_iterations=[],
                          pressure_residuals=[], failed_solves=0, emitted=0, dropped=0)


def rerun_simulation(scene, cache: WaterCache, scene_path=None, device: str = "cpu", profile: bool = False) -> Simulation:
    """The foam re-run of ``scene`` on ``cache``'s water (module docstring)."""
    return Simulation(scene, scene_path=scene_path, device=device, profile=profile, water_from=cache)
