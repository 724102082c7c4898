"""Particle-to-grid transfer onto the MAC faces, and cell marking.

Trilinear weights on the staggered faces (Zhu & Bridson 2005): every particle scatters
``w * v`` and ``w`` into the 8 nearest samples of each face array with atomic adds, then
each face is normalised by its summed weight. With APIC (Jiang et al. 2015) the scattered
velocity carries the affine term ``C (x_face - x_p)``. The stencil is exactly the one that
``common.sample_staggered`` interpolates with (clamped at the border samples), so the
transfer is the transpose of the grid-to-particle interpolation and conserves momentum.
"""
import warp as wp

from .common import AIR, FLUID, SOLID, cell_of

U_OFFSET = wp.constant(wp.vec3(0.0, 0.5, 0.5))
V_OFFSET = wp.constant(wp.vec3(0.5, 0.0, 0.5))
W_OFFSET = wp.constant(wp.vec3(0.5, 0.5, 0.0))


@wp.func
def staggered_stencil(nx: int, ny: int, nz: int, lower: wp.vec3, dx: float, offset: wp.vec3, x: wp.vec3):
    """Base sample, fractions and gradient mask of the trilinear stencil of ``x`` on a face array of
    shape (nx, ny, nz) whose sample (i, j, k) sits at ``lower + dx * ((i, j, k) + offset)``.

    Matches ``common.sample_staggered``: positions are clamped to the border samples, where the
    interpolant is constant along that axis (gradient mask 0)."""
    g = (x - lower) / dx - offset
    gx = wp.clamp(g[0], 0.0, float(nx - 1))
    gy = wp.clamp(g[1], 0.0, float(ny - 1))
    gz = wp.clamp(g[2], 0.0, float(nz - 1))
    i = wp.max(wp.min(int(wp.floor(gx)), nx - 2), 0)
    j = wp.max(wp.min(int(wp.floor(gy)), ny - 2), 0)
    k = wp.max(wp.min(int(wp.floor(gz)), nz - 2), 0)
    mask = wp.vec3(
        wp.where(gx == g[0], 1.0, 0.0),
        wp.where(gy == g[1], 1.0, 0.0),
        wp.where(gz == g[2], 1.0, 0.0),
    )
    return wp.vec3i(i, j, k), wp.vec3(gx - float(i), gy - float(j), gz - float(k)), mask


@wp.func
def _scatter(
    face: wp.array3d[float],
    face_weight: wp.array3d[float],
    lower: wp.vec3,
    dx: float,
    offset: wp.vec3,
    x: wp.vec3,
    value: float,
    affine_row: wp.vec3,
):
    base, f, mask = staggered_stencil(face.shape[0], face.shape[1], face.shape[2], lower, dx, offset, x)
    for di in range(2):
        wx = wp.where(di == 0, 1.0 - f[0], f[0])
        for dj in range(2):
            wy = wp.where(dj == 0, 1.0 - f[1], f[1])
            for dk in range(2):
                wz = wp.where(dk == 0, 1.0 - f[2], f[2])
                w = wx * wy * wz
                i = base[0] + di
                j = base[1] + dj
                k = base[2] + dk
                xf = lower + dx * (wp.vec3(float(i), float(j), float(k)) + offset)
                wp.atomic_add(face, i, j, k, w * (value + wp.dot(affine_row, xf - x)))
                wp.atomic_add(face_weight, i, j, k, w)


@wp.kernel
def p2g_scatter_kernel(
    particle_x: wp.array[wp.vec3],
    particle_v: wp.array[wp.vec3],
    particle_affine: wp.array[wp.mat33],
    particle_count: wp.array[wp.int32],
    lower: wp.vec3,
    dx: float,
    apic: int,
    face_u: wp.array3d[float],
    face_v: wp.array3d[float],
    face_w: wp.array3d[float],
    face_u_weight: wp.array3d[float],
    face_v_weight: wp.array3d[float],
    face_w_weight: wp.array3d[float],
):
    p = wp.tid()
    if p >= particle_count[0]:
        return
    x = particle_x[p]
    v = particle_v[p]
    c = wp.mat33(0.0)
    if apic != 0:
        c = particle_affine[p]
    _scatter(face_u, face_u_weight, lower, dx, U_OFFSET, x, v[0], wp.vec3(c[0, 0], c[0, 1], c[0, 2]))
    _scatter(face_v, face_v_weight, lower, dx, V_OFFSET, x, v[1], wp.vec3(c[1, 0], c[1, 1], c[1, 2]))
    _scatter(face_w, face_w_weight, lower, dx, W_OFFSET, x, v[2], wp.vec3(c[2, 0], c[2, 1], c[2, 2]))


@wp.kernel
def p2g_normalize_kernel(face_weight: wp.array3d[float], face: wp.array3d[float], face_old: wp.array3d[float]):
    i, j, k = wp.tid()
    w = face_weight[i, j, k]
    u = wp.where(w > 0.0, face[i, j, k] / wp.max(w, 1.0e-30), 0.0)
    face[i, j, k] = u
    face_old[i, j, k] = u


def p2g(
    particle_x,
    particle_v,
    particle_affine,
    particle_count,
    lower,
    dx: float,
    apic: bool,
    face_u,
    face_v,
    face_w,
    face_u_weight,
    face_v_weight,
    face_w_weight,
    face_u_old,
    face_v_old,
    face_w_old,
):
    """Trilinear (APIC when ``apic``) transfer of the live particles onto the faces.

    Writes the normalised face velocities into ``face_*`` and a copy into ``face_*_old`` (the
    P2G velocities the FLIP update subtracts); faces no particle reaches get 0. Launches over the
    whole capacity of ``particle_x``: the live count stays on the device."""
    device = particle_x.device
    faces = (face_u, face_v, face_w, face_u_weight, face_v_weight, face_w_weight)
    for a in faces:
        a.zero_()
    if particle_x.shape[0] > 0:
        wp.launch(
            p2g_scatter_kernel,
            dim=particle_x.shape[0],
            inputs=[particle_x, particle_v, particle_affine, particle_count, wp.vec3(*lower), float(dx), int(apic)],
            outputs=list(faces),
            device=device,
        )
    for weight, face, old in ((face_u_weight, face_u, face_u_old), (face_v_weight, face_v, face_v_old), (face_w_weight, face_w, face_w_old)):
        wp.launch(p2g_normalize_kernel, dim=face.shape, inputs=[weight], outputs=[face, old], device=device)


@wp.kernel
def mark_fluid_kernel(
    particle_x: wp.array[wp.vec3],
    particle_count: wp.array[wp.int32],
    lower: wp.vec3,
    dx: float,
    cell_type: wp.array3d[wp.int32],
):
    p = wp.tid()
    if p >= particle_count[0]:
        return
    c = cell_of(lower, dx, particle_x[p], cell_type.shape[0], cell_type.shape[1], cell_type.shape[2])
    # Concurrent writers all store FLUID, so the race is benign.
    if cell_type[c[0], c[1], c[2]] != SOLID:
        cell_type[c[0], c[1], c[2]] = FLUID


def clear_cells(cell_type) -> None:
    """Every cell to AIR (the first of the three marking passes: clear, solids, fluid)."""
    cell_type.fill_(int(AIR))


def mark_fluid(particle_x, particle_count, lower, dx: float, cell_type) -> None:
    """Cells holding a live particle become FLUID unless a solid already claimed them."""
    if particle_x.shape[0] == 0:
        return
    wp.launch(
        mark_fluid_kernel,
        dim=particle_x.shape[0],
        inputs=[particle_x, particle_count, wp.vec3(*lower), float(dx)],
        outputs=[cell_type],
        device=particle_x.device,
    )
