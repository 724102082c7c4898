"""The scene's placed objects: solids, water emitters and force fields, and the kinematic motion
that solids and emitters share (static, rotate, translate, keyframes). ``Scene`` (``schema``)
checks their poses against the domain."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Literal, Optional

import numpy as np
from pydantic import Field, model_validator

from ..sim.obj import read_obj
from .fields import (FLOAT32_EPS, FLOAT32_MAX, MAX_ANGULAR_SPEED, MAX_KEYFRAMES, MAX_MAGNITUDE, MAX_NAME, MAX_SPEED,
                     MAX_TIME, MIN_DURATION, MIN_LENGTH, REQUIRED, Direction, InvalidAt, Length, Real, StrictModel,
                     Text, Vec3, _fixed_list, _unit, check_variant)


class Keyframe(StrictModel):
    """A pose of a keyframed object; poses are interpolated linearly between keyframes."""

    time: float = Field(ge=0, le=MAX_TIME, description="time (s)")
    position: Vec3 = Field(description="world position of the object's centre (m)")
    rotation_deg: Vec3 = Field((0.0, 0.0, 0.0), description="rotation about the centre: Euler angles (degrees) applied about X, then Y, then Z (USD rotateXYZ)")


class MotionConfig(StrictModel):
    """Kinematic motion of a solid or an emitter, starting from its ``center`` at t = 0."""

    type: Literal["static", "rotate", "translate", "keyframes"] = Field("static", description="static | rotate | translate | keyframes")
    axis: Optional[Direction] = Field(None, description="rotate: rotation axis (default [0, 1, 0])")
    pivot: Optional[Vec3] = Field(None, description="rotate: point on the axis (m); default the object's centre")
    angular_velocity: Optional[Real] = Field(None, description="rotate: angular velocity (rad/s), right-handed about axis")
    velocity: Optional[Vec3] = Field(None, description="translate: velocity (m/s)")
    keyframes: Optional[list[Keyframe]] = Field(None, max_length=MAX_KEYFRAMES, description="keyframes: poses in increasing time; held before the first and after the last")

    @model_validator(mode="after")
    def _type_keys(self):
        check_variant(self, "type", {
            "static": {},
            "rotate": {"axis": (0.0, 1.0, 0.0), "pivot": None, "angular_velocity": REQUIRED},
            "translate": {"velocity": REQUIRED},
            "keyframes": {"keyframes": REQUIRED},
        })
        if self.type == "keyframes":
            if not self.keyframes:
                raise InvalidAt(("keyframes",), "must hold at least one keyframe")
            for k in range(1, len(self.keyframes)):
                _check_gap(self.keyframes[k - 1], self.keyframes[k], k)
        return self

    def poses(self, center: tuple) -> list[tuple[tuple, tuple, np.ndarray]]:
        """The poses checked against the domain: (key path of the position, centre, 3x3 rotation)."""
        if self.type == "keyframes":
            return [(("motion", "keyframes", k, "position"), kf.position, euler_xyz_matrix(kf.rotation_deg))
                    for k, kf in enumerate(self.keyframes)]
        return [(("center",), center, np.eye(3))]


def _check_gap(before: Keyframe, after: Keyframe, k: int) -> None:
    """Keyframe ``k`` comes at least MIN_DURATION after keyframe ``k - 1``, and the motion between
    them (linear in position and in the Euler angles) stays within the speed bounds, so the
    blow-up guard's bound on solid speeds stays finite."""
    gap = after.time - before.time
    if gap < MIN_DURATION:
        raise InvalidAt(("keyframes", k, "time"), f"must be >= keyframes[{k - 1}].time + {MIN_DURATION:g} s = "
                                                   f"{before.time + MIN_DURATION:.10g} (got {after.time:.10g})")
    speed = float(np.linalg.norm(np.subtract(after.position, before.position))) / gap
    if speed > MAX_SPEED:
        raise InvalidAt(("keyframes", k, "position"), f"moves {speed:.3g} m/s from keyframes[{k - 1}], more than "
                                                       f"{MAX_SPEED:g} m/s; space the keyframes further apart in time")
    turn = float(np.linalg.norm(np.radians(np.subtract(after.rotation_deg, before.rotation_deg)))) / gap
    if turn > MAX_ANGULAR_SPEED:
        raise InvalidAt(("keyframes", k, "rotation_deg"), f"turns {turn:.3g} rad/s from keyframes[{k - 1}], more "
                                                           f"than {MAX_ANGULAR_SPEED:g} rad/s; space the keyframes "
                                                           "further apart in time")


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


class SolidConfig(StrictModel):
    """A kinematic solid: box, sphere, cylinder or triangle mesh (OBJ)."""

    name: Optional[str] = Field(None, pattern=SOLID_NAME, max_length=MAX_NAME, description="USD prim name under /World/Solids; default solid_<index>")
    shape: Literal["box", "sphere", "cylinder", "mesh"] = Field(description="box | sphere | cylinder | mesh")
    center: Optional[Vec3] = Field(None, description="centre (m) at t = 0; for a mesh, where its local origin goes; optional with keyframes motion")
    size: Optional[Annotated[tuple[Length, Length, Length], _fixed_list(3, "numbers")]] = Field(None, description="box: full edge lengths (m)")
    radius: Optional[Length] = Field(None, description="sphere, cylinder: radius (m)")
    height: Optional[Length] = Field(None, description="cylinder: full height along axis (m)")
    axis: Optional[Direction] = Field(None, description="cylinder: axis direction (default [0, 1, 0])")
    path: Optional[Text] = Field(None, description="mesh: OBJ file, relative to the scene file's folder")
    scale: Optional[Length] = Field(None, description="mesh: uniform scale of the OBJ's coordinates, metres per OBJ unit (default 1)")
    motion: MotionConfig = Field(default_factory=MotionConfig, description="kinematic motion")

    @model_validator(mode="after")
    def _shape_keys(self):
        check_variant(self, "shape", {
            "box": {"size": REQUIRED},
            "sphere": {"radius": REQUIRED},
            "cylinder": {"radius": REQUIRED, "height": REQUIRED, "axis": (0.0, 1.0, 0.0)},
            "mesh": {"path": REQUIRED, "scale": 1.0},
        })
        if self.shape == "mesh" and not self.path.lower().endswith(".obj"):
            raise InvalidAt(("path",), f"must be an OBJ file ending in .obj (got {self.path!r})")
        _place(self)
        return self

    def mesh_points(self, base_dir: Path) -> np.ndarray | None:
        """A mesh's vertices (m, about its centre), scaled: every vertex, used by a face or not, as
        sim/solids.py builds the mesh from the same file. None for the other shapes. ObjError for a
        malformed file; InvalidAt for a mesh whose faces all have zero area (it bounds nothing)."""
        if self.shape != "mesh":
            return None
        mesh = read_obj(base_dir / self.path)
        if _degenerate(mesh.points, mesh.triangles()):
            raise InvalidAt(("path",), f"{self.path}: every face has zero area (its vertices coincide or lie on one "
                                       "line): the mesh bounds no solid")
        points = mesh.points * self.scale
        if _degenerate(points.astype(np.float32).astype(np.float64), mesh.triangles()):
            raise InvalidAt(("scale",), f"{self.scale:g} shrinks the mesh {self.path} below float32 precision "
                                        "(every face has zero area)")
        return points

    def bounds_at(self, center, rotation: np.ndarray, points: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """World bounding box (m) of the solid placed at ``center`` with ``rotation``; ``points``
        are a mesh's :meth:`mesh_points`."""
        c = np.asarray(center, dtype=np.float64)
        if self.shape == "box":
            half = np.abs(rotation) @ (np.asarray(self.size) / 2.0)
        elif self.shape == "sphere":
            half = np.full(3, self.radius)
        elif self.shape == "cylinder":
            a = rotation @ np.asarray(self.axis)
            half = np.abs(a) * self.height / 2.0 + self.radius * np.sqrt(np.clip(1.0 - a * a, 0.0, 1.0))
        else:
            placed = c + points @ rotation.T
            return placed.min(axis=0), placed.max(axis=0)
        return c - half, c + half


def _degenerate(points: np.ndarray, triangles: np.ndarray) -> bool:
    """Whether every triangle's area is zero at float32 precision of the mesh's size."""
    size = float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))
    a, b, c = (points[triangles[:, k]] for k in range(3))
    doubled = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    return not np.any(doubled > 2.0 * (FLOAT32_EPS * size) ** 2)


class EmitterConfig(StrictModel):
    """A continuous source of water: box, sphere, or nozzle (a disc facing ``direction``)."""

    shape: Literal["box", "sphere", "nozzle"] = Field(description="box | sphere | nozzle")
    center: Optional[Vec3] = Field(None, description="centre (m) at t = 0; must lie inside the domain; optional with keyframes motion")
    radius: Optional[Length] = Field(None, description="sphere, nozzle: radius (m)")
    size: Optional[Annotated[tuple[Length, Length, Length], _fixed_list(3, "numbers")]] = Field(None, description="box: full edge lengths (m)")
    direction: Optional[Direction] = Field(None, description="nozzle: normal of the disc (default: the direction of velocity)")
    velocity: Vec3 = Field((0.0, 0.0, 0.0), description="velocity of the emitted water (m/s), in the emitter's frame (it turns with the emitter)")
    rate: float = Field(gt=0, le=MAX_MAGNITUDE, description="volume of water emitted per second (m^3/s)")
    start: float = Field(0.0, ge=0, le=MAX_TIME, description="time emission starts (s)")
    stop: Optional[float] = Field(None, le=MAX_TIME, description="time emission stops (s); null for never")
    motion: MotionConfig = Field(default_factory=MotionConfig, description="kinematic motion")

    @model_validator(mode="after")
    def _shape_keys(self):
        check_variant(self, "shape", {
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


class ForceConfig(StrictModel):
    """An external force field: the vortex F = strength (axis x r) / (|r|^2 + softening)^2,
    r the offset from the axis through ``center`` (the paper's tornado)."""

    type: Literal["vortex"] = Field(description="vortex")
    center: Vec3 = Field(description="a point on the vortex axis (m)")
    axis: Direction = Field((0.0, 1.0, 0.0), description="vortex axis direction")
    strength: float = Field(ge=-FLOAT32_MAX, le=FLOAT32_MAX, description="strength (m^4/s^2 so that F is an acceleration); the sign sets the turning sense; its peak acceleration is bounded like gravity")
    softening: float = Field(0.01, ge=MIN_LENGTH**2, le=MAX_MAGNITUDE**2, description="softening added to |r|^2 (m^2) so F stays finite on the axis")

    @model_validator(mode="after")
    def _peak_acceleration(self):
        peak = self.peak_acceleration()
        if peak > MAX_MAGNITUDE:
            raise InvalidAt(("strength",), f"gives a peak acceleration of {peak:.3g} m/s^2 (at |r| = sqrt(softening / 3)"
                                           f" = {math.sqrt(self.softening / 3.0):.3g} m), more than {MAX_MAGNITUDE:g} "
                                           "m/s^2; lower |strength| or raise softening")
        return self

    def peak_acceleration(self) -> float:
        """Largest |F| (m/s^2) over all offsets: |strength| r / (r^2 + s)^2 peaks at r^2 = s / 3."""
        return abs(self.strength) * 9.0 / (16.0 * math.sqrt(3.0)) * self.softening**-1.5
