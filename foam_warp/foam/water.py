"""The water as the foam stage sees it: only what the USD cache holds (issue 11 point 4).

Every emission interval (an output frame, or a step with ``foam.every_step``) the foam stage reads
the water's positions, velocities and accelerations (kernels/foam_water.py) and nothing else of
the solver: the grid velocity and the cell types it advects and classifies the foam with are
rebuilt from those particles with the solver's own kernels (its P2G, cell
marking, extrapolation into the air, the solids' boundary faces), at the interval's end time.
A full run and a re-run from its cache (``--water-from``, foam_warp/foam/rerun.py) therefore
feed the foam the same arrays, and give the same foam (bit for bit on the CPU).

The rebuild and the foam's clock are device work with fixed launch sizes and no host read (the
interval's end step is a device index, ``end_step``, set before the interval), so on CUDA the
simulation replays them as CUDA graphs.
"""
from __future__ import annotations

import warp as wp

from foam_warp.kernels import foam_water
from foam_warp.sim.state import GridState
from foam_warp.sim.transfer import extrapolate_faces, mark_cells, particles_to_grid


class FoamWater:
    """Rebuilt grid fields and the per-particle accelerations, for ``capacity`` water particles.

    ``forces`` (BodyForces) are the scene's body forces, which the maps' D discounts.
    ``fields`` (GridState: face_u/v/w in m/s, cell_type; allocated only ``with_fields``, i.e. with
    foam) is what FoamSystem advects and emits with; ``accelerations`` ((capacity,) vec3, m/s^2) what the cache stores; ``dv`` ((capacity,)
    float, m/s) what the splat reads as D; ``end_step`` ((1,) int32) the index of the interval's
    last step (set by the caller); ``clock`` ((1,) float, s) the time the solids are placed at.

    ``workspace`` (foam_warp/workspace.py) is the scratch shared with the solver: the rebuild
    runs between steps and writes only its transfer scratch (never ``particle_dv_sum``).
    None of these arrays carries state from one frame to the next (a checkpoint needs none of
    them: every one is rewritten from the water and ``end_step`` before it is read).
    """

    def __init__(self, grid, capacity: int, solids, forces, workspace, device, with_fields: bool):
        self.grid = grid
        self.solids = solids
        self.forces = forces
        self.device = wp.get_device(device)
        self.fields = GridState.allocate(grid, self.device) if with_fields else None
        self._scratch = workspace.transfer
        self.accelerations = wp.zeros(capacity, dtype=wp.vec3, device=self.device)
        self.dv = wp.zeros(capacity, dtype=float, device=self.device)
        self.end_step = wp.zeros(1, dtype=wp.int32, device=self.device)
        self.clock = wp.zeros(1, dtype=float, device=self.device)

    def set_accelerations(self, dv_sum, count, step_dt: float) -> None:
        """From the solver's velocity change over its last step (a full run)."""
        foam_water.accelerations(dv_sum, count, step_dt, self.accelerations)

    def update_dv(self, water, step_dt: float) -> None:
        """``dv`` (the maps' D: the acceleration other than free flight, kernels/foam_water.py) from
        ``accelerations`` and the positions of ``water``'s live particles."""
        foam_water.speed_change(self.accelerations, water.particle_x, water.particle_count, step_dt, self.forces,
                                self.dv)

    def set_clock(self, back: int, step_dt: float) -> None:
        """``clock`` to the end of step ``end_step - back`` (on the device)."""
        foam_water.interval_clock(self.end_step, back, step_dt, self.clock)

    def rebuild(self, water, step_dt: float) -> None:
        """Fields from ``water`` (WaterState: particle_x, particle_v, particle_affine,
        particle_count) with the solids at the end of step ``end_step``; ``clock`` is left there."""
        f, s, g = self.fields, self._scratch, self.grid
        self.set_clock(0, step_dt)
        particles_to_grid(g, water, f, s, apic=False)
        mark_cells(g, water, self.solids, self.clock, f.cell_type)
        extrapolate_faces(f, s)
        self.solids.set_boundary_faces(self.clock, f.cell_type, f.face_u, f.face_v, f.face_w)
