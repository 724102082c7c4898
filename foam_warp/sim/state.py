"""Device state of the water: particles, MAC faces and the transfer scratch.

Everything is allocated once, when a scene is built; a step only writes into these arrays.
"""
from __future__ import annotations

from dataclasses import dataclass

import warp as wp

from .grid import Grid


def _scan_temp(count: int, device):
    """The exclusive scan's scratch, allocated once (no allocation inside the step's graph)."""
    device = wp.get_device(device)
    if not device.is_cuda:
        return None
    size = wp.utils.array_scan_temp_storage_size(count, wp.int32, device=device)
    return wp.empty(max(size, 1), dtype=wp.uint8, device=device)


@dataclass
class WaterState:
    """FLIP particles. ``capacity`` slots are allocated; live particles are ``[0, particle_count[0])``.

    - ``particle_x``: (capacity,) vec3, position, m
    - ``particle_v``: (capacity,) vec3, velocity, m/s
    - ``particle_affine``: (capacity,) mat33, APIC affine matrix C, 1/s (zero unless transfer is apic)
    - ``particle_id``: (capacity,) int64, unique stable id
    - ``particle_count``: (1,) int32, live count, on device
    - ``next_id``: (1,) int64, the next id to hand out
    """

    particle_x: wp.array
    particle_v: wp.array
    particle_affine: wp.array
    particle_id: wp.array
    particle_count: wp.array
    next_id: wp.array
    capacity: int

    @classmethod
    def allocate(cls, capacity: int, device) -> "WaterState":
        """Zeroed state of ``capacity`` slots with no live particle."""
        return cls(
            particle_x=wp.zeros(capacity, dtype=wp.vec3, device=device),
            particle_v=wp.zeros(capacity, dtype=wp.vec3, device=device),
            particle_affine=wp.zeros(capacity, dtype=wp.mat33, device=device),
            particle_id=wp.zeros(capacity, dtype=wp.int64, device=device),
            particle_count=wp.zeros(1, dtype=wp.int32, device=device),
            next_id=wp.zeros(1, dtype=wp.int64, device=device),
            capacity=int(capacity),
        )


@dataclass
class GridState:
    """MAC grid fields (see ``kernels/common.py`` for where faces sit).

    - ``face_u``, ``face_v``, ``face_w``: face velocities, m/s, shapes ``Grid.u_shape``, ``v_shape``, ``w_shape``
    - ``cell_type``: ``Grid.shape`` int32, AIR / FLUID / SOLID
    """

    face_u: wp.array
    face_v: wp.array
    face_w: wp.array
    cell_type: wp.array

    @classmethod
    def allocate(cls, grid: Grid, device) -> "GridState":
        return cls(
            face_u=wp.zeros(grid.u_shape, dtype=float, device=device),
            face_v=wp.zeros(grid.v_shape, dtype=float, device=device),
            face_w=wp.zeros(grid.w_shape, dtype=float, device=device),
            cell_type=wp.zeros(grid.shape, dtype=wp.int32, device=device),
        )


@dataclass
class TransferState:
    """Scratch of the particle-grid transfers, one set per face component (u, v, w).

    - ``face_*_old``: the P2G velocities, before forces and pressure, m/s (the FLIP update subtracts them)
    - ``face_*_weight``: summed trilinear P2G weights of the scatter (the CPU's P2G; dimensionless)
    - ``face_*_tmp``, ``face_*_valid_a``, ``face_*_valid_b``: extrapolation ping-pong buffers
      (velocity m/s; int32 masks, 1 where a face holds a velocity)
    - ``particle_dv_sum``: (capacity,) vec3, the velocity change summed over a step's substeps, m/s
    - ``sort_key`` (2 capacity,), ``sort_index`` (capacity,): int32, the cell sort's cells and slots, and the
      particle indices in cell order (``kernels/p2g.py``); ``scan_temp``: the scan's scratch on CUDA (None on the CPU)
    - ``cell_count``, ``cell_start``: (cells + 1,) int32, particles per cell and their start in cell order
    - ``sorted_x``, ``sorted_v``, ``sorted_affine``: (capacity,) the particles' x, v, C in cell order
    """

    face_u_old: wp.array
    face_v_old: wp.array
    face_w_old: wp.array
    face_u_weight: wp.array
    face_v_weight: wp.array
    face_w_weight: wp.array
    face_u_tmp: wp.array
    face_v_tmp: wp.array
    face_w_tmp: wp.array
    face_u_valid_a: wp.array
    face_v_valid_a: wp.array
    face_w_valid_a: wp.array
    face_u_valid_b: wp.array
    face_v_valid_b: wp.array
    face_w_valid_b: wp.array
    particle_dv_sum: wp.array
    sort_key: wp.array
    sort_index: wp.array
    cell_count: wp.array
    cell_start: wp.array
    scan_temp: wp.array | None
    sorted_x: wp.array
    sorted_v: wp.array
    sorted_affine: wp.array

    @classmethod
    def allocate(cls, grid: Grid, capacity: int, device) -> "TransferState":
        arrays = {}
        for c, shape in zip("uvw", (grid.u_shape, grid.v_shape, grid.w_shape)):
            for suffix in ("old", "weight", "tmp"):
                arrays[f"face_{c}_{suffix}"] = wp.zeros(shape, dtype=float, device=device)
            for suffix in ("valid_a", "valid_b"):
                arrays[f"face_{c}_{suffix}"] = wp.zeros(shape, dtype=wp.int32, device=device)
        return cls(
            **arrays,
            particle_dv_sum=wp.zeros(capacity, dtype=wp.vec3, device=device),
            sort_key=wp.zeros(2 * capacity, dtype=wp.int32, device=device),
            sort_index=wp.zeros(capacity, dtype=wp.int32, device=device),
            cell_count=wp.zeros(grid.cell_count + 1, dtype=wp.int32, device=device),
            cell_start=wp.zeros(grid.cell_count + 1, dtype=wp.int32, device=device),
            scan_temp=_scan_temp(grid.cell_count + 1, device),
            sorted_x=wp.zeros(capacity, dtype=wp.vec3, device=device),
            sorted_v=wp.zeros(capacity, dtype=wp.vec3, device=device),
            sorted_affine=wp.zeros(capacity, dtype=wp.mat33, device=device),
        )
