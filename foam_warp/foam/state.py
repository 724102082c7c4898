"""Device state of the foam stage: foam particles and the foam-sourcing triangles."""
from __future__ import annotations

from dataclasses import dataclass

import warp as wp

from foam_warp.kernels import marching_squares


@dataclass
class FoamState:
    """Foam particles; live particles are [0, foam_count[0]), in emission order after compaction.

    foam_x: (capacity,) vec3, position, m
    foam_v: (capacity,) vec3, velocity, m/s
    foam_age: (capacity,) float, time since emission, s
    foam_lifetime: (capacity,) float, age at which the particle expires, s
    foam_kind: (capacity,) int32, 0 spray, 1 surface foam, 2 bubble (kernels/foam_advect.py)
    foam_id: (capacity,) int64, unique id, stable over the particle's life
    foam_count: (1,) int32, live count, on the device
    next_id: (1,) int64, next id to hand out
    capacity: fixed allocation (``foam.max_particles``)
    """

    foam_x: wp.array
    foam_v: wp.array
    foam_age: wp.array
    foam_lifetime: wp.array
    foam_kind: wp.array
    foam_id: wp.array
    foam_count: wp.array
    next_id: wp.array
    capacity: int

    @staticmethod
    def allocate(capacity: int, device) -> "FoamState":
        return FoamState(
            foam_x=wp.zeros(capacity, dtype=wp.vec3, device=device),
            foam_v=wp.zeros(capacity, dtype=wp.vec3, device=device),
            foam_age=wp.zeros(capacity, dtype=float, device=device),
            foam_lifetime=wp.zeros(capacity, dtype=float, device=device),
            foam_kind=wp.zeros(capacity, dtype=wp.int32, device=device),
            foam_id=wp.zeros(capacity, dtype=wp.int64, device=device),
            foam_count=wp.zeros(1, dtype=wp.int32, device=device),
            next_id=wp.zeros(1, dtype=wp.int64, device=device),
            capacity=int(capacity),
        )

    def particle_arrays(self) -> tuple:
        """(x, v, age, lifetime, kind, id): the per-particle arrays, in the order compaction uses."""
        return (self.foam_x, self.foam_v, self.foam_age, self.foam_lifetime, self.foam_kind, self.foam_id)


@dataclass
class TriangleState:
    """Foam-sourcing triangles of one emission (marching squares over C*, then Eq 9-10).

    tri_xy: (tri_capacity, 3) vec2, vertices in pixels (node (i, j) at (i*h, j*h)), counter-clockwise
    tri_world: (tri_capacity, 3) vec3, the same vertices in world space, m
    tri_count: (1,) int32, triangles of the last emission, on the device
    tri_expected: (tri_capacity,) float, expected foam particles per triangle E_t (0 past tri_count)
    tri_emit: (tri_capacity,) int32, foam particles per triangle n_t (0 past tri_count)
    tri_offset: (tri_capacity,) int32, exclusive scan of tri_emit
    cell_tris: ((Ny-1)(Nx-1),) int32, triangles per lattice cell
    cell_offset: ((Ny-1)(Nx-1),) int32, exclusive scan of cell_tris
    tri_capacity: 4 (Nx-1)(Ny-1)
    """

    tri_xy: wp.array
    tri_world: wp.array
    tri_count: wp.array
    tri_expected: wp.array
    tri_emit: wp.array
    tri_offset: wp.array
    cell_tris: wp.array
    cell_offset: wp.array
    tri_capacity: int

    @staticmethod
    def allocate(nx: int, ny: int, device) -> "TriangleState":
        cells = max(nx - 1, 0) * max(ny - 1, 0)
        cap = marching_squares.triangle_capacity(nx, ny)
        return TriangleState(
            tri_xy=wp.zeros((cap, 3), dtype=wp.vec2, device=device),
            tri_world=wp.zeros((cap, 3), dtype=wp.vec3, device=device),
            tri_count=wp.zeros(1, dtype=wp.int32, device=device),
            tri_expected=wp.zeros(cap, dtype=float, device=device),
            tri_emit=wp.zeros(cap, dtype=wp.int32, device=device),
            tri_offset=wp.zeros(cap, dtype=wp.int32, device=device),
            cell_tris=wp.zeros(cells, dtype=wp.int32, device=device),
            cell_offset=wp.zeros(cells, dtype=wp.int32, device=device),
            tri_capacity=cap,
        )
