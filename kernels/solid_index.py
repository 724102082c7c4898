"""Which solid holds a point: for the host's reports of what starts inside a solid (the water
blocks' seeded particles, the camera), the index of the solid a point lies deepest in.

The signed distances are ``boundary.solid_local_sdf``'s at the solids' poses of time ``t``, so
a point is inside exactly where the solver's union of solids (``boundary.solids_query``) says so.
"""
import numpy as np
import warp as wp

from .boundary import SolidParams, solid_local_sdf
from .motion import motion_pose

wp.set_module_options({"enable_backward": False})


@wp.kernel
def solid_index_kernel(params: SolidParams, t: float, x: wp.array[wp.vec3], index: wp.array[wp.int32]):
    tid = wp.tid()
    best = float(0.0)
    found = int(-1)
    for s in range(params.count):
        pose = motion_pose(params.motion, s, t)
        phi, n = solid_local_sdf(params, s, wp.transform_point(wp.transform_inverse(pose), x[tid]))
        if phi < best:
            best = phi
            found = s
    index[tid] = found


def solid_index(params: SolidParams, t: float, points, device) -> np.ndarray:
    """(N,) int32: the solid each of ``points`` ((N, 3), m) lies deepest in at time ``t`` (s),
    -1 outside every solid. Allocates and reads back: a host helper, not for the step."""
    pts = np.ascontiguousarray(np.asarray(points, dtype=np.float32).reshape(-1, 3))
    if len(pts) == 0 or params.count == 0:
        return np.full(len(pts), -1, np.int32)
    index = wp.empty(len(pts), dtype=wp.int32, device=device)
    wp.launch(solid_index_kernel, dim=len(pts), inputs=[params, float(t), wp.array(pts, dtype=wp.vec3, device=device)],
              outputs=[index], device=device)
    return index.numpy()
