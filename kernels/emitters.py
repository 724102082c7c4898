"""Continuous liquid emitters: box, sphere and nozzle sources with their own rigid motion.

An emitter of liquid rate ``Q`` (m^3/s) adds ``Q * ppc / dx^3`` particles per second while
``start <= t < stop``. Per substep, the count ``floor(carry + rate * overlap)`` (``overlap`` the
part of [t, t + dt] inside [start, stop]) is computed on the device from the device clock and
the device substep length, and the fraction left over is carried to the next step in float64, so the total emitted over any
time span is exact to one particle and no host readback is needed (the step stays
capturable in a CUDA graph). Particles are appended after the live ones (capacity-capped:
the excess is dropped and counted), with ids from ``next_id``.

Each new particle gets an emission time ``te`` uniform in the overlap window, is placed in the
emitter's shape at its pose at ``te`` (box: uniform in the box; sphere: uniform in the ball;
nozzle: uniform on the disc of ``radius`` facing ``direction``) and moved on with its
velocity until the end of the step, so a nozzle lays a slab of thickness ``|v| dt`` per step
and a moving emitter a continuous stream. The emitter's rotation turns the emitted velocity
(the paper's rotating emitter). Jitter comes from ``hash_u32`` of the seed, a device step
counter and the emitter index, so runs are deterministic.
"""
import warp as wp

from . import common
from .motion import MotionParams, motion_pose

wp.set_module_options({"enable_backward": False})

EMITTER_BOX = wp.constant(0)
EMITTER_SPHERE = wp.constant(1)
EMITTER_NOZZLE = wp.constant(2)


@wp.struct
class EmitterParams:
    """N emitters.

    count: N; shape: (N,) EMITTER_*; size: (N,) box half extents / (radius, 0, 0) for a sphere or
    nozzle, m; direction: (N,) unit nozzle normal at rest; velocity: (N,) emitted velocity at rest,
    m/s; rate: (N,) particles per second (float64); start, stop: (N,) s; motion: the emitters'
    rigid motions (rest rotation identity: the motion's rotation turns shape, direction and velocity).
    """

    count: int
    shape: wp.array[wp.int32]
    size: wp.array[wp.vec3]
    direction: wp.array[wp.vec3]
    velocity: wp.array[wp.vec3]
    rate: wp.array[wp.float64]
    start: wp.array[float]
    stop: wp.array[float]
    motion: MotionParams


@wp.kernel
def emit_count_kernel(
    params: EmitterParams,
    sim_time: wp.array[float],
    substep_dt: wp.array[float],
    capacity: int,
    max_per_emitter: int,
    carry: wp.array[wp.float64],
    particle_count: wp.array[wp.int32],
    next_id: wp.array[wp.int64],
    emit_n: wp.array[wp.int32],
    emit_base: wp.array[wp.int32],
    emit_id: wp.array[wp.int64],
    emit_t0: wp.array[float],
    emit_t1: wp.array[float],
    emit_step: wp.array[wp.int32],
    emit_dropped: wp.array[wp.int64],
    emit_total: wp.array[wp.int64],
):
    t0 = sim_time[0]
    dt = substep_dt[0]
    t1 = t0 + dt
    c = particle_count[0]
    nid = next_id[0]
    for e in range(params.count):
        a = wp.max(t0, params.start[e])
        b = wp.min(t1, params.stop[e])
        n = int(0)
        if b > a:
            # Inside the window the exact substep length is used, so sums over steps telescope.
            window = wp.float64(dt)
            if a > t0 or b < t1:
                window = wp.float64(b - a)
            f = carry[e] + params.rate[e] * window
            n = wp.min(int(wp.floor(f)), max_per_emitter)
            carry[e] = f - wp.float64(n)
        k = wp.max(wp.min(n, capacity - c), 0)
        emit_dropped[0] = emit_dropped[0] + wp.int64(n - k)
        emit_total[0] = emit_total[0] + wp.int64(k)
        emit_n[e] = k
        emit_base[e] = c
        emit_id[e] = nid
        emit_t0[e] = a
        emit_t1[e] = b
        c += k
        nid += wp.int64(k)
    particle_count[0] = c
    next_id[0] = nid
    emit_step[0] = emit_step[0] + 1


@wp.func
def orthonormal_basis(n: wp.vec3):
    """Two unit vectors that complete ``n`` (unit) to a right-handed frame."""
    a = wp.vec3(1.0, 0.0, 0.0)
    if wp.abs(n[0]) > 0.9:
        a = wp.vec3(0.0, 1.0, 0.0)
    t1 = wp.normalize(wp.cross(n, a))
    t2 = wp.cross(n, t1)
    return t1, t2


@wp.kernel
def emit_write_kernel(
    params: EmitterParams,
    seed: wp.uint32,
    emit_n: wp.array[wp.int32],
    emit_base: wp.array[wp.int32],
    emit_id: wp.array[wp.int64],
    emit_t0: wp.array[float],
    emit_t1: wp.array[float],
    emit_step: wp.array[wp.int32],
    particle_x: wp.array[wp.vec3],
    particle_v: wp.array[wp.vec3],
    particle_affine: wp.array[wp.mat33],
    particle_id: wp.array[wp.int64],
):
    e, j = wp.tid()
    if j >= emit_n[e]:
        return
    h = common.hash_u32(seed ^ common.hash_u32(wp.uint32(emit_step[0]) * wp.uint32(97) + wp.uint32(e)))
    rng = wp.rand_init(int(h), j)
    a = emit_t0[e]
    b = emit_t1[e]
    te = a + (b - a) * wp.randf(rng)
    pose = motion_pose(params.motion, e, te)
    rot = wp.transform_get_rotation(pose)
    vel = wp.quat_rotate(rot, params.velocity[e])
    size = params.size[e]
    shape = params.shape[e]
    local = wp.vec3(0.0)
    if shape == EMITTER_BOX:
        u = wp.vec3(wp.randf(rng), wp.randf(rng), wp.randf(rng))
        local = wp.cw_mul(u * 2.0 - wp.vec3(1.0), size)
    elif shape == EMITTER_SPHERE:
        r = size[0] * wp.pow(wp.randf(rng), 1.0 / 3.0)
        z = 1.0 - 2.0 * wp.randf(rng)
        phi = 2.0 * wp.pi * wp.randf(rng)
        s = wp.sqrt(wp.max(1.0 - z * z, 0.0))
        local = r * wp.vec3(s * wp.cos(phi), s * wp.sin(phi), z)
    else:
        t1, t2 = orthonormal_basis(params.direction[e])
        r = size[0] * wp.sqrt(wp.randf(rng))
        phi = 2.0 * wp.pi * wp.randf(rng)
        local = r * (wp.cos(phi) * t1 + wp.sin(phi) * t2)
    x = wp.transform_point(pose, local) + vel * (b - te)
    i = emit_base[e] + j
    particle_x[i] = x
    particle_v[i] = vel
    particle_affine[i] = wp.mat33(0.0)
    particle_id[i] = emit_id[e] + wp.int64(j)


def emit_particles(
    params: EmitterParams,
    sim_time,
    substep_dt,
    seed: int,
    max_per_emitter: int,
    scratch,
    particle_count,
    next_id,
    particle_x,
    particle_v,
    particle_affine,
    particle_id,
):
    """Appends the particles every emitter emits in [sim_time[0], sim_time[0] + substep_dt[0]]
    (both device arrays, so the call is graph-capturable). ``scratch`` holds the per-emitter device
    arrays (carry, emit_n, emit_base, emit_id, emit_t0, emit_t1) and the counters emit_step,
    emit_dropped, emit_total; ``max_per_emitter`` bounds one emitter's count in one call (it sets
    the write launch size, so it must hold for the longest substep)."""
    if params.count == 0:
        return
    device = particle_x.device
    wp.launch(
        emit_count_kernel,
        dim=1,
        inputs=[params, sim_time, substep_dt, particle_x.shape[0], int(max_per_emitter)],
        outputs=[
            scratch.carry, particle_count, next_id, scratch.emit_n, scratch.emit_base, scratch.emit_id,
            scratch.emit_t0, scratch.emit_t1, scratch.emit_step, scratch.emit_dropped, scratch.emit_total,
        ],
        device=device,
    )
    if max_per_emitter == 0:
        return
    wp.launch(
        emit_write_kernel,
        dim=(params.count, int(max_per_emitter)),
        inputs=[
            params, wp.uint32(int(seed) & 0xFFFFFFFF), scratch.emit_n, scratch.emit_base, scratch.emit_id, scratch.emit_t0,
            scratch.emit_t1, scratch.emit_step,
        ],
        outputs=[particle_x, particle_v, particle_affine, particle_id],
        device=device,
    )
