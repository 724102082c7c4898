"""Grid-to-particle transfer: FLIP/PIC blend or APIC.

- ``flip``: ``v = r (v_p + u_new(x_p) - u_old(x_p)) + (1 - r) u_new(x_p)`` with ``r = flip_ratio``
  and ``u_old`` the P2G velocities (Zhu & Bridson 2005);
- ``pic``: ``v = u_new(x_p)``;
- ``apic``: ``v = u_new(x_p)`` and ``C = sum_i u_i grad(w_ip)^T`` per face component, the
  multilinear form of Jiang et al. 2015 (exact for linear fields).

The trilinear stencil is ``p2g.staggered_stencil``, the transpose of the P2G scatter. Each
transfer adds ``v - v_p`` to a per-particle sum, from which the water's acceleration over a whole
step (and the paper's d, ``|v(t + dt) - v(t)|``) is taken after the step's last substep
(kernels/foam_water.py).
"""
import warp as wp

from .p2g import U_OFFSET, V_OFFSET, W_OFFSET, staggered_stencil

wp.set_module_options({"enable_backward": False})

TRANSFER_FLIP = wp.constant(0)
TRANSFER_PIC = wp.constant(1)
TRANSFER_APIC = wp.constant(2)
TRANSFER_MODES = {"flip": TRANSFER_FLIP, "pic": TRANSFER_PIC, "apic": TRANSFER_APIC}


@wp.func
def gather(face: wp.array3d[float], lower: wp.vec3, dx: float, offset: wp.vec3, x: wp.vec3):
    """Trilinear value of ``face`` at ``x`` and the gradient of the interpolant (1/m units of face)."""
    base, f, mask = staggered_stencil(face.shape[0], face.shape[1], face.shape[2], lower, dx, offset, x)
    value = float(0.0)
    grad = wp.vec3(0.0)
    inv_dx = 1.0 / dx
    for di in range(2):
        wx = wp.where(di == 0, 1.0 - f[0], f[0])
        gx = wp.where(di == 0, -inv_dx, inv_dx)
        for dj in range(2):
            wy = wp.where(dj == 0, 1.0 - f[1], f[1])
            gy = wp.where(dj == 0, -inv_dx, inv_dx)
            for dk in range(2):
                wz = wp.where(dk == 0, 1.0 - f[2], f[2])
                gz = wp.where(dk == 0, -inv_dx, inv_dx)
                u = face[base[0] + di, base[1] + dj, base[2] + dk]
                value += wx * wy * wz * u
                grad += u * wp.vec3(gx * wy * wz, wx * gy * wz, wx * wy * gz)
    return value, wp.cw_mul(grad, mask)


@wp.kernel
def g2p_kernel(
    particle_x: wp.array[wp.vec3],
    particle_count: wp.array[wp.int32],
    face_u: wp.array3d[float],
    face_v: wp.array3d[float],
    face_w: wp.array3d[float],
    face_u_old: wp.array3d[float],
    face_v_old: wp.array3d[float],
    face_w_old: wp.array3d[float],
    lower: wp.vec3,
    dx: float,
    mode: int,
    flip_ratio: float,
    particle_v: wp.array[wp.vec3],
    particle_affine: wp.array[wp.mat33],
    particle_dv_sum: wp.array[wp.vec3],
):
    p = wp.tid()
    if p >= particle_count[0]:
        return
    x = particle_x[p]
    u, gu = gather(face_u, lower, dx, U_OFFSET, x)
    v, gv = gather(face_v, lower, dx, V_OFFSET, x)
    w, gw = gather(face_w, lower, dx, W_OFFSET, x)
    v_grid = wp.vec3(u, v, w)
    v_old = particle_v[p]
    v_new = v_grid
    if mode == TRANSFER_FLIP:
        u0, gu0 = gather(face_u_old, lower, dx, U_OFFSET, x)
        v0, gv0 = gather(face_v_old, lower, dx, V_OFFSET, x)
        w0, gw0 = gather(face_w_old, lower, dx, W_OFFSET, x)
        v_flip = v_old + v_grid - wp.vec3(u0, v0, w0)
        v_new = flip_ratio * v_flip + (1.0 - flip_ratio) * v_grid
    elif mode == TRANSFER_APIC:
        particle_affine[p] = wp.mat33(gu[0], gu[1], gu[2], gv[0], gv[1], gv[2], gw[0], gw[1], gw[2])
    particle_v[p] = v_new
    particle_dv_sum[p] = particle_dv_sum[p] + (v_new - v_old)


def g2p(
    particle_x,
    particle_count,
    face_u,
    face_v,
    face_w,
    face_u_old,
    face_v_old,
    face_w_old,
    lower,
    dx: float,
    transfer: str,
    flip_ratio: float,
    particle_v,
    particle_affine,
    particle_dv_sum,
):
    """Grid velocities back onto the live particles with ``transfer`` in flip | pic | apic.

    Updates ``particle_v`` (and ``particle_affine`` for apic) and adds the velocity change to
    ``particle_dv_sum``."""
    if particle_x.shape[0] == 0:
        return
    wp.launch(
        g2p_kernel,
        dim=particle_x.shape[0],
        inputs=[
            particle_x,
            particle_count,
            face_u,
            face_v,
            face_w,
            face_u_old,
            face_v_old,
            face_w_old,
            wp.vec3(*lower),
            float(dx),
            TRANSFER_MODES[transfer],
            float(flip_ratio),
        ],
        outputs=[particle_v, particle_affine, particle_dv_sum],
        device=particle_x.device,
    )
