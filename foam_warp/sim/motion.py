"""Rigid motions of solids and emitters (``MotionConfig``, docs/scenes.md): the device struct
of ``kernels/motion.py`` and the same formulas evaluated on the host (USD transforms, checks).

Conventions: quaternions are (x, y, z, w); a keyframe's ``rotation_deg`` is an XYZ Euler
rotation in degrees applied about the world x axis first, then y, then z (``q = qz * qy * qx``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from foam_warp.kernels.motion import MotionParams

MOTIONS = {"static": 0, "rotate": 1, "translate": 2, "keyframes": 3}


def cfg_get(obj, key, default=None):
    """``obj.key`` (models, namespaces) or ``obj[key]`` (dicts), ``default`` when absent or None."""
    if obj is None:
        return default
    value = obj.get(key) if isinstance(obj, dict) else getattr(obj, key, None)
    return default if value is None else value


def quat_mul(a, b) -> np.ndarray:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def quat_conj(q) -> np.ndarray:
    return np.array([-q[0], -q[1], -q[2], q[3]])


def quat_from_axis_angle(axis, angle: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=np.float64)
    return np.concatenate([axis * np.sin(0.5 * angle), [np.cos(0.5 * angle)]])


def quat_to_axis_angle(q):
    """Axis and angle in [0, pi] of the rotation ``q`` (as Warp's ``quat_to_axis_angle``)."""
    v = np.asarray(q[:3], dtype=np.float64)
    n = np.linalg.norm(v)
    axis = v / n if n > 0 else np.zeros(3)
    if q[3] < 0:
        axis = -axis
    return axis, 2.0 * np.arctan2(n, abs(q[3]))


def quat_to_matrix(q) -> np.ndarray:
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_rotate(q, v) -> np.ndarray:
    return quat_to_matrix(q) @ np.asarray(v, dtype=np.float64)


def quat_slerp(q0, q1, s: float) -> np.ndarray:
    """Shortest-arc slerp, the formula of Warp's ``quat_slerp``: ``q0 * exp(s log(q0^-1 q1))``."""
    axis, angle = quat_to_axis_angle(quat_mul(quat_conj(q0), q1))
    return quat_mul(q0, quat_from_axis_angle(axis, s * angle))


def quat_from_euler_xyz_deg(deg) -> np.ndarray:
    """Rotation about x, then y, then z (world axes), angles in degrees."""
    rx, ry, rz = np.radians(np.asarray(deg, dtype=np.float64))
    qx = quat_from_axis_angle([1, 0, 0], rx)
    qy = quat_from_axis_angle([0, 1, 0], ry)
    qz = quat_from_axis_angle([0, 0, 1], rz)
    return quat_mul(qz, quat_mul(qy, qx))


def quat_between(a, b) -> np.ndarray:
    """Shortest rotation taking unit vector ``a`` onto unit vector ``b``."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    d = float(np.dot(a, b))
    if d < -1.0 + 1e-12:
        perp = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(perp) < 1e-6:
            perp = np.cross(a, [0.0, 0.0, 1.0])
        return quat_from_axis_angle(perp / np.linalg.norm(perp), np.pi)
    q = np.concatenate([np.cross(a, b), [1.0 + d]])
    return q / np.linalg.norm(q)


def object_center(cfg) -> np.ndarray:
    """``center`` of a solid or emitter config; with keyframes motion and no centre, the first key's position."""
    center = cfg_get(cfg, "center")
    if center is None:
        keys = cfg_get(cfg_get(cfg, "motion"), "keyframes") or []
        center = cfg_get(keys[0], "position", (0.0, 0.0, 0.0)) if keys else (0.0, 0.0, 0.0)
    return np.asarray(center, dtype=np.float64)


def unit(v, what: str) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v)
    if not np.isfinite(n) or n == 0.0:
        raise ValueError(f"{what} must be a non-zero vector, got {v.tolist()}")
    return v / n


@dataclass
class HostMotion:
    """One rigid motion evaluated on the host with the formulas of ``kernels/motion.py``'s ``motion_pose``."""

    kind: int
    rest_position: np.ndarray
    rest_rotation: np.ndarray
    axis: np.ndarray
    pivot: np.ndarray
    angular_velocity: float
    velocity: np.ndarray
    key_time: np.ndarray
    key_position: np.ndarray
    key_rotation: np.ndarray

    @staticmethod
    def from_config(motion, rest_position, rest_rotation=(0.0, 0.0, 0.0, 1.0)) -> "HostMotion":
        """From a ``MotionConfig`` (or None: static) and the object's rest pose."""
        kind_name = cfg_get(motion, "type", "static")
        if kind_name not in MOTIONS:
            raise ValueError(f"unknown motion type {kind_name!r}")
        rest_position = np.asarray(rest_position, dtype=np.float64)
        axis = unit(cfg_get(motion, "axis", (0.0, 1.0, 0.0)), "motion.axis")
        pivot = np.asarray(cfg_get(motion, "pivot", rest_position), dtype=np.float64)
        keys = list(cfg_get(motion, "keyframes", []) or [])
        if kind_name == "keyframes" and not keys:
            raise ValueError("motion type keyframes needs at least one keyframe")
        key_time = np.array([float(cfg_get(k, "time", 0.0)) for k in keys], dtype=np.float64)
        if np.any(np.diff(key_time) <= 0):
            raise ValueError(f"keyframe times must increase strictly, got {key_time.tolist()}")
        key_position = np.array([cfg_get(k, "position", rest_position) for k in keys], dtype=np.float64).reshape(-1, 3)
        key_rotation = np.array(
            [quat_from_euler_xyz_deg(cfg_get(k, "rotation_deg", (0.0, 0.0, 0.0))) for k in keys], dtype=np.float64
        ).reshape(-1, 4)
        if kind_name != "keyframes":
            key_time, key_position, key_rotation = key_time[:0], key_position[:0], key_rotation[:0]
        return HostMotion(
            kind=MOTIONS[kind_name],
            rest_position=rest_position,
            rest_rotation=np.asarray(rest_rotation, dtype=np.float64),
            axis=axis,
            pivot=pivot,
            angular_velocity=float(cfg_get(motion, "angular_velocity", 0.0)),
            velocity=np.asarray(cfg_get(motion, "velocity", (0.0, 0.0, 0.0)), dtype=np.float64),
            key_time=key_time,
            key_position=key_position,
            key_rotation=key_rotation,
        )

    def _segment(self, t: float):
        n = len(self.key_time)
        seg = 0
        for k in range(n - 1):
            if self.key_time[k] <= t:
                seg = k
        if n == 1:
            return seg, 0.0
        t0, t1 = self.key_time[seg], self.key_time[seg + 1]
        return seg, float(np.clip((t - t0) / (t1 - t0), 0.0, 1.0))

    def pose(self, t: float):
        """(position (3,), unit quaternion (4,) xyzw) at time ``t``."""
        p = self.rest_position.copy()
        q = self.rest_rotation.copy()
        if self.kind == MOTIONS["rotate"]:
            r = quat_from_axis_angle(self.axis, self.angular_velocity * t)
            p = self.pivot + quat_rotate(r, p - self.pivot)
            q = quat_mul(r, q)
        elif self.kind == MOTIONS["translate"]:
            p = p + self.velocity * t
        elif self.kind == MOTIONS["keyframes"]:
            seg, s = self._segment(t)
            if len(self.key_time) > 1:
                p = (1.0 - s) * self.key_position[seg] + s * self.key_position[seg + 1]
                q = quat_mul(quat_slerp(self.key_rotation[seg], self.key_rotation[seg + 1], s), q)
            else:
                p = self.key_position[0].copy()
                q = quat_mul(self.key_rotation[0], q)
        return p, q / np.linalg.norm(q)

    def velocity_at(self, t: float, x) -> np.ndarray:
        """Rigid velocity (m/s) at world point ``x`` and time ``t`` (zero outside the keyframes)."""
        x = np.asarray(x, dtype=np.float64)
        if self.kind == MOTIONS["rotate"]:
            return np.cross(self.axis * self.angular_velocity, x - self.pivot)
        if self.kind == MOTIONS["translate"]:
            return self.velocity.copy()
        if self.kind == MOTIONS["keyframes"] and len(self.key_time) > 1:
            if self.key_time[0] <= t < self.key_time[-1]:
                seg, _ = self._segment(t)
                dt = self.key_time[seg + 1] - self.key_time[seg]
                axis, angle = quat_to_axis_angle(quat_mul(self.key_rotation[seg + 1], quat_conj(self.key_rotation[seg])))
                p, _ = self.pose(t)
                return (self.key_position[seg + 1] - self.key_position[seg]) / dt + np.cross(axis * angle / dt, x - p)
        return np.zeros(3)

    def matrix(self, t: float) -> np.ndarray:
        """4x4 world matrix at time ``t``, column-vector convention (world = M @ [x, 1])."""
        p, q = self.pose(t)
        m = np.eye(4)
        m[:3, :3] = quat_to_matrix(q)
        m[:3, 3] = p
        return m


def motion_params(motions: list[HostMotion], device) -> MotionParams:
    """Device struct of the given motions (key tables flattened, at least one entry per array)."""
    n = len(motions)
    kinds = np.array([m.kind for m in motions], dtype=np.int32)
    counts = np.array([len(m.key_time) for m in motions], dtype=np.int32)
    offsets = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int32) if n else counts

    def stack(values, width):
        values = [np.asarray(v, dtype=np.float32).reshape(-1, width) for v in values]
        out = np.concatenate(values) if values else np.zeros((0, width), np.float32)
        return out if len(out) else np.zeros((1, width), np.float32)

    def arr(values, dtype):
        values = np.asarray(values)
        if len(values) == 0:
            values = np.zeros((1,) + values.shape[1:], values.dtype)
        return wp.array(values, dtype=dtype, device=device)

    m = MotionParams()
    m.kind = arr(kinds, wp.int32)
    m.rest_position = arr(stack([x.rest_position for x in motions], 3), wp.vec3)
    m.rest_rotation = arr(stack([x.rest_rotation for x in motions], 4), wp.quat)
    m.axis = arr(stack([x.axis for x in motions], 3), wp.vec3)
    m.pivot = arr(stack([x.pivot for x in motions], 3), wp.vec3)
    m.angular_velocity = arr(np.array([x.angular_velocity for x in motions], np.float32), float)
    m.velocity = arr(stack([x.velocity for x in motions], 3), wp.vec3)
    m.key_offset = arr(offsets, wp.int32)
    m.key_count = arr(counts, wp.int32)
    m.key_time = arr(stack([x.key_time for x in motions], 1).reshape(-1), float)
    m.key_position = arr(stack([x.key_position for x in motions], 3), wp.vec3)
    m.key_rotation = arr(stack([x.key_rotation for x in motions], 4), wp.quat)
    return m
