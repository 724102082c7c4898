"""Foam dynamics (Algorithm 1 step 12): classify, advect, age, expire and compact foam particles.

Kind by where a particle is (after the spray / foam / bubble split of Ihmsen et al. 2012, used by
Kim et al. 2016 for screen-space foam), from the cell holding it and its 6 face neighbours:

- ``SURFACE`` (1), surface foam: a FLUID cell with an AIR neighbour, or a non-fluid cell with a
  FLUID neighbour (the one-cell band on both sides of the liquid surface). It follows the liquid:
  v = u(x_mid), x += v dt, with u the grid velocity and x_mid = x + u(x) dt / 2 (midpoint RK2).
- ``SPRAY`` (0): a non-fluid cell with no FLUID neighbour. Ballistic with linear drag against
  still air, semi-implicit: v = (v + g dt) / (1 + k_air dt), x += v dt.
- ``BUBBLE`` (2): a FLUID cell with no AIR neighbour. Its velocity relaxes at rate k_bubble
  towards the liquid's plus a buoyant rise along -g: v_t = u(x) + v_rise * up,
  v = v_t + (v - v_t) exp(-k_bubble dt), x += v dt, with up = -g/|g| (+y when g = 0).

A step that would take a particle past a domain wall (the walls less 1e-3 dx) is reflected: the
particle ends as far inside as it would have gone past, at most half a cell, and its velocity into
the wall is removed. (Clamping to the wall instead leaves it where the liquid's normal velocity is
about 1e-3 of a cell's, so it stays: a quarter of a tank scene's foam sat in one plane at the side
walls, drawn as bright lines.) Every particle is then aged by dt and kept while age < lifetime.
Compaction is flags -> exclusive scan -> scatter into a second
set of arrays -> copy of the live range back, so the order of survivors is kept, the count stays
on the device and the arrays the rest of the program holds keep their addresses (a captured CUDA
graph stays valid).
"""
import warp as wp

from .common import AIR, FLUID, cell_of, sample_velocity

wp.set_module_options({"enable_backward": False})

SPRAY = wp.constant(0)
SURFACE = wp.constant(1)
BUBBLE = wp.constant(2)


@wp.func
def classify(cell_type: wp.array3d[wp.int32], lower: wp.vec3, dx: float, x: wp.vec3):
    """Foam kind (SPRAY, SURFACE, BUBBLE) of a particle at ``x``; neighbours outside the domain
    count as neither air nor fluid."""
    nx = cell_type.shape[0]
    ny = cell_type.shape[1]
    nz = cell_type.shape[2]
    c = cell_of(lower, dx, x, nx, ny, nz)
    near_air = bool(False)
    near_fluid = bool(False)
    for n in range(6):
        a = n >> 1
        s = 2 * (n & 1) - 1
        q = c
        q[a] = q[a] + s
        if q[0] >= 0 and q[0] < nx and q[1] >= 0 and q[1] < ny and q[2] >= 0 and q[2] < nz:
            t = cell_type[q[0], q[1], q[2]]
            if t == AIR:
                near_air = True
            if t == FLUID:
                near_fluid = True
    kind = SPRAY
    if cell_type[c[0], c[1], c[2]] == FLUID:
        kind = BUBBLE
        if near_air:
            kind = SURFACE
    elif near_fluid:
        kind = SURFACE
    return kind


@wp.kernel
def advect_foam_kernel(
    foam_count: wp.array[wp.int32],
    face_u: wp.array3d[float],
    face_v: wp.array3d[float],
    face_w: wp.array3d[float],
    cell_type: wp.array3d[wp.int32],
    lower: wp.vec3,
    upper: wp.vec3,
    dx: float,
    gravity: wp.vec3,
    air_drag: float,
    bubble_rise: float,
    bubble_drag: float,
    dt: float,
    foam_x: wp.array[wp.vec3],
    foam_v: wp.array[wp.vec3],
    foam_age: wp.array[float],
    foam_lifetime: wp.array[float],
    foam_kind: wp.array[wp.int32],
    alive: wp.array[wp.int32],
):
    i = wp.tid()
    if i >= foam_count[0]:
        alive[i] = 0
        return
    x = foam_x[i]
    v = foam_v[i]
    kind = classify(cell_type, lower, dx, x)
    if kind == SURFACE:
        u0 = sample_velocity(face_u, face_v, face_w, lower, dx, x)
        v = sample_velocity(face_u, face_v, face_w, lower, dx, x + u0 * (0.5 * dt))
    elif kind == SPRAY:
        v = (v + gravity * dt) / (1.0 + air_drag * dt)
    else:
        g = wp.length(gravity)
        up = wp.vec3(0.0, 1.0, 0.0)
        if g > 0.0:
            up = -gravity / g
        target = sample_velocity(face_u, face_v, face_w, lower, dx, x) + up * bubble_rise
        v = target + (v - target) * wp.exp(-bubble_drag * dt)
    x = x + v * dt
    margin = 1.0e-3 * dx
    for a in range(3):
        lo = lower[a] + margin
        hi = upper[a] - margin
        if x[a] < lo:
            x[a] = lo + wp.min(lo - x[a], 0.5 * dx)
            v[a] = wp.max(v[a], 0.0)
        if x[a] > hi:
            x[a] = hi - wp.min(x[a] - hi, 0.5 * dx)
            v[a] = wp.min(v[a], 0.0)
    age = foam_age[i] + dt
    foam_x[i] = x
    foam_v[i] = v
    foam_age[i] = age
    foam_kind[i] = kind
    keep = int(0)
    if age < foam_lifetime[i]:
        keep = 1
    alive[i] = keep


def advect_foam(
    foam_x, foam_v, foam_age, foam_lifetime, foam_kind, foam_count,
    face_u, face_v, face_w, cell_type,
    lower, upper, dx: float, gravity, air_drag: float, bubble_rise: float, bubble_drag: float, dt: float,
    alive,
) -> None:
    """Classify and move every live foam particle by one step dt, age it and flag survivors in
    ``alive`` (1 kept, 0 expired or past the live count) over the whole capacity."""
    if foam_x.shape[0] == 0:
        return
    wp.launch(
        advect_foam_kernel,
        dim=foam_x.shape[0],
        inputs=[
            foam_count, face_u, face_v, face_w, cell_type,
            wp.vec3(*lower), wp.vec3(*upper), float(dx), wp.vec3(*gravity),
            float(air_drag), float(bubble_rise), float(bubble_drag), float(dt),
        ],
        outputs=[foam_x, foam_v, foam_age, foam_lifetime, foam_kind, alive],
        device=foam_x.device,
    )


@wp.kernel
def scatter_alive_kernel(
    alive: wp.array[wp.int32],
    slot: wp.array[wp.int32],
    src_x: wp.array[wp.vec3],
    src_v: wp.array[wp.vec3],
    src_age: wp.array[float],
    src_lifetime: wp.array[float],
    src_kind: wp.array[wp.int32],
    src_id: wp.array[wp.int64],
    dst_x: wp.array[wp.vec3],
    dst_v: wp.array[wp.vec3],
    dst_age: wp.array[float],
    dst_lifetime: wp.array[float],
    dst_kind: wp.array[wp.int32],
    dst_id: wp.array[wp.int64],
):
    i = wp.tid()
    if alive[i] == 0:
        return
    s = slot[i]
    dst_x[s] = src_x[i]
    dst_v[s] = src_v[i]
    dst_age[s] = src_age[i]
    dst_lifetime[s] = src_lifetime[i]
    dst_kind[s] = src_kind[i]
    dst_id[s] = src_id[i]


@wp.kernel
def compact_count_kernel(
    alive: wp.array[wp.int32],
    slot: wp.array[wp.int32],
    foam_count: wp.array[wp.int32],
    expired_total: wp.array[wp.int64],
):
    last = alive.shape[0] - 1
    live = slot[last] + alive[last]
    expired_total[0] = expired_total[0] + wp.int64(foam_count[0] - live)
    foam_count[0] = live


@wp.kernel
def copy_live_kernel(
    foam_count: wp.array[wp.int32],
    src_x: wp.array[wp.vec3],
    src_v: wp.array[wp.vec3],
    src_age: wp.array[float],
    src_lifetime: wp.array[float],
    src_kind: wp.array[wp.int32],
    src_id: wp.array[wp.int64],
    dst_x: wp.array[wp.vec3],
    dst_v: wp.array[wp.vec3],
    dst_age: wp.array[float],
    dst_lifetime: wp.array[float],
    dst_kind: wp.array[wp.int32],
    dst_id: wp.array[wp.int64],
):
    i = wp.tid()
    if i >= foam_count[0]:
        return
    dst_x[i] = src_x[i]
    dst_v[i] = src_v[i]
    dst_age[i] = src_age[i]
    dst_lifetime[i] = src_lifetime[i]
    dst_kind[i] = src_kind[i]
    dst_id[i] = src_id[i]


def compact_foam(alive, slot, foam: tuple, scratch: tuple, foam_count, expired_total) -> None:
    """Keep the particles flagged in ``alive``, in order, at the front of the ``foam`` arrays.

    ``foam`` and ``scratch``: tuples (x, v, age, lifetime, kind, id) of equal capacity; ``slot``:
    int32 scratch of that capacity for the exclusive scan of ``alive``. Updates ``foam_count`` and
    adds the number of expired particles to ``expired_total`` (1,) int64, all on the device.
    """
    capacity = alive.shape[0]
    if capacity == 0:
        return
    device = alive.device
    wp.utils.array_scan(alive, slot, inclusive=False)
    wp.launch(scatter_alive_kernel, dim=capacity, inputs=[alive, slot, *foam], outputs=[*scratch], device=device)
    wp.launch(compact_count_kernel, dim=1, inputs=[alive, slot], outputs=[foam_count, expired_total], device=device)
    wp.launch(copy_live_kernel, dim=capacity, inputs=[foam_count, *scratch], outputs=[*foam], device=device)


STATS_KEYS = (
    "foam_count", "foam_triangles", "foam_requested", "foam_emitted", "foam_dropped_total",
    "foam_emitted_total", "foam_expired_total", "foam_spray", "foam_surface", "foam_bubble",
)
"""The foam counters ``gather_stats`` packs, in order (``statistics.FoamStats`` reads them by name)."""
KIND_SLOTS = wp.constant(STATS_KEYS.index("foam_spray"))
"""The first of the per-kind counts, one slot per kind in kind order."""


@wp.kernel
def gather_stats_kernel(
    foam_count: wp.array[wp.int32],
    tri_count: wp.array[wp.int32],
    emission_stats: wp.array[wp.int64],
    expired_total: wp.array[wp.int64],
    stats: wp.array[wp.int64],
):
    stats[0] = wp.int64(foam_count[0])
    stats[1] = wp.int64(tri_count[0])
    for k in range(4):
        stats[2 + k] = emission_stats[k]
    stats[6] = expired_total[0]
    for k in range(3):
        stats[KIND_SLOTS + k] = wp.int64(0)


@wp.kernel
def count_kinds_kernel(foam_count: wp.array[wp.int32], foam_kind: wp.array[wp.int32], stats: wp.array[wp.int64]):
    i = wp.tid()
    if i >= foam_count[0]:
        return
    wp.atomic_add(stats, KIND_SLOTS + foam_kind[i], wp.int64(1))




def gather_stats(foam_count, foam_kind, tri_count, emission_stats, expired_total, stats) -> None:
    """Pack the foam counters into ``stats`` (len(STATS_KEYS),) int64 on the device: live count,
    triangles, requested and written particles of the last emission, dropped, emitted and expired
    totals, live particles per kind."""
    device = stats.device
    wp.launch(
        gather_stats_kernel, dim=1, inputs=[foam_count, tri_count, emission_stats, expired_total], outputs=[stats],
        device=device,
    )
    if foam_kind.shape[0] == 0:
        return
    wp.launch(count_kinds_kernel, dim=foam_kind.shape[0], inputs=[foam_count, foam_kind], outputs=[stats], device=device)
