"""3D foam-sourcing triangles and rate-based foam emission (Algorithm 1 steps 10-11).

**3D triangles** (Kim & Kim 2022, Eq 9-10). Each 2D triangle vertex (x_p, y_p), in pixels, takes
its depth z_p from the denoised depth map Z*: bilinear over the four nodes of the lattice cell
holding it when every node with a non-zero weight is covered (mask M = 1), otherwise the depth of
the nearest covered node among them (a vertex on an edge between a covered and an uncovered node
takes the covered one's depth). The vertex then goes back to world space with Q = P^-1:
w = (1 - q43 z_p) / (q41 (2x_p/W - 1) + q42 (2y_p/H - 1) + q44),
(x, y, z, 1) = Q ((2x_p/W - 1) w, (2y_p/H - 1) w, z_p, w) (``unproject`` of kernels/unproject.py).

**Particles per triangle: a rate** (the paper defers the count to Kim et al. 2016/2021; this is
ours, docs/design.md#foam-emission). For triangle t with world vertices a, b, c, centroid x_t, screen
centroid (x_t', y_t') (pixels) and apparent area A_t = |((b - a) x (c - a)) . r_t| / 2 (m^2, the
area seen along the unit view ray r_t from the camera to x_t: the candidate surface as the
camera sees it, so roughness of the depth map below the node spacing and the cliffs of its
depth discontinuities do not inflate it):

    u_t   = grid velocity at x_t (trilinear on the MAC faces), m/s
    We_t  = rho |u_t|^2 L / sigma        (rho = 1000 kg/m^3, sigma = 0.0728 N/m, L = 1 cm)
    C_t   = cell_weight of the lattice cell holding (x_t'/h, y_t'/h): the mean Eq 12 weight C* of
            the cell's corners over the fraction of the cell its triangles fill (kernels/marching_squares.py)
    E_t   = rate * A_t * C_t * ramp(We_t; We_lo, We_hi) * dt_e
    n_t   = floor(E_t) + [xi_t < E_t - floor(E_t)]

**Not on the water's contact with a wall or a solid.** A camera outside the domain sees the water
pressed against the near walls, and one looking past a solid sees the water against it: those
depth-map surfaces are the contact, not an air-water surface, and foam does not form there. A
triangle has E_t = 0 when, within two cells of its centroid towards the camera, the domain ends
(so a free surface within two cells of a near wall emits nothing either) or a SOLID cell comes
before any AIR cell (air first is a free surface the solid hides from the camera: it emits).
Without it, 92% of the dam break's foam at frame 6 and 47% at frame 18 was emitted onto its front
wall, drawn as sheets and lines on the water's face.

``rate`` is foam particles per m^2 of candidate surface per second at full weight, dt_e the time
since the last emission (the frame length, or the step length with ``foam.every_step``) and
xi_t uniform in [0, 1) (stochastic rounding, so E[n_t] = E_t). L is a physical length, the
size of a crest or droplet (1 cm: water at 1 m/s has We = 137), not the triangle's size, so We
does not change with the screen resolution; the area A_t is world area and C_t spreads each node's C* over
its cells' triangles, so the total sum_t E_t is the integral of rate * C* * ramp(We) over the
candidate surface times dt_e and does not change with the grid or screen resolution, the frame
rate, the substeps or every_step.
The paper's hard cut on the triangle count is gone: the total is capped by the capacity only.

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

from .common import AIR, SOLID, cell_index, hash_u32, sample_velocity
from .foam_advect import classify
from .marching_squares import cell_weight, smooth_ramp
from .unproject import unproject

wp.set_module_options({"enable_backward": False})

WATER_DENSITY = 1000.0
SURFACE_TENSION = 0.0728
WEBER_LENGTH = 0.01
"""L of the Weber number, m."""
MAX_EXPECTED = wp.constant(1.0e6)
"""Bound on E_t (keeps n_t in int32 whatever the rate)."""
ROUNDING_STREAM = wp.constant(0x7FFFFFFF)
CONTACT_STEPS = wp.constant(4)
"""Half-cell steps towards the camera that ``against_wall_or_solid`` looks along."""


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


@wp.func
def against_wall_or_solid(cell_type: wp.array3d[wp.int32], lower: wp.vec3, dx: float, x: wp.vec3, eye: wp.vec3):
    """Whether the surface point ``x`` is the water's contact with a wall or a solid as the camera
    at ``eye`` sees it, looking along two cells from ``x`` towards the camera (four half-cell
    steps): the domain ends there (the depth map's surface of water against a wall lies up to
    about two cells inside it at fine grids, where the particles next to the wall thin out), or a
    SOLID cell comes before any AIR cell (air first: a free surface that the solid hides, such as
    the wake behind a box, which emits)."""
    step = wp.normalize(eye - x) * (0.5 * dx)
    seen_air = bool(False)
    for s in range(CONTACT_STEPS):
        c = cell_index(lower, dx, x + step * float(s + 1))
        if wp.min(c) < 0 or c[0] >= cell_type.shape[0] or c[1] >= cell_type.shape[1] or c[2] >= cell_type.shape[2]:
            return True
        t = cell_type[c[0], c[1], c[2]]
        if t == SOLID:
            return not seen_air
        if t == AIR:
            seen_air = True
    return False


@wp.kernel
def emission_count_kernel(
    tri_xy: wp.array2d[wp.vec2],
    tri_world: wp.array2d[wp.vec3],
    tri_count: wp.array[wp.int32],
    candidate: wp.array2d[float],
    h: float,
    eye: wp.vec3,
    face_u: wp.array3d[float],
    face_v: wp.array3d[float],
    face_w: wp.array3d[float],
    cell_type: wp.array3d[wp.int32],
    lower: wp.vec3,
    dx: float,
    rate_dt: float,
    weber_per_speed2: float,
    weber_lo: float,
    weber_hi: float,
    seed: wp.uint32,
    frame: int,
    tri_expected: wp.array[float],
    tri_emit: wp.array[wp.int32],
):
    t = wp.tid()
    n = int(0)
    e = float(0.0)
    if t < tri_count[0]:
        a = tri_world[t, 0]
        b = tri_world[t, 1]
        c = tri_world[t, 2]
        centroid = (a + b + c) / 3.0
        free_surface = wp.isfinite(a) and wp.isfinite(b) and wp.isfinite(c)
        if free_surface:
            free_surface = not against_wall_or_solid(cell_type, lower, dx, centroid, eye)
        if free_surface:
            u = sample_velocity(face_u, face_v, face_w, lower, dx, centroid)
            area = 0.5 * wp.abs(wp.dot(wp.cross(b - a, c - a), wp.normalize(centroid - eye)))
            p = (tri_xy[t, 0] + tri_xy[t, 1] + tri_xy[t, 2]) / (3.0 * h)
            ci = wp.max(wp.min(int(wp.floor(p[0])), candidate.shape[1] - 2), 0)
            cj = wp.max(wp.min(int(wp.floor(p[1])), candidate.shape[0] - 2), 0)
            weight = cell_weight(candidate, cj, ci)
            weber = weber_per_speed2 * wp.dot(u, u)
            e = wp.min(rate_dt * area * weight * smooth_ramp(weber, weber_lo, weber_hi), MAX_EXPECTED)
            f = wp.floor(e)
            n = int(f)
            state = stream(seed, frame, t, ROUNDING_STREAM)
            if wp.randf(state) < e - f:
                n += 1
    tri_expected[t] = e
    tri_emit[t] = n


def emission_counts(
    tri_xy, tri_world, tri_count, candidate, h: float, eye, face_u, face_v, face_w, cell_type, lower, dx: float,
    rate: float, elapsed: float, weber, seed: int, frame: int, tri_expected, tri_emit,
) -> None:
    """E_t and n_t of the module docstring into ``tri_expected`` (float) and ``tri_emit`` (int32),
    both (capacity,), 0 past ``tri_count``. ``rate``: particles / m^2 / s; ``elapsed``: dt_e (s);
    ``weber``: (We_lo, We_hi); ``frame``: the emission's key in the random streams."""
    if tri_world.shape[0] == 0:
        return
    weber_per_speed2 = WATER_DENSITY * WEBER_LENGTH / SURFACE_TENSION
    wp.launch(
        emission_count_kernel,
        dim=tri_world.shape[0],
        inputs=[
            tri_xy, tri_world, tri_count, candidate, float(h), wp.vec3(*(float(e) for e in eye)), face_u, face_v, face_w,
            cell_type, wp.vec3(*lower), float(dx),
            float(rate) * float(elapsed), weber_per_speed2, float(weber[0]), float(weber[1]),
            wp.uint32(int(seed) & 0xFFFFFFFF), int(frame),
        ],
        outputs=[tri_expected, tri_emit],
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
