"""Kinematic solids of a scene: shapes, boundary conditions and push-out.

The device side lives in ``kernels/boundary.py``; this module turns ``SolidConfig`` entries
(docs/scenes.md) into its ``SolidParams`` struct, their motions through
``foam_warp.sim.motion`` (which also evaluates them on the host for USD transforms).

Conventions: a cylinder's ``axis`` (default y) is its local y axis turned onto that direction;
a mesh's OBJ origin is placed at ``center`` after scaling by ``scale``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import warp as wp

from foam_warp.kernels import boundary
from foam_warp.sim.grid import Grid
from foam_warp.sim.motion import HostMotion, cfg_get, motion_params, object_center, quat_between, unit
from foam_warp.sim.obj import ObjMesh, read_obj

SHAPES = {"box": 0, "sphere": 1, "cylinder": 2, "mesh": 3}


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
