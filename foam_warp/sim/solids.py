"""Kinematic solids of a scene: shapes, rigid motions, boundary conditions and push-out.

The device side lives in ``kernels/boundary.py``; this module turns ``SolidConfig`` and
``MotionConfig`` entries (DESIGN.md section 4) into its ``SolidParams`` struct and evaluates
the same motion formulas on the host for USD transforms.

Conventions: quaternions are (x, y, z, w); a keyframe's ``rotation_deg`` is an XYZ Euler
rotation in degrees applied about the world x axis first, then y, then z
(``q = qz * qy * qx``); a cylinder's ``axis`` (default y) is its local y axis turned
onto that direction; a mesh's OBJ origin is placed at ``center`` after scaling by ``scale``.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import warp as wp

from foam_warp.kernels import boundary
from foam_warp.sim.grid import Grid
from foam_warp.sim.obj import ObjMesh, read_obj

SHAPES = {"box": 0, "sphere": 1, "cylinder": 2, "mesh": 3}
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
    """One rigid motion evaluated on the host with the formulas of ``boundary.motion_pose``."""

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


def motion_params(motions: list[HostMotion], device) -> boundary.MotionParams:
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

    m = boundary.MotionParams()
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


def box_surface(half):
    """Quads of a box of half extents ``half`` (outward, counter-clockwise seen from outside)."""
    hx, hy, hz = half
    pts = np.array([[sx * hx, sy * hy, sz * hz] for sz in (-1, 1) for sy in (-1, 1) for sx in (-1, 1)], np.float32)
    quads = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]]
    return pts, np.full(6, 4, np.int32), np.array(quads, np.int32).reshape(-1)


def sphere_surface(radius: float, rings: int = 12, segments: int = 24):
    """Latitude-longitude tessellation of a sphere (triangles at the poles, quads elsewhere)."""
    pts = [[0.0, -radius, 0.0]]
    for r in range(1, rings):
        theta = np.pi * r / rings
        y = -radius * np.cos(theta)
        rho = radius * np.sin(theta)
        for s in range(segments):
            phi = 2.0 * np.pi * s / segments
            pts.append([rho * np.cos(phi), y, -rho * np.sin(phi)])
    pts.append([0.0, radius, 0.0])
    top = len(pts) - 1

    def ring(r, s):
        return 1 + (r - 1) * segments + s % segments

    counts, idx = [], []
    for s in range(segments):
        counts.append(3)
        idx += [0, ring(1, s + 1), ring(1, s)]
    for r in range(1, rings - 1):
        for s in range(segments):
            counts.append(4)
            idx += [ring(r, s), ring(r, s + 1), ring(r + 1, s + 1), ring(r + 1, s)]
    for s in range(segments):
        counts.append(3)
        idx += [ring(rings - 1, s), ring(rings - 1, s + 1), top]
    return np.array(pts, np.float32), np.array(counts, np.int32), np.array(idx, np.int32)


def cylinder_surface(radius: float, half_height: float, segments: int = 32):
    """Side quads and two n-gon caps of a cylinder along local y."""
    ang = 2.0 * np.pi * np.arange(segments) / segments
    ring = np.stack([radius * np.cos(ang), np.zeros(segments), -radius * np.sin(ang)], axis=1)
    bottom = ring + [0.0, -half_height, 0.0]
    top = ring + [0.0, half_height, 0.0]
    pts = np.concatenate([bottom, top]).astype(np.float32)
    counts, idx = [], []
    for s in range(segments):
        s1 = (s + 1) % segments
        counts.append(4)
        idx += [s, s1, segments + s1, segments + s]
    counts += [segments, segments]
    idx += list(range(segments - 1, -1, -1)) + list(range(segments, 2 * segments))
    return pts, np.array(counts, np.int32), np.array(idx, np.int32)


def signed_volume(points, triangles) -> float:
    a, b, c = (points[triangles[:, k]] for k in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def is_closed_oriented(triangles) -> bool:
    """True when every directed edge appears once and its reverse once (closed, consistent winding)."""
    edges = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    directed = {tuple(e) for e in edges.tolist()}
    return len(directed) == len(edges) and all((b, a) in directed for a, b in directed)


class SolidSet:
    """The scene's kinematic solids on one device.

    ``params`` (``boundary.SolidParams``) holds every solid's shape and motion; kernels evaluate
    the motion at the device clock, so the step stays capturable. Particles are pushed out to a
    distance ``margin`` (m, default 0.25 dx) from solids and kept ``wall_margin`` (1e-3 dx)
    inside the domain.
    """

    def __init__(self, configs, grid: Grid, device, scene_dir: Path | str = ".", margin: float | None = None):
        self.grid = grid
        self.device = wp.get_device(device)
        self.count = len(configs)
        self.names = [str(cfg_get(c, "name", f"solid_{i}")) for i, c in enumerate(configs)]
        self.margin = 0.25 * grid.dx if margin is None else float(margin)
        self.wall_margin = 1.0e-3 * grid.dx
        self.motions: list[HostMotion] = []
        self.surfaces = []
        self.meshes: list[wp.Mesh] = []
        shapes, sizes, mesh_ids, mesh_sign, reach = [], [], [], [], []
        for c in configs:
            shape = cfg_get(c, "shape")
            if shape not in SHAPES:
                raise ValueError(f"unknown solid shape {shape!r}")
            center = object_center(c)
            rest = np.array([0.0, 0.0, 0.0, 1.0])
            size = np.zeros(3)
            mid, sign, r = 0, 0, 0.0
            if shape == "box":
                size = 0.5 * np.asarray(cfg_get(c, "size"), dtype=np.float64)
                surface = box_surface(size)
            elif shape == "sphere":
                size[0] = float(cfg_get(c, "radius"))
                surface = sphere_surface(size[0])
            elif shape == "cylinder":
                size[:2] = float(cfg_get(c, "radius")), 0.5 * float(cfg_get(c, "height"))
                rest = quat_between([0.0, 1.0, 0.0], unit(cfg_get(c, "axis", (0.0, 1.0, 0.0)), "cylinder axis"))
                surface = cylinder_surface(size[0], size[1])
            else:
                mesh, sign, r, surface = self._load_mesh(c, Path(scene_dir))
                self.meshes.append(mesh)
                mid = mesh.id
            shapes.append(SHAPES[shape])
            sizes.append(size)
            mesh_ids.append(mid)
            mesh_sign.append(sign)
            reach.append(r)
            self.surfaces.append(surface)
            self.motions.append(HostMotion.from_config(cfg_get(c, "motion"), center, rest))

        def arr(values, dtype):
            if len(values) == 0:
                values = np.zeros((1,) + values.shape[1:], values.dtype)
            return wp.array(values, dtype=dtype, device=self.device)

        p = boundary.SolidParams()
        p.count = self.count
        p.shape = arr(np.array(shapes, np.int32), wp.int32)
        p.size = arr(np.array(sizes, np.float32).reshape(-1, 3), wp.vec3)
        p.mesh = arr(np.array(mesh_ids, np.uint64), wp.uint64)
        p.mesh_sign = arr(np.array(mesh_sign, np.int32), wp.int32)
        p.reach = arr(np.array(reach, np.float32), float)
        p.motion = motion_params(self.motions, self.device)
        self.params = p

    def _load_mesh(self, c, scene_dir: Path):
        path = Path(cfg_get(c, "path"))
        if not path.is_absolute():
            path = scene_dir / path
        obj = read_obj(path)
        scale = np.broadcast_to(np.asarray(cfg_get(c, "scale", 1.0), dtype=np.float64), (3,))
        points = obj.points * scale
        counts, indices = obj.face_vertex_counts, obj.face_vertex_indices.copy()
        if np.prod(scale) < 0:
            indices = self._reverse_faces(counts, indices)
        tris = ObjMesh(points, counts, indices).triangles()
        closed = is_closed_oriented(tris)
        if closed and signed_volume(points, tris) < 0:
            indices = self._reverse_faces(counts, indices)
            tris = tris[:, ::-1].copy()
        sign = boundary.MESH_SIGN_RAYS if closed else boundary.MESH_SIGN_WINDING
        mesh = wp.Mesh(
            points=wp.array(points.astype(np.float32), dtype=wp.vec3, device=self.device),
            indices=wp.array(tris.reshape(-1), dtype=wp.int32, device=self.device),
            support_winding_number=not closed,
        )
        diameter = float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))
        return mesh, int(sign), 1.01 * diameter + 1e-6, (points.astype(np.float32), counts, indices)

    @staticmethod
    def _reverse_faces(counts, indices):
        out = indices.copy()
        start = 0
        for n in counts:
            out[start : start + n] = indices[start : start + n][::-1]
            start += n
        return out

    def mark_cells(self, sim_time, cell_type) -> None:
        """Cells whose centre is inside a solid at ``sim_time[0]`` become SOLID; others are untouched."""
        boundary.mark_solid_cells(self.params, sim_time, self.grid.lower, self.grid.dx, cell_type)

    def set_boundary_faces(self, sim_time, cell_type, face_u, face_v, face_w) -> None:
        """Domain-wall faces -> 0; faces with a SOLID cell on either side -> the solid's normal velocity."""
        boundary.set_boundary_faces(self.params, sim_time, self.grid.lower, self.grid.dx, cell_type, face_u, face_v, face_w)

    def push_out(self, sim_time, particle_x, particle_v, particle_count) -> None:
        """Particles in ``[0, particle_count[0])`` end outside every solid (distance ``margin``) and
        inside the domain, with no velocity into a solid (relative to it) or through a wall."""
        boundary.push_out_particles(
            self.params, sim_time, self.grid.lower, self.grid.upper, self.margin, self.wall_margin,
            particle_count, particle_x, particle_v,
        )

    def query(self, points, t: float):
        """Host helper (allocates; not for the step): (phi (N,), normal (N, 3), velocity (N, 3)) of the
        solids' union at world ``points`` (N, 3) and time ``t``."""
        pts = np.ascontiguousarray(np.asarray(points, dtype=np.float32).reshape(-1, 3))
        x = wp.array(pts, dtype=wp.vec3, device=self.device)
        phi = wp.empty(len(pts), dtype=float, device=self.device)
        normal = wp.empty(len(pts), dtype=wp.vec3, device=self.device)
        vel = wp.empty(len(pts), dtype=wp.vec3, device=self.device)
        boundary.query_points(self.params, float(t), x, phi, normal, vel)
        return phi.numpy(), normal.numpy(), vel.numpy()

    def transform_at(self, index: int, t: float) -> np.ndarray:
        """4x4 world matrix of solid ``index`` at time ``t``, column-vector convention
        (world = M @ [x, 1], translation in the last column); USD's row-vector matrices are ``M.T``."""
        return self.motions[index].matrix(t)

    def mesh(self, index: int):
        """(points (N, 3) float32 in the local frame, face_vertex_counts int32, face_vertex_indices int32):
        a tessellation of a box, sphere or cylinder, or the OBJ's polygons (scaled) for a mesh."""
        return self.surfaces[index]
