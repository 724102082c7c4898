"""Inverse projection of screen points back to world space (Kim & Kim 2022, Eq 9-10).

A screen point has pixel coordinates (x_p, y_p) on a ``W x H`` screen and the depth-map
value z_p = z' (clip-space z, not divided by w; Eq 2). With ``s = 2 x_p/W - 1`` and
``t = 2 y_p/H - 1`` (NDC), the clip vector is ``(s w, t w, z_p, w)`` and its world point
``Q (s w, t w, z_p, w)^T`` must have a fourth component of 1, which fixes

    w = (1 - q43 z_p) / (q41 s + q42 t + q44)        (Eq 10, q = Q = P^-1, 1-based)

and the point is the first three components of that product (Eq 9).
"""
import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.func
def unproject(Q: wp.mat44, W: float, H: float, xp: float, yp: float, zp: float):
    """World position (m) of the screen point (x_p, y_p) px with depth z_p (Eq 9-10)."""
    s = 2.0 * xp / W - 1.0
    t = 2.0 * yp / H - 1.0
    w = (1.0 - Q[3, 2] * zp) / (Q[3, 0] * s + Q[3, 1] * t + Q[3, 3])
    x = Q @ wp.vec4(s * w, t * w, zp, w)
    return wp.vec3(x[0], x[1], x[2])


@wp.kernel
def unproject_points_kernel(
    Q: wp.mat44,
    W: float,
    H: float,
    point_xp: wp.array[float],
    point_yp: wp.array[float],
    point_zp: wp.array[float],
    point_x: wp.array[wp.vec3],
):
    tid = wp.tid()
    point_x[tid] = unproject(Q, W, H, point_xp[tid], point_yp[tid], point_zp[tid])


def unproject_points(Q, W: float, H: float, point_xp, point_yp, point_zp, point_x) -> None:
    """Unprojects every screen point: pixels ``point_xp, point_yp`` and depth ``point_zp`` -> ``point_x`` (m)."""
    n = point_x.shape[0]
    if n == 0:
        return
    wp.launch(unproject_points_kernel, dim=n, inputs=[Q, float(W), float(H), point_xp, point_yp, point_zp],
              outputs=[point_x], device=point_x.device)
