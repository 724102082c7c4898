"""Particle advection through the grid velocity, and the step's speed bound.

Explicit midpoint rule (RK2): ``x_mid = x + dt/2 u(x)``, ``x' = x + dt u(x_mid)`` with ``u`` the
trilinear MAC velocity of ``common.sample_velocity``; the result is clamped into the domain
(solids push particles out afterwards, ``SolidSet.push_out``).
"""
import warp as wp

from .common import sample_velocity

wp.set_module_options({"enable_backward": False})


@wp.kernel
def advect_rk2_kernel(
    particle_count: wp.array[wp.int32],
    face_u: wp.array3d[float],
    face_v: wp.array3d[float],
    face_w: wp.array3d[float],
    lower: wp.vec3,
    upper: wp.vec3,
    dx: float,
    margin: float,
    dt: wp.array[float],
    particle_x: wp.array[wp.vec3],
):
    p = wp.tid()
    if p >= particle_count[0]:
        return
    h = dt[0]
    x = particle_x[p]
    x_mid = x + 0.5 * h * sample_velocity(face_u, face_v, face_w, lower, dx, x)
    x_new = x + h * sample_velocity(face_u, face_v, face_w, lower, dx, x_mid)
    lo = lower + wp.vec3(margin)
    hi = upper - wp.vec3(margin)
    particle_x[p] = wp.vec3(
        wp.clamp(x_new[0], lo[0], hi[0]),
        wp.clamp(x_new[1], lo[1], hi[1]),
        wp.clamp(x_new[2], lo[2], hi[2]),
    )


def advect_rk2(particle_count, face_u, face_v, face_w, lower, upper, dx: float, margin: float, dt, particle_x) -> None:
    """Moves the live particles by one RK2 step of ``dt[0]`` s (``dt`` a (1,) device array) and
    clamps them to ``[lower + margin, upper - margin]``."""
    if particle_x.shape[0] == 0:
        return
    wp.launch(
        advect_rk2_kernel,
        dim=particle_x.shape[0],
        inputs=[particle_count, face_u, face_v, face_w, wp.vec3(*lower), wp.vec3(*upper), float(dx), float(margin), dt],
        outputs=[particle_x],
        device=particle_x.device,
    )


SPEED_THREADS = 16384


@wp.kernel
def max_speed_kernel(particle_v: wp.array[wp.vec3], particle_count: wp.array[wp.int32], threads: int, max_speed: wp.array[float]):
    t = wp.tid()
    s = float(0.0)
    p = t
    while p < particle_count[0]:
        s = wp.max(s, wp.length(particle_v[p]))
        p += threads
    # A plain read first keeps most threads away from the contended atomic.
    if s > max_speed[0]:
        wp.atomic_max(max_speed, 0, s)


def max_speed(particle_v, particle_count, out) -> None:
    """``out[0] = max |v|`` over the live particles (a grid-stride reduction, one atomic per thread)."""
    out.zero_()
    threads = min(SPEED_THREADS, max(particle_v.shape[0], 1))
    wp.launch(
        max_speed_kernel,
        dim=threads,
        inputs=[particle_v, particle_count, threads],
        outputs=[out],
        device=particle_v.device,
    )
