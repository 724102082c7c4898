"""The scene file schema (DESIGN.md section 4): strict pydantic models, one per section.

Strict means: unknown keys are errors, a number is never read from a string (an int is
accepted where a float is expected), booleans are only ``true``/``false``, non-finite
numbers are rejected, strings hold no control characters, and every range below is checked:
every size, count, coordinate and string has an upper bound (``fields``: ``MAX_MAGNITUDE``,
``MAX_FRAMES``, ...), so no finite value overflows, hangs a kernel or exhausts memory before
the memory check (``foam_warp.device``) sees it. Vectors are lists of three numbers in SI units with y up.
Everything has a default except ``name`` and ``domain``.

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
from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, model_validator

from ..sim.grid import Grid
from ..sim.obj import ObjError, read_obj
from .errors import format_key_path
from .fields import (FLOAT32_MAX, MAX_FILTER_SIZE, MAX_FRAMES, MAX_KEYFRAMES, MAX_LIST, MAX_MAGNITUDE, MAX_MAP_NODES,
                     MAX_NAME, MAX_SEED, MAX_SPLAT_RADIUS_CELLS, MAX_STEPS_PER_FRAME, MIN_EXTENT, Direction, Length,
                     Positive, Real, Text, Vec3, _fixed_list, _unit)


class InvalidAt(ValueError):
    """A validation problem at ``path`` (a loc tuple) below the model that raised it.

    Raised inside validators; the loader appends ``path`` to pydantic's location so the
    message names the exact key (``solids[1].center``)."""

    def __init__(self, path: tuple, reason: str):
        self.path = tuple(path)
        self.reason = reason
        super().__init__(f"{format_key_path(self.path)}: {reason}")


REQUIRED = ...
"""Marks a shape- or type-specific key that must be given (see ``_check_variant``)."""


def _check_variant(model: BaseModel, selector: str, spec: dict[str, dict[str, object]]) -> None:
    """Checks the keys that belong to one value of ``selector`` (a shape or a motion type).

    ``spec[kind]`` maps each key used by ``kind`` to its default (``REQUIRED`` or None for
    none). Keys of other kinds must be absent (None); missing defaults are filled in."""
    kind = getattr(model, selector)
    own = spec[kind]
    specific = set().union(*spec.values())
    for name in type(model).model_fields:
        if name not in specific:
            continue
        value = getattr(model, name)
        if name not in own:
            if value is not None:
                raise InvalidAt((name,), f"not used by {selector} {kind}")
        elif value is None:
            if own[name] is REQUIRED:
                raise InvalidAt((name,), f"required for {selector} {kind}")
            setattr(model, name, own[name])


class _Model(BaseModel):
    model_config = ConfigDict(strict=True, extra="forbid", allow_inf_nan=False)


class TimeConfig(_Model):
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


class DomainConfig(_Model):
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
        return self


class FluidBlock(_Model):
    """Water present at the start: a box (lower, upper) or a sphere (center, radius)."""

    shape: Literal["box", "sphere"] = Field("box", description="box | sphere")
    lower: Optional[Vec3] = Field(None, description="box: lower corner (m)")
    upper: Optional[Vec3] = Field(None, description="box: upper corner (m)")
    center: Optional[Vec3] = Field(None, description="sphere: centre (m)")
    radius: Optional[Length] = Field(None, description="sphere: radius (m)")

    @model_validator(mode="after")
    def _shape_keys(self):
        _check_variant(self, "shape", {"box": {"lower": REQUIRED, "upper": REQUIRED},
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


class FluidConfig(_Model):
    """The liquid: particle-grid transfer, particle density, gravity and initial blocks."""

    transfer: Literal["flip", "pic", "apic"] = Field("flip", description="flip (blended with PIC by flip_ratio) | pic | apic")
    flip_ratio: float = Field(0.97, ge=0, le=1, description="FLIP share of the FLIP/PIC blend (transfer flip)")
    particles_per_cell: int = Field(8, ge=1, le=64, description="particles seeded per grid cell")
    gravity: Vec3 = Field((0.0, -9.81, 0.0), description="gravitational acceleration (m/s^2)")
    blocks: list[FluidBlock] = Field([], max_length=MAX_LIST, description="initial water; may be empty when emitters bring the water")


class PressureConfig(_Model):
    """The pressure projection: preconditioned conjugate gradients."""

    preconditioner: Literal["jacobi", "mg"] = Field("mg", description="jacobi | mg (geometric multigrid V-cycle)")
    tolerance: float = Field(1e-5, gt=0, lt=1, description="relative residual at which CG stops")
    max_iterations: int = Field(500, ge=1, le=100_000, description="CG iteration cap; a solve that reaches it is reported")


class Keyframe(_Model):
    """A pose of a keyframed object; poses are interpolated linearly between keyframes."""

    time: float = Field(ge=0, le=1e9, description="time (s)")
    position: Vec3 = Field(description="world position of the object's centre (m)")
    rotation_deg: Vec3 = Field((0.0, 0.0, 0.0), description="rotation about the centre: Euler angles (degrees) applied about X, then Y, then Z (USD rotateXYZ)")


class MotionConfig(_Model):
    """Kinematic motion of a solid or an emitter, starting from its ``center`` at t = 0."""

    type: Literal["static", "rotate", "translate", "keyframes"] = Field("static", description="static | rotate | translate | keyframes")
    axis: Optional[Direction] = Field(None, description="rotate: rotation axis (default [0, 1, 0])")
    pivot: Optional[Vec3] = Field(None, description="rotate: point on the axis (m); default the object's centre")
    angular_velocity: Optional[Real] = Field(None, description="rotate: angular velocity (rad/s), right-handed about axis")
    velocity: Optional[Vec3] = Field(None, description="translate: velocity (m/s)")
    keyframes: Optional[list[Keyframe]] = Field(None, max_length=MAX_KEYFRAMES, description="keyframes: poses in increasing time; held before the first and after the last")

    @model_validator(mode="after")
    def _type_keys(self):
        _check_variant(self, "type", {
            "static": {},
            "rotate": {"axis": (0.0, 1.0, 0.0), "pivot": None, "angular_velocity": REQUIRED},
            "translate": {"velocity": REQUIRED},
            "keyframes": {"keyframes": REQUIRED},
        })
        if self.type == "keyframes":
            if not self.keyframes:
                raise InvalidAt(("keyframes",), "must hold at least one keyframe")
            for k in range(1, len(self.keyframes)):
                prev, t = self.keyframes[k - 1].time, self.keyframes[k].time
                if t <= prev:
                    raise InvalidAt(("keyframes", k, "time"), f"must be > keyframes[{k - 1}].time = {prev:g} (got {t:g})")
        return self

    def poses(self, center: tuple) -> list[tuple[tuple, tuple, np.ndarray]]:
        """The poses checked against the domain: (key path of the position, centre, 3x3 rotation)."""
        if self.type == "keyframes":
            return [(("motion", "keyframes", k, "position"), kf.position, euler_xyz_matrix(kf.rotation_deg))
                    for k, kf in enumerate(self.keyframes)]
        return [(("center",), center, np.eye(3))]


def euler_xyz_matrix(rotation_deg) -> np.ndarray:
    """Rotation matrix (acting on column vectors) of Euler angles applied about X, then Y, then Z."""
    ax, ay, az = np.radians(rotation_deg)
    rx = np.array([[1, 0, 0], [0, np.cos(ax), -np.sin(ax)], [0, np.sin(ax), np.cos(ax)]])
    ry = np.array([[np.cos(ay), 0, np.sin(ay)], [0, 1, 0], [-np.sin(ay), 0, np.cos(ay)]])
    rz = np.array([[np.cos(az), -np.sin(az), 0], [np.sin(az), np.cos(az), 0], [0, 0, 1]])
    return rz @ ry @ rx


def _place(model) -> None:
    """Resolves ``center`` and the rotation pivot of an object that has a ``motion``.

    With keyframes motion the keyframes place the object: ``center`` may be left out (it
    becomes the first keyframe's position) or must equal that position."""
    motion = model.motion
    if motion.type == "keyframes":
        first = motion.keyframes[0].position
        if model.center is None:
            model.center = first
        elif tuple(model.center) != tuple(first):
            raise InvalidAt(("center",), f"must equal motion.keyframes[0].position {list(first)} with keyframes motion, or be left out")
    elif model.center is None:
        raise InvalidAt(("center",), "required key is missing")
    if motion.type == "rotate" and motion.pivot is None:
        motion.pivot = model.center


SOLID_NAME = r"^[A-Za-z_][A-Za-z0-9_]*$"


class SolidConfig(_Model):
    """A kinematic solid: box, sphere, cylinder or triangle mesh (OBJ)."""

    name: Optional[str] = Field(None, pattern=SOLID_NAME, max_length=MAX_NAME, description="USD prim name under /World/Solids; default solid_<index>")
    shape: Literal["box", "sphere", "cylinder", "mesh"] = Field(description="box | sphere | cylinder | mesh")
    center: Optional[Vec3] = Field(None, description="centre (m) at t = 0; for a mesh, where its local origin goes; optional with keyframes motion")
    size: Optional[Annotated[tuple[Length, Length, Length], _fixed_list(3, "numbers")]] = Field(None, description="box: full edge lengths (m)")
    radius: Optional[Length] = Field(None, description="sphere, cylinder: radius (m)")
    height: Optional[Length] = Field(None, description="cylinder: full height along axis (m)")
    axis: Optional[Direction] = Field(None, description="cylinder: axis direction (default [0, 1, 0])")
    path: Optional[Text] = Field(None, description="mesh: OBJ file, relative to the scene file's folder")
    scale: Optional[Length] = Field(None, description="mesh: uniform scale of the OBJ's coordinates (default 1)")
    motion: MotionConfig = Field(default_factory=MotionConfig, description="kinematic motion")

    @model_validator(mode="after")
    def _shape_keys(self):
        _check_variant(self, "shape", {
            "box": {"size": REQUIRED},
            "sphere": {"radius": REQUIRED},
            "cylinder": {"radius": REQUIRED, "height": REQUIRED, "axis": (0.0, 1.0, 0.0)},
            "mesh": {"path": REQUIRED, "scale": 1.0},
        })
        if self.shape == "mesh" and not self.path.lower().endswith(".obj"):
            raise InvalidAt(("path",), f"must be an OBJ file ending in .obj (got {self.path!r})")
        _place(self)
        return self

    def bounds_at(self, center, rotation: np.ndarray, base_dir: Path) -> tuple[np.ndarray, np.ndarray]:
        """World bounding box (m) of the solid placed at ``center`` with ``rotation``."""
        c = np.asarray(center, dtype=np.float64)
        if self.shape == "box":
            half = np.abs(rotation) @ (np.asarray(self.size) / 2.0)
        elif self.shape == "sphere":
            half = np.full(3, self.radius)
        elif self.shape == "cylinder":
            a = rotation @ np.asarray(self.axis)
            half = np.abs(a) * self.height / 2.0 + self.radius * np.sqrt(np.clip(1.0 - a * a, 0.0, 1.0))
        else:
            # Every vertex, used by a face or not: sim/solids.py builds the mesh from the same file.
            points = c + (read_obj(base_dir / self.path).points * self.scale) @ rotation.T
            return points.min(axis=0), points.max(axis=0)
        return c - half, c + half


class EmitterConfig(_Model):
    """A continuous source of water: box, sphere, or nozzle (a disc facing ``direction``)."""

    shape: Literal["box", "sphere", "nozzle"] = Field(description="box | sphere | nozzle")
    center: Optional[Vec3] = Field(None, description="centre (m) at t = 0; must lie inside the domain; optional with keyframes motion")
    radius: Optional[Length] = Field(None, description="sphere, nozzle: radius (m)")
    size: Optional[Annotated[tuple[Length, Length, Length], _fixed_list(3, "numbers")]] = Field(None, description="box: full edge lengths (m)")
    direction: Optional[Direction] = Field(None, description="nozzle: normal of the disc (default: the direction of velocity)")
    velocity: Vec3 = Field((0.0, 0.0, 0.0), description="velocity of the emitted water (m/s), in the emitter's frame (it turns with the emitter)")
    rate: float = Field(gt=0, le=MAX_MAGNITUDE, description="volume of water emitted per second (m^3/s)")
    start: float = Field(0.0, ge=0, le=1e9, description="time emission starts (s)")
    stop: Optional[float] = Field(None, le=1e9, description="time emission stops (s); null for never")
    motion: MotionConfig = Field(default_factory=MotionConfig, description="kinematic motion")

    @model_validator(mode="after")
    def _shape_keys(self):
        _check_variant(self, "shape", {
            "box": {"size": REQUIRED},
            "sphere": {"radius": REQUIRED},
            "nozzle": {"radius": REQUIRED, "direction": None},
        })
        if self.shape == "nozzle" and self.direction is None:
            if not any(self.velocity):
                raise InvalidAt(("direction",), "required for shape nozzle when velocity is zero")
            self.direction = _unit(self.velocity)
        if self.stop is not None and self.stop <= self.start:
            raise InvalidAt(("stop",), f"must be > start = {self.start:g} (got {self.stop:g})")
        _place(self)
        return self

    def emitted_volume(self, duration: float) -> float:
        """Volume of water (m^3) this emitter adds during the first ``duration`` seconds."""
        end = duration if self.stop is None else min(self.stop, duration)
        return self.rate * max(0.0, end - self.start)


class ForceConfig(_Model):
    """An external force field: the vortex F = strength (axis x r) / (|r|^2 + softening)^2,
    r the offset from the axis through ``center`` (the paper's tornado)."""

    type: Literal["vortex"] = Field(description="vortex")
    center: Vec3 = Field(description="a point on the vortex axis (m)")
    axis: Direction = Field((0.0, 1.0, 0.0), description="vortex axis direction")
    strength: float = Field(ge=-FLOAT32_MAX, le=FLOAT32_MAX, description="strength (m^4/s^2 so that F is an acceleration); the sign sets the turning sense")
    softening: float = Field(0.01, gt=0, le=FLOAT32_MAX, description="softening added to |r|^2 (m^2) so F stays finite on the axis")


class CameraConfig(_Model):
    """The projection camera of the screen-space maps (and /World/Camera in the USD)."""

    position: Optional[Vec3] = Field(None, description="eye position (m); default: in front of and above the domain, framing it")
    look_at: Optional[Vec3] = Field(None, description="point looked at (m); default the domain's centre")
    up: Direction = Field((0.0, 1.0, 0.0), description="up direction")
    fov_deg: float = Field(45.0, gt=0, lt=180, description="vertical field of view (degrees)")
    near: float = Field(0.05, gt=0, le=MAX_MAGNITUDE, description="near clipping distance (m)")
    far: float = Field(100.0, gt=0, le=MAX_MAGNITUDE, description="far clipping distance (m); > near")

    @model_validator(mode="after")
    def _near_far(self):
        if self.far <= self.near:
            raise InvalidAt(("far",), f"must be > near = {self.near:g} (got {self.far:g})")
        return self


class FilterConfig(_Model):
    """The adaptive binomial filter (Eq 6): size n* = |d| * alpha where |d| > eta, else 3."""

    alpha: float = Field(12.0, ge=0, le=FLOAT32_MAX, description="filter size per unit of acceleration |d|")
    eta: float = Field(0.05, ge=0, le=FLOAT32_MAX, description="acceleration threshold (m/s) above which the size adapts")
    max_size: int = Field(15, ge=3, le=MAX_FILTER_SIZE, description="largest filter size (odd)")

    @model_validator(mode="after")
    def _odd(self):
        if self.max_size % 2 == 0:
            raise InvalidAt(("max_size",), f"must be odd (got {self.max_size})")
        return self


class ScreenConfig(_Model):
    """The screen-space maps: Nx x Ny nodes, h pixels apart (W = Nx h, H = Ny h pixels)."""

    resolution: Annotated[tuple[Annotated[int, Field(ge=2, le=MAX_MAP_NODES)], Annotated[int, Field(ge=2, le=MAX_MAP_NODES)]],
                          _fixed_list(2, "integers")] = Field((400, 300), description="map nodes [Nx, Ny]")
    spacing: float = Field(2.0, gt=0, le=1000, description="node spacing h (pixels)")
    particle_radius: Optional[Length] = Field(None, description="particle radius r for splatting (m); null for the default derived from dx")
    filter: FilterConfig = Field(default_factory=FilterConfig, description="adaptive filter parameters")


_Ramp = Annotated[tuple[Annotated[float, Field(ge=0)], Annotated[float, Field(ge=0)]], _fixed_list(2, "numbers")]


class FoamConfig(_Model):
    """Foam emission (Eq 12 and the Weber number as smooth ramps, a rate per area and time) and
    foam particle dynamics. The defaults need no per-scene tuning (README, "Foam")."""

    enabled: bool = Field(True, description="simulate foam")
    every_step: bool = Field(False, description="build maps and emit foam every step instead of every frame")
    rate: float = Field(1.0e6, ge=0, description="foam particles per m^2 of candidate surface per second at full weight")
    acceleration: _Ramp = Field((1.0, 10.0), description="[lower, upper] ramp of the acceleration D*/dt (m/s^2, Eq 12)")
    curvature: _Ramp = Field((3.0, 20.0), description="[lower, upper] ramp of the mean curvature of Z* over 5 cm (1/m, Eq 12)")
    weber: _Ramp = Field((12.0, 150.0), description="[lower, upper] ramp of the Weber number rho |u|^2 (1 cm) / sigma")
    max_particles: int = Field(2_000_000, ge=0, description="foam capacity; emission beyond it is dropped and counted")
    lifetime: Annotated[tuple[Positive, Positive], _fixed_list(2, "numbers")] = Field(
        (1.5, 3.0), description="[min, max] lifetime (s); each particle draws one uniformly")

    @model_validator(mode="after")
    def _ordered(self):
        for key in ("acceleration", "curvature", "weber", "lifetime"):
            lo, hi = getattr(self, key)
            if lo > hi:
                raise InvalidAt((key,), f"lower must be <= upper (got {[lo, hi]})")
        return self


class DenoiserConfig(_Model):
    """How the maps are cleaned before curvature and candidates."""

    kind: Literal["network", "binomial", "adaptive", "none"] = Field("network", description="network | binomial (n = 3) | adaptive | none")
    checkpoint: Text = Field("default", description="network: 'default' (the shipped weights) or a checkpoint path")


class OutputConfig(_Model):
    """What is written, and where."""

    dir: Optional[Text] = Field(None, description="output folder, relative to the working directory; default out/<name>")
    usd: bool = Field(True, description="write the USD cache")
    maps: bool = Field(False, description="write maps/NNNN.exr per frame")
    preview: bool = Field(False, description="write preview/NNNN.png per frame")
    checkpoint_every: int = Field(10, ge=0, description="frames between restart checkpoints for --resume (the whole "
                                  "state, about the simulation's device memory; only the newest is kept); 0 for none")


class Scene(_Model):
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
            for key, center, rotation in solid.motion.poses(solid.center):
                try:
                    a, b = solid.bounds_at(center, rotation, base_dir)
                except ObjError as e:
                    raise InvalidAt(("solids", i, "path"), str(e)) from None
                if outside(a, b):
                    raise InvalidAt(("solids", i, *key), f"the solid's bounding box {_vec(a)} .. {_vec(b)} reaches outside {where}")
        for i, emitter in enumerate(self.emitters):
            for key, center, _ in emitter.motion.poses(emitter.center):
                c = np.array(center)
                if outside(c, c):
                    raise InvalidAt(("emitters", i, *key), f"the emitter's centre {_vec(c)} lies outside {where}")
        radius = self.screen.particle_radius
        dx = self.grid().dx
        if radius is not None and radius > MAX_SPLAT_RADIUS_CELLS * dx:
            raise InvalidAt(("screen", "particle_radius"), f"must be <= {MAX_SPLAT_RADIUS_CELLS} cells = "
                                                           f"{MAX_SPLAT_RADIUS_CELLS * dx:.4g} m (got {radius:g})")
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
        if not np.any(view):
            raise InvalidAt(("camera", "look_at"), "must differ from camera.position")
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

