"""The scene file schema (docs/scenes.md): strict pydantic models, one per section (the
solids, emitters and forces, and their motion, in ``objects``; the value types in ``fields``).

Strict means: unknown keys are errors, a number is never read from a string (an int is
accepted where a float is expected), booleans are only ``true``/``false``, non-finite
numbers are rejected, strings hold no control characters, and every range below is checked:
every number has a lower and an upper bound (``fields``: ``MAX_MAGNITUDE``, ``MIN_TOLERANCE``,
...), so no finite value overflows, loses itself in float32 rounding, hangs a kernel or exhausts
memory before the memory check (``foam_warp.device``) sees it. Vectors are lists of three numbers
in SI units with y up. Everything has a default except ``name`` and ``domain``. A solid may
cross the domain's walls (they clip it as they clip the water); water blocks and emitters must
lie inside.

Shape- and type-specific keys (a box's ``size``, a rotation's ``angular_velocity``) are
required where they apply and rejected where they do not; optional ones are filled in, so
the validated scene is fully resolved: :meth:`Scene.resolved_dict` is what ran, and it
validates again to the same scene.
"""
from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import Annotated, Literal, Optional

import numpy as np
from pydantic import Field, ValidationInfo, model_validator

from ..sim.grid import Grid
from ..sim.obj import ObjError
from .fields import (MAX_DEPTH_RATIO, MAX_FILTER_SIZE, MAX_FOAM_RATE, MAX_FOV_DEG, MAX_FRAMES, MAX_LIST,
                     MAX_MAGNITUDE, MAX_MAP_NODES, MAX_NAME, MAX_PARTICLES, MAX_SCREEN_PIXELS, MAX_SEED,
                     MAX_SPLAT_RADIUS_CELLS, MAX_STEPS_PER_FRAME, MAX_TIME, MAX_WEBER, MIN_CELL_PER_COORDINATE,
                     MIN_DEPTH_RATIO, MIN_DURATION, MIN_EXTENT, MIN_FOV_DEG, MIN_NEAR, MIN_SPLAT_RADIUS_CELLS,
                     MIN_TOLERANCE, REQUIRED, Direction, InvalidAt, Length, StrictModel, Text, Vec3, check_variant,
                     _fixed_list)
from .objects import EmitterConfig, ForceConfig, SolidConfig



class TimeConfig(StrictModel):
    """Time stepping and output frames."""

    dt: float = Field(1.0 / 60.0, gt=0, description="step length (s); each step is split into CFL-limited substeps; at most one frame")
    fps: float = Field(30.0, ge=1e-3, le=10_000, description="output frames per second")
    frames: int = Field(48, ge=1, le=MAX_FRAMES, description="number of output frames")
    cfl: float = Field(1.0, ge=0.01, le=100, description="CFL number: a substep moves the fastest particle at most cfl cells")

    @model_validator(mode="after")
    def _step_within_frame(self):
        if self.dt > 1.0 / self.fps * (1.0 + 1e-9):
            raise InvalidAt(("dt",), f"must be <= the frame time 1/fps = {1.0 / self.fps:.6g} (got {self.dt:g})")
        if 1.0 / self.fps / self.dt > MAX_STEPS_PER_FRAME:
            raise InvalidAt(("dt",), f"must be >= 1/fps / {MAX_STEPS_PER_FRAME:,} = {1.0 / self.fps / MAX_STEPS_PER_FRAME:.3g}"
                                     f" (at most {MAX_STEPS_PER_FRAME:,} steps per frame; got {self.dt:g})")
        return self


class DomainConfig(StrictModel):
    """The simulated box; particles never leave it."""

    lower: Vec3 = Field((0.0, 0.0, 0.0), description="lower corner (m)")
    upper: Vec3 = Field(description="upper corner (m)")
    resolution: int = Field(64, ge=4, le=1024, description="grid cells along the longest axis; dx = longest extent / resolution")

    @model_validator(mode="after")
    def _positive_extent(self):
        for a in range(3):
            if self.upper[a] < self.lower[a] + MIN_EXTENT:
                raise InvalidAt(("upper", a), f"must be >= lower[{a}] + {MIN_EXTENT:g} m = {self.lower[a] + MIN_EXTENT:g}"
                                              f" (got {self.upper[a]:g})")
        dx = max(u - l for l, u in zip(self.lower, self.upper)) / self.resolution
        farthest = max(abs(c) for c in (*self.lower, *self.upper))
        if dx < MIN_CELL_PER_COORDINATE * farthest:
            raise InvalidAt(("resolution",), f"gives cells of {dx:.3g} m, too small for float32 positions "
                                             f"{farthest:g} m from the origin (cells there must be >= "
                                             f"{MIN_CELL_PER_COORDINATE * farthest:.3g} m); lower the resolution or "
                                             "move the domain nearer the origin")
        return self


class FluidBlock(StrictModel):
    """Water present at the start: a box (lower, upper) or a sphere (center, radius)."""

    shape: Literal["box", "sphere"] = Field("box", description="box | sphere")
    lower: Optional[Vec3] = Field(None, description="box: lower corner (m)")
    upper: Optional[Vec3] = Field(None, description="box: upper corner (m)")
    center: Optional[Vec3] = Field(None, description="sphere: centre (m)")
    radius: Optional[Length] = Field(None, description="sphere: radius (m)")

    @model_validator(mode="after")
    def _shape_keys(self):
        check_variant(self, "shape", {"box": {"lower": REQUIRED, "upper": REQUIRED},
                                       "sphere": {"center": REQUIRED, "radius": REQUIRED}})
        if self.shape == "box":
            for a in range(3):
                if self.upper[a] <= self.lower[a]:
                    raise InvalidAt(("upper", a), f"must be > lower[{a}] = {self.lower[a]:g} (got {self.upper[a]:g})")
        return self

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounding box (m)."""
        if self.shape == "box":
            return np.array(self.lower), np.array(self.upper)
        return np.array(self.center) - self.radius, np.array(self.center) + self.radius

    def volume(self) -> float:
        """Volume (m^3)."""
        if self.shape == "box":
            return float(np.prod(np.subtract(self.upper, self.lower)))
        return 4.0 / 3.0 * math.pi * self.radius**3


class FluidConfig(StrictModel):
    """The liquid: particle-grid transfer, particle density, gravity and initial blocks."""

    transfer: Literal["flip", "pic", "apic"] = Field("flip", description="flip (blended with PIC by flip_ratio) | pic | apic")
    flip_ratio: float = Field(0.97, ge=0, le=1, description="FLIP share of the FLIP/PIC blend (transfer flip)")
    particles_per_cell: int = Field(8, ge=1, le=64, description="particles seeded per grid cell")
    gravity: Vec3 = Field((0.0, -9.81, 0.0), description="gravitational acceleration (m/s^2)")
    blocks: list[FluidBlock] = Field([], max_length=MAX_LIST, description="initial water; may be empty when emitters bring the water")


class PressureConfig(StrictModel):
    """The pressure projection: preconditioned conjugate gradients."""

    preconditioner: Literal["jacobi", "mg"] = Field("mg", description="jacobi | mg (geometric multigrid V-cycle)")
    tolerance: float = Field(1e-5, ge=MIN_TOLERANCE, lt=1, description="relative residual at which CG stops; at "
                             "least 1e-6 (float32 precision); below 1 (the residual CG starts from)")
    max_iterations: int = Field(500, ge=1, le=100_000, description="CG iteration cap; a solve that reaches it is reported")


class CameraConfig(StrictModel):
    """The projection camera of the screen-space maps (and /World/Camera in the USD)."""

    position: Optional[Vec3] = Field(None, description="eye position (m); default: in front of and above the domain, framing it")
    look_at: Optional[Vec3] = Field(None, description="point looked at (m); default the domain's centre")
    up: Direction = Field((0.0, 1.0, 0.0), description="up direction")
    fov_deg: float = Field(45.0, ge=MIN_FOV_DEG, le=MAX_FOV_DEG, description="vertical field of view (degrees)")
    near: float = Field(0.05, ge=MIN_NEAR, le=MAX_MAGNITUDE, description="near clipping distance (m)")
    far: float = Field(100.0, gt=0, le=MAX_MAGNITUDE, description="far clipping distance (m); 2 to 1e7 times near")

    @model_validator(mode="after")
    def _near_far(self):
        if self.far < MIN_DEPTH_RATIO * self.near:
            raise InvalidAt(("far",), f"must be >= {MIN_DEPTH_RATIO:g} x near = {MIN_DEPTH_RATIO * self.near:g} "
                                      f"(got {self.far:.10g}): closer planes magnify the float32 rounding of depths")
        if self.far > MAX_DEPTH_RATIO * self.near:
            raise InvalidAt(("far",), f"must be <= {MAX_DEPTH_RATIO:g} x near = {MAX_DEPTH_RATIO * self.near:g} "
                                      f"(got {self.far:g}): float32 depths cannot tell near from far beyond that")
        return self


class FilterConfig(StrictModel):
    """The adaptive binomial filter (Eq 6): size n* = |d| * alpha where |d| > eta, else 3."""

    alpha: float = Field(12.0, ge=0, le=MAX_MAGNITUDE, description="filter size per unit of acceleration |d|")
    eta: float = Field(0.05, ge=0, le=MAX_MAGNITUDE, description="acceleration threshold (m/s) above which the size adapts")
    max_size: int = Field(15, ge=3, le=MAX_FILTER_SIZE, description="largest filter size (odd)")

    @model_validator(mode="after")
    def _odd(self):
        if self.max_size % 2 == 0:
            raise InvalidAt(("max_size",), f"must be odd (got {self.max_size})")
        return self


class ScreenConfig(StrictModel):
    """The screen-space maps: Nx x Ny nodes, h pixels apart (W = Nx h, H = Ny h pixels)."""

    resolution: Annotated[tuple[Annotated[int, Field(ge=2, le=MAX_MAP_NODES)], Annotated[int, Field(ge=2, le=MAX_MAP_NODES)]],
                          _fixed_list(2, "integers")] = Field((400, 300), description="map nodes [Nx, Ny]")
    spacing: float = Field(2.0, gt=0, le=1000, description="node spacing h (pixels); the screen W x H must be "
                           f"1 to {MAX_SCREEN_PIXELS} pixels a side")
    particle_radius: Optional[Length] = Field(None, description="particle radius r for splatting (m); null for the default derived from dx")
    filter: FilterConfig = Field(default_factory=FilterConfig, description="adaptive filter parameters")

    @model_validator(mode="after")
    def _screen_size(self):
        nx, ny = self.resolution
        if min(nx, ny) * self.spacing < 1.0:
            raise InvalidAt(("spacing",), f"must be >= 1 / {min(nx, ny)} = {1.0 / min(nx, ny):.4g}: the screen "
                                          f"{nx} h x {ny} h must be at least 1 pixel a side (got {self.spacing:g})")
        if max(nx, ny) * self.spacing > MAX_SCREEN_PIXELS:
            raise InvalidAt(("spacing",), f"must be <= {MAX_SCREEN_PIXELS} / {max(nx, ny)} = "
                                          f"{MAX_SCREEN_PIXELS / max(nx, ny):.4g}: the screen {nx} h x {ny} h must be "
                                          f"at most {MAX_SCREEN_PIXELS} pixels a side (got {self.spacing:g})")
        return self


def _ramp(upper: float):
    """``[lower, upper]`` of a smooth ramp, each in [0, ``upper``]."""
    bound = Annotated[float, Field(ge=0, le=upper)]
    return Annotated[tuple[bound, bound], _fixed_list(2, "numbers")]


_Lifetime = Annotated[float, Field(ge=MIN_DURATION, le=MAX_TIME)]


class FoamConfig(StrictModel):
    """Foam emission (Eq 12 and the Weber number as smooth ramps, a rate per area and time) and
    foam particle dynamics. The defaults need no per-scene tuning (docs/design.md#foam-emission)."""

    enabled: bool = Field(True, description="simulate foam")
    every_step: bool = Field(False, description="build maps and emit foam every step instead of every frame")
    rate: float = Field(1.0e6, ge=0, le=MAX_FOAM_RATE, description="foam particles per m^2 of candidate surface per "
                        "second at full weight; at most 2^31 - 1 (fills the largest foam capacity from 1 m^2 in 1 s)")
    acceleration: _ramp(MAX_MAGNITUDE) = Field((1.0, 10.0), description="[lower, upper] ramp of the acceleration D*/dt (m/s^2, Eq 12)")
    curvature: _ramp(MAX_MAGNITUDE) = Field((0.0, 0.5), description="[lower, upper] ramp of the mean curvature of Z* over 10 cm (1/m, Eq 12)")
    weber: _ramp(MAX_WEBER) = Field((12.0, 150.0), description="[lower, upper] ramp of the Weber number rho |u|^2 (1 cm) / sigma")
    max_particles: int = Field(2_000_000, ge=0, le=MAX_PARTICLES, description="foam capacity; emission beyond it is dropped and counted")
    lifetime: Annotated[tuple[_Lifetime, _Lifetime], _fixed_list(2, "numbers")] = Field(
        (1.5, 3.0), description="[min, max] lifetime (s); each particle draws one uniformly")

    @model_validator(mode="after")
    def _ordered(self):
        for key in ("acceleration", "curvature", "weber", "lifetime"):
            lo, hi = getattr(self, key)
            if lo > hi:
                raise InvalidAt((key,), f"lower must be <= upper (got {[lo, hi]})")
        return self


class DenoiserConfig(StrictModel):
    """How the maps are cleaned before curvature and candidates."""

    kind: Literal["network", "binomial", "adaptive", "none"] = Field("network", description="network | binomial (n = 3) | adaptive | none")
    checkpoint: Text = Field("default", description="network: 'default' (the shipped weights) or a checkpoint path")


class OutputConfig(StrictModel):
    """What is written, and where."""

    dir: Optional[Text] = Field(None, description="output folder, relative to the working directory; default out/<name>")
    usd: bool = Field(True, description="write the USD cache")
    maps: bool = Field(False, description="write maps/NNNN.exr per frame")
    preview: bool = Field(False, description="write preview/NNNN.png per frame")
    checkpoint_every: int = Field(10, ge=0, le=MAX_FRAMES, description="frames between restart checkpoints for --resume (the whole "
                                  "state, about the simulation's device memory; only the newest is kept); 0 for none")


class Scene(StrictModel):
    """A whole scene file. Validate with ``foam_warp.scene.loader`` to get file-and-key errors."""

    version: Literal[1] = Field(1, description="scene file format version")
    name: str = Field(pattern=r"^[A-Za-z0-9_][A-Za-z0-9_-]*$", max_length=MAX_NAME, description="scene name: letters, digits, _ and -; names the USD file")
    seed: int = Field(0, ge=0, le=MAX_SEED, description="random seed of particle jitter and foam emission")
    time: TimeConfig = Field(default_factory=TimeConfig, description="time stepping")
    domain: DomainConfig = Field(description="the simulated box")
    fluid: FluidConfig = Field(default_factory=FluidConfig, description="the liquid")
    pressure: PressureConfig = Field(default_factory=PressureConfig, description="the pressure solve")
    solids: list[SolidConfig] = Field([], max_length=MAX_LIST, description="kinematic solids")
    emitters: list[EmitterConfig] = Field([], max_length=MAX_LIST, description="continuous water sources")
    forces: list[ForceConfig] = Field([], max_length=MAX_LIST, description="external force fields besides gravity")
    camera: CameraConfig = Field(default_factory=CameraConfig, description="projection camera")
    screen: ScreenConfig = Field(default_factory=ScreenConfig, description="screen-space maps")
    foam: FoamConfig = Field(default_factory=FoamConfig, description="foam")
    denoiser: DenoiserConfig = Field(default_factory=DenoiserConfig, description="map denoiser")
    output: OutputConfig = Field(default_factory=OutputConfig, description="outputs")

    @model_validator(mode="after")
    def _cross_checks(self, info: ValidationInfo):
        base_dir = Path((info.context or {}).get("base_dir") or ".")
        lo, hi = np.array(self.domain.lower), np.array(self.domain.upper)
        tol = 1e-6 * float((hi - lo).max())

        def outside(a, b):
            return bool(np.any(a < lo - tol) or np.any(b > hi + tol))

        where = f"the domain {_vec(lo)} .. {_vec(hi)}"
        for i, block in enumerate(self.fluid.blocks):
            a, b = block.bounds()
            if outside(a, b):
                if block.shape == "sphere":
                    key = "center"
                else:
                    key = "lower" if np.any(a < lo - tol) else "upper"
                raise InvalidAt(("fluid", "blocks", i, key), f"the block {_vec(a)} .. {_vec(b)} reaches outside {where}")
        names = set()
        for i, solid in enumerate(self.solids):
            if solid.name is None:
                solid.name = f"solid_{i}"
            if solid.name in names:
                raise InvalidAt(("solids", i, "name"), f"{solid.name!r} is used by an earlier solid")
            names.add(solid.name)
            try:
                points = solid.mesh_points(base_dir)
            except ObjError as e:
                raise InvalidAt(("solids", i, "path"), str(e)) from None
            except InvalidAt as e:
                raise InvalidAt(("solids", i, *e.path), e.reason) from None
            for key, center, rotation in solid.motion.poses(solid.center):
                a, b = solid.bounds_at(center, rotation, points)
                # A solid may cross the walls (the walls clip it as they clip the water); only one
                # wholly outside the domain is a mistake.
                if np.any(b < lo - tol) or np.any(a > hi + tol):
                    raise InvalidAt(("solids", i, *key), f"the solid's bounding box {_vec(a)} .. {_vec(b)} lies "
                                                         f"entirely outside {where}")
        for i, emitter in enumerate(self.emitters):
            for key, center, _ in emitter.motion.poses(emitter.center):
                c = np.array(center)
                if outside(c, c):
                    raise InvalidAt(("emitters", i, *key), f"the emitter's centre {_vec(c)} lies outside {where}")
        emitted = [e.emitted_volume(self.duration()) for e in self.emitters]
        room = float(np.prod(hi - lo))
        if sum(emitted) > room:   # the domain is closed: more water than it holds piles up without bound
            i = int(np.argmax(emitted))
            raise InvalidAt(("emitters", i, "rate"), f"the emitters add {sum(emitted):.4g} m^3 of water in the run's "
                                                     f"{self.duration():.4g} s, more than {where} holds "
                                                     f"({room:.4g} m^3; rate is in m^3/s)")
        radius = self.screen.particle_radius
        dx = self.grid().dx
        if radius is not None and radius > MAX_SPLAT_RADIUS_CELLS * dx:
            raise InvalidAt(("screen", "particle_radius"), f"must be <= {MAX_SPLAT_RADIUS_CELLS} cells = "
                                                           f"{MAX_SPLAT_RADIUS_CELLS * dx:.4g} m (got {radius:g})")
        if radius is not None and radius < MIN_SPLAT_RADIUS_CELLS * dx:
            raise InvalidAt(("screen", "particle_radius"), f"must be >= {MIN_SPLAT_RADIUS_CELLS} cells = "
                                                           f"{MIN_SPLAT_RADIUS_CELLS * dx:.4g} m (got {radius:g})")
        self._default_camera()
        if self.output.dir is None:
            self.output.dir = f"out/{self.name}"
        return self

    def _default_camera(self) -> None:
        """Fills a missing camera position / look_at with a view framing the whole domain."""
        cam = self.camera
        lo, hi = np.array(self.domain.lower), np.array(self.domain.upper)
        center = (lo + hi) / 2.0
        if cam.look_at is None:
            cam.look_at = tuple(float(v) for v in center)
        if cam.position is None:
            radius = float(np.linalg.norm(hi - lo)) / 2.0
            distance = 1.05 * radius / math.sin(math.radians(cam.fov_deg) / 2.0)
            direction = np.array([0.0, 0.4, 1.0]) / math.sqrt(1.16)
            cam.position = tuple(float(v) for v in np.array(cam.look_at) + direction * distance)
        view = np.subtract(cam.look_at, cam.position)
        if np.linalg.norm(view) < MIN_NEAR:
            raise InvalidAt(("camera", "look_at"), f"must be at least {MIN_NEAR:g} m from camera.position "
                                                   f"{list(cam.position)} (got {list(cam.look_at)})")
        if np.linalg.norm(np.cross(view / np.linalg.norm(view), cam.up)) < 1e-6:
            raise InvalidAt(("camera", "up"), "must not be parallel to the viewing direction")

    def grid(self) -> Grid:
        """The MAC grid of ``domain``."""
        return Grid.from_domain(self.domain.lower, self.domain.upper, self.domain.resolution)

    def duration(self) -> float:
        """Simulated time (s): frames / fps."""
        return self.time.frames / self.time.fps

    def resolved_dict(self) -> dict:
        """The fully resolved scene as a JSON-able dict (every default filled in)."""
        return self.model_dump(mode="json")

    def scene_hash(self) -> str:
        """sha256 (hex) of the canonical JSON of :meth:`resolved_dict`."""
        text = json.dumps(self.resolved_dict(), sort_keys=True, separators=(",", ":"), allow_nan=False)
        return hashlib.sha256(text.encode()).hexdigest()


def _vec(v) -> str:
    return "[" + ", ".join(f"{float(c):.4g}" for c in v) + "]"

