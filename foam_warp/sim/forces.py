"""Body forces of a scene: gravity (``fluid.gravity``) and the ``forces`` list (vortex fields)."""
from __future__ import annotations

import numpy as np
import warp as wp

from ..kernels import forces as fk


class BodyForces:
    """Adds ``dt * (gravity + sum of vortex fields)`` to the MAC faces (``kernels/forces.py``).

    ``gravity`` is the scene's ``fluid.gravity`` (m/s^2) and ``configs`` its ``forces`` list
    (``ForceConfig``: center, axis, strength, softening); the fields live in device arrays built here.
    """

    def __init__(self, gravity, configs, grid, device):
        self.grid = grid
        self.gravity = tuple(float(g) for g in gravity)
        device = wp.get_device(device)
        vortices = [c for c in configs if c.type == "vortex"]
        axes = np.array([c.axis for c in vortices], np.float64).reshape(-1, 3)
        axes /= np.maximum(np.linalg.norm(axes, axis=1, keepdims=True), 1e-30)

        def arr(values, dtype, width):
            return wp.array(np.asarray(values, np.float32).reshape((-1,) + width), dtype=dtype, device=device)

        self.vortex_center = arr([c.center for c in vortices], wp.vec3, (3,))
        self.vortex_axis = arr(axes, wp.vec3, (3,))
        self.vortex_strength = arr([c.strength for c in vortices], float, ())
        self.vortex_softening = arr([c.softening for c in vortices], float, ())

    def apply(self, dt, face_u, face_v, face_w) -> None:
        """``dt``: (1,) device array, the substep length (s)."""
        fk.add_body_forces(
            self.grid.lower, self.grid.dx, self.gravity, self.vortex_center, self.vortex_axis, self.vortex_strength,
            self.vortex_softening, dt, face_u, face_v, face_w,
        )
