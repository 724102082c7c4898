"""Particle-to-grid transfer of the water (the scatter on the CPU, sort and gather on CUDA), and
the two grid stages that follow it wherever a grid is built from the particles: marking the cell
types and extrapolating the face velocities into the air. The solver (every substep) and the
foam's rebuilt fields (foam_warp/foam/water.py) both call these, so they build a grid the same way.

``kernels/p2g.py`` describes both. The CPU keeps the serial atomic scatter: it is deterministic
there and the gather's re-reading of neighbour cells would cost the one-thread CPU kernels several
times the scatter. On CUDA the sort (histogram, scan, counting sort, copy in cell order) and the
atomic-free gather run every substep, so a shuffled particle order costs the same as a sorted
one except for the sort's copy. Both give the same face velocities up to float rounding.
"""
from __future__ import annotations

from ..kernels import extrapolate, p2g
from .grid import Grid
from .state import GridState, TransferState, WaterState

METHODS = ("scatter", "gather")
EXTRAPOLATION_LAYERS = 4
"""Layers of air cells the face velocities are extended into before G2P and advection."""


def default_method(device) -> str:
    return "gather" if device.is_cuda else "scatter"


def particles_to_grid(grid: Grid, water: WaterState, fields: GridState, scratch: TransferState, apic: bool,
                      method: str | None = None) -> None:
    """P2G of the live particles onto ``fields.face_*`` (and the copy in ``scratch.face_*_old``).

    ``method`` "scatter" or "gather"; None picks by device (``default_method``)."""
    w, f, s = water, fields, scratch
    method = default_method(w.particle_x.device) if method is None else method
    if method == "scatter":
        p2g.p2g_scatter(
            w.particle_x, w.particle_v, w.particle_affine, w.particle_count, grid.lower, grid.dx, apic,
            f.face_u, f.face_v, f.face_w, s.face_u_weight, s.face_v_weight, s.face_w_weight,
            s.face_u_old, s.face_v_old, s.face_w_old,
        )
    elif method == "gather":
        p2g.sort_by_cell(
            w.particle_x, w.particle_v, w.particle_affine, w.particle_count, grid.lower, grid.dx, grid.shape, apic,
            s.sort_key, s.sort_index, s.cell_count, s.cell_start, s.sorted_x, s.sorted_v, s.sorted_affine, s.scan_temp,
        )
        p2g.p2g_gather(
            s.sorted_x, s.sorted_v, s.sorted_affine, s.cell_start, grid.shape, grid.lower, grid.dx, apic,
            f.face_u, f.face_v, f.face_w, s.face_u_old, s.face_v_old, s.face_w_old,
        )
    else:
        raise ValueError(f"P2G method must be one of {METHODS}, got {method!r}")


def mark_cells(grid: Grid, water: WaterState, solids, sim_time, cell_type) -> None:
    """``cell_type``: SOLID inside the solids at ``sim_time[0]`` (device clock, s), FLUID where a live
    particle lies, AIR elsewhere."""
    p2g.clear_cells(cell_type)
    solids.mark_cells(sim_time, cell_type)
    p2g.mark_fluid(water.particle_x, water.particle_count, grid.lower, grid.dx, cell_type)


def extrapolate_faces(fields: GridState, scratch: TransferState) -> None:
    """Extends ``fields.face_*`` ``EXTRAPOLATION_LAYERS`` cells into the air (``kernels/extrapolate.py``),
    with ``scratch``'s ping-pong buffers."""
    f, s = fields, scratch
    for axis, c in enumerate("uvw"):
        extrapolate.extrapolate_velocity(
            f.cell_type, axis, EXTRAPOLATION_LAYERS, getattr(f, f"face_{c}"),
            getattr(s, f"face_{c}_tmp"), getattr(s, f"face_{c}_valid_a"), getattr(s, f"face_{c}_valid_b"),
        )
