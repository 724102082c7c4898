"""3D foam-sourcing triangles and Weber-number foam emission (Algorithm 1 steps 10-11).

**3D triangles** (Kim & Kim 2022, Eq 9-10). Each 2D triangle vertex (x_p, y_p), in pixels, takes
its depth z_p from the denoised depth map Z*: bilinear over the four nodes of the lattice cell
holding it when every node with a non-zero weight is covered (mask M = 1), otherwise the depth of
the nearest covered node among them (a vertex on an edge between a covered and an uncovered node
takes the covered one's depth). The vertex then goes back to world space with Q = P^-1:
w = (1 - q43 z_p) / (q41 (2x_p/W - 1) + q42 (2y_p/H - 1) + q44),
(x, y, z, 1) = Q ((2x_p/W - 1) w, (2y_p/H - 1) w, z_p, w) (``unproject`` of kernels/unproject.py).

**Particles per triangle** (the paper defers the count to Kim et al. 2016/2021; this is ours).
For triangle t with world vertices a, b, c, centroid x_t and area A_t:

    u_t  = grid velocity at x_t (trilinear on the MAC faces)
    L_t  = sqrt(2 A_t)                                  (m; the leg of a right isosceles triangle)
    We_t = rho |u_t|^2 L_t / sigma                      (rho = 1000 kg/m^3, sigma = 0.0728 N/m)
    s_t  = weber_scale * We_t / We_ref                  (We_ref = 100)
    n_t  = min(max_per_triangle, floor(s_t) + [xi_t < s_t - floor(s_t)])

with xi_t uniform in [0, 1) (stochastic rounding, so E[n_t] = s_t below the cap). We_ref = 100 is
the Weber number of a triangle that emits one particle on average at weber_scale = 1: water at
1 m/s over a 7 mm triangle (one 400x300 map cell seen from 2.5 m), so fast splashes give a few
particles per triangle and slow flow almost none. The count is per emission call (one per output
frame, or one per step with ``foam.every_step``).

**Positions and state.** Particle k of triangle t sits at
a (1 - sqrt(r1)) + b sqrt(r1) (1 - r2) + c sqrt(r1) r2 (uniform in the triangle), with velocity
the grid velocity there, age 0, lifetime uniform in [lifetime_min, lifetime_max] and its kind from
``foam_advect.classify``. Every random number comes from a PCG hash of (seed, frame, t, k), so
the same seed gives the same foam bit for bit on a device. Slots come from the exclusive scan of
the n_t after the live particles: slot = count + offset_t + k; slots past the capacity
(``foam.max_particles``) are dropped and counted, never written. Ids are next_id + offset_t + k for
the written particles, so they are unique, contiguous per call and stable over the particle's life.
"""
import warp as wp

from .common import hash_u32, sample_velocity
from .foam_advect import classify
from .unproject import unproject

WATER_DENSITY = 1000.0
SURFACE_TENSION = 0.0728
WEBER_REFERENCE = 100.0
ROUNDING_STREAM = wp.constant(0x7FFFFFFF)


@wp.func
def covered_depth(depth_f: wp.array2d[float], mask: wp.array2d[float], h: float, xp: float, yp: float):
    """Z* at pixel (xp, yp): bilinear, or the nearest covered node's depth when a node with a
    non-zero weight is uncovered; +inf when no node of the cell is covered."""
    ny = depth_f.shape[0]
    nx = depth_f.shape[1]
    gx = xp / h
    gy = yp / h
    i = wp.max(wp.min(int(wp.floor(gx)), nx - 2), 0)
    j = wp.max(wp.min(int(wp.floor(gy)), ny - 2), 0)
    fx = wp.clamp(gx - float(i), 0.0, 1.0)
    fy = wp.clamp(gy - float(j), 0.0, 1.0)
    total = float(0.0)
    all_covered = bool(True)
    best_w = float(-1.0)
    best_z = float(wp.inf)
    for n in range(4):
        di = n & 1
        dj = n >> 1
        wx = fx
        if di == 0:
            wx = 1.0 - fx
        wy = fy
        if dj == 0:
            wy = 1.0 - fy
        weight = wx * wy
        z = depth_f[j + dj, i + di]
        if mask[j + dj, i + di] > 0.5:
            total += weight * z
            if weight > best_w:
                best_w = weight
                best_z = z
        elif weight > 0.0:
            all_covered = False
    if all_covered:
        return total
    return best_z


@wp.kernel
def lift_triangles_kernel(
    tri_xy: wp.array2d[wp.vec2],
    tri_count: wp.array[wp.int32],
    depth_f: wp.array2d[float],
    mask: wp.array2d[float],
    h: float,
    Q: wp.mat44,
    W: float,
    H: float,
    tri_world: wp.array2d[wp.vec3],
):
    t, v = wp.tid()
    if t >= tri_count[0]:
        return
    p = tri_xy[t, v]
    zp = covered_depth(depth_f, mask, h, p[0], p[1])
    tri_world[t, v] = unproject(Q, W, H, p[0], p[1], zp)


def lift_triangles(tri_xy, tri_count, depth_f, mask, h: float, Q, W: float, H: float, tri_world) -> None:
    """World-space vertices ``tri_world`` (capacity, 3) of the screen triangles ``tri_xy``."""
    if tri_xy.shape[0] == 0:
        return
    wp.launch(
        lift_triangles_kernel,
        dim=(tri_xy.shape[0], 3),
        inputs=[tri_xy, tri_count, depth_f, mask, float(h), Q, float(W), float(H)],
        outputs=[tri_world],
        device=tri_xy.device,
    )


@wp.func
def stream(seed: wp.uint32, frame: int, tri: int, k: int):
    """PCG-hashed RNG state of the random stream (seed, frame, triangle, k)."""
    s = hash_u32(seed)
    s = hash_u32(s ^ wp.uint32(frame))
    s = hash_u32(s ^ wp.uint32(tri))
    return hash_u32(s ^ wp.uint32(k))


@wp.kernel
def weber_count_kernel(
    tri_world: wp.array2d[wp.vec3],
    tri_count: wp.array[wp.int32],
    face_u: wp.array3d[float],
    face_v: wp.array3d[float],
    face_w: wp.array3d[float],
    lower: wp.vec3,
    dx: float,
    weber_factor: float,
    max_per_triangle: int,
    seed: wp.uint32,
    frame: int,
    tri_emit: wp.array[wp.int32],
):
    t = wp.tid()
    n = int(0)
    if t < tri_count[0]:
        a = tri_world[t, 0]
        b = tri_world[t, 1]
        c = tri_world[t, 2]
        if wp.isfinite(a) and wp.isfinite(b) and wp.isfinite(c):
            u = sample_velocity(face_u, face_v, face_w, lower, dx, (a + b + c) / 3.0)
            area = 0.5 * wp.length(wp.cross(b - a, c - a))
            s = weber_factor * wp.dot(u, u) * wp.sqrt(2.0 * area)
            s = wp.min(s, float(max_per_triangle))
            f = wp.floor(s)
            n = int(f)
            state = stream(seed, frame, t, ROUNDING_STREAM)
            if wp.randf(state) < s - f:
                n += 1
            n = wp.min(n, max_per_triangle)
    tri_emit[t] = n


def weber_counts(
    tri_world, tri_count, face_u, face_v, face_w, lower, dx: float,
    weber_scale: float, max_per_triangle: int, seed: int, frame: int, tri_emit,
) -> None:
    """n_t of the module docstring into ``tri_emit`` (capacity,) int32; 0 past ``tri_count``."""
    if tri_world.shape[0] == 0:
        return
    weber_factor = float(weber_scale) * WATER_DENSITY / (SURFACE_TENSION * WEBER_REFERENCE)
    wp.launch(
        weber_count_kernel,
        dim=tri_world.shape[0],
        inputs=[
            tri_world, tri_count, face_u, face_v, face_w, wp.vec3(*lower), float(dx),
            weber_factor, int(max_per_triangle), wp.uint32(int(seed) & 0xFFFFFFFF), int(frame),
        ],
        outputs=[tri_emit],
        device=tri_world.device,
    )


@wp.kernel
def write_foam_kernel(
    tri_world: wp.array2d[wp.vec3],
    tri_emit: wp.array[wp.int32],
    tri_offset: wp.array[wp.int32],
    face_u: wp.array3d[float],
    face_v: wp.array3d[float],
    face_w: wp.array3d[float],
    cell_type: wp.array3d[wp.int32],
    lower: wp.vec3,
    dx: float,
    lifetime_min: float,
    lifetime_max: float,
    seed: wp.uint32,
    frame: int,
    foam_count: wp.array[wp.int32],
    next_id: wp.array[wp.int64],
    foam_x: wp.array[wp.vec3],
    foam_v: wp.array[wp.vec3],
    foam_age: wp.array[float],
    foam_lifetime: wp.array[float],
    foam_kind: wp.array[wp.int32],
    foam_id: wp.array[wp.int64],
):
    t = wp.tid()
    n = tri_emit[t]
    if n == 0:
        return
    capacity = foam_x.shape[0]
    base = foam_count[0]
    a = tri_world[t, 0]
    b = tri_world[t, 1]
    c = tri_world[t, 2]
    for k in range(n):
        rank = tri_offset[t] + k
        slot = base + rank
        if slot < capacity:
            state = stream(seed, frame, t, k)
            r1 = wp.sqrt(wp.randf(state))
            r2 = wp.randf(state)
            x = a * (1.0 - r1) + b * (r1 * (1.0 - r2)) + c * (r1 * r2)
            foam_x[slot] = x
            foam_v[slot] = sample_velocity(face_u, face_v, face_w, lower, dx, x)
            foam_age[slot] = 0.0
            foam_lifetime[slot] = lifetime_min + (lifetime_max - lifetime_min) * wp.randf(state)
            foam_kind[slot] = classify(cell_type, lower, dx, x)
            foam_id[slot] = next_id[0] + wp.int64(rank)


@wp.kernel
def finish_emission_kernel(
    tri_emit: wp.array[wp.int32],
    tri_offset: wp.array[wp.int32],
    capacity: int,
    foam_count: wp.array[wp.int32],
    next_id: wp.array[wp.int64],
    emission_stats: wp.array[wp.int64],
):
    last = tri_emit.shape[0] - 1
    requested = tri_offset[last] + tri_emit[last]
    written = wp.min(requested, capacity - foam_count[0])
    foam_count[0] = foam_count[0] + written
    next_id[0] = next_id[0] + wp.int64(written)
    emission_stats[0] = wp.int64(requested)
    emission_stats[1] = wp.int64(written)
    emission_stats[2] = emission_stats[2] + wp.int64(requested - written)
    emission_stats[3] = emission_stats[3] + wp.int64(written)


def write_foam(
    tri_world, tri_emit, tri_offset, face_u, face_v, face_w, cell_type, lower, dx: float,
    lifetime, seed: int, frame: int,
    foam_x, foam_v, foam_age, foam_lifetime, foam_kind, foam_id, foam_count, next_id, emission_stats,
) -> None:
    """Scan ``tri_emit`` into ``tri_offset`` and append the new particles after the live ones.

    ``emission_stats`` (4,) int64 on the device: [requested this call, written this call,
    dropped in total, emitted in total]; ``foam_count`` and ``next_id`` advance by the written count.
    """
    n_tri = tri_world.shape[0]
    if n_tri == 0:
        return
    device = tri_world.device
    wp.utils.array_scan(tri_emit, tri_offset, inclusive=False)
    wp.launch(
        write_foam_kernel,
        dim=n_tri,
        inputs=[
            tri_world, tri_emit, tri_offset, face_u, face_v, face_w, cell_type, wp.vec3(*lower), float(dx),
            float(lifetime[0]), float(lifetime[1]), wp.uint32(int(seed) & 0xFFFFFFFF), int(frame),
            foam_count, next_id,
        ],
        outputs=[foam_x, foam_v, foam_age, foam_lifetime, foam_kind, foam_id],
        device=device,
    )
    wp.launch(
        finish_emission_kernel,
        dim=1,
        inputs=[tri_emit, tri_offset, int(foam_x.shape[0])],
        outputs=[foam_count, next_id, emission_stats],
        device=device,
    )
