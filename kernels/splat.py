"""Min-depth splatting of water particles into the depth and acceleration maps (Kim & Kim 2022, Eq 1-5).

Every particle x goes to clip space, ``(x', y', z', w) = P [x, 1]`` (Eq 1), then to the
screen without dividing z (Eq 2): ``x_p = W (1/2 + x'/2w)``, ``y_p = H (1/2 + y'/2w)``,
``z_p = z'``. Its radius r projects to ``r_p = r (W/2) |row 1 of P's 3x3| / w`` pixels and
``r_z = r |row 3 of P's 3x3|`` depth units (Eq 3, r_x = r_y = r_p). Every map node (i, j),
at pixel (i h, j h), with ``dist^2 = (i h - x_p)^2 + (j h - y_p)^2 <= r_p^2`` receives the
candidate depth ``z_p - r_z sqrt(1 - dist^2 / r_p^2)`` (the front of the particle's sphere,
Eq 5), and keeps the minimum over all particles; the acceleration map takes the ``d`` of
the particle that won (Eq 4).

The argmin is exact, race-free and deterministic: each candidate is a 64-bit key, the
order-preserving bits of its float depth in the high 32 bits and the particle index in
the low 32 bits, reduced with an integer ``atomic_min``. Equal depths go to the lower
index. The order of the threads never matters, so the maps are bit-identical from run
to run. Particles with ``w <= near`` (at or behind the near plane) are skipped.
"""
import warp as wp

wp.set_module_options({"enable_backward": False})

EMPTY_KEY = wp.constant(wp.uint64(0xFFFFFFFFFFFFFFFF))
SIGN_BIT = wp.constant(wp.uint32(0x80000000))
LOW_BITS = wp.constant(wp.uint64(0xFFFFFFFF))


@wp.func
def depth_key(depth: float, index: int):
    """64-bit key ordered like ``(depth, index)``: unsigned order of the keys = float order of the depths."""
    bits = wp.cast(depth, wp.uint32)
    if (bits & SIGN_BIT) != wp.uint32(0):
        bits = ~bits
    else:
        bits = bits | SIGN_BIT
    return (wp.uint64(bits) << wp.uint64(32)) | wp.uint64(wp.uint32(index))


@wp.func
def key_depth(key: wp.uint64):
    """The float depth stored in a key made by :func:`depth_key`."""
    bits = wp.uint32(key >> wp.uint64(32))
    if (bits & SIGN_BIT) != wp.uint32(0):
        bits = bits & ~SIGN_BIT
    else:
        bits = ~bits
    return wp.cast(bits, float)


@wp.func
def key_index(key: wp.uint64):
    """The particle index stored in a key made by :func:`depth_key`."""
    return int(wp.uint32(key & LOW_BITS))


@wp.kernel
def splat_particles_kernel(
    particle_x: wp.array[wp.vec3],
    particle_count: wp.array[wp.int32],
    P: wp.mat44,
    W: float,
    H: float,
    h: float,
    radius_scale: float,
    radius_z: float,
    near: float,
    map_key: wp.array2d[wp.uint64],
):
    tid = wp.tid()
    if tid >= particle_count[0]:
        return
    x = particle_x[tid]
    c = P @ wp.vec4(x[0], x[1], x[2], 1.0)
    w = c[3]
    if not (w > near):
        return
    inv_w = 1.0 / w
    xp = W * (0.5 + 0.5 * c[0] * inv_w)
    yp = H * (0.5 + 0.5 * c[1] * inv_w)
    zp = c[2]
    rp = radius_scale * inv_w
    ny = map_key.shape[0]
    nx = map_key.shape[1]
    inv_h = 1.0 / h
    fi0 = wp.ceil((xp - rp) * inv_h)
    fi1 = wp.floor((xp + rp) * inv_h)
    fj0 = wp.ceil((yp - rp) * inv_h)
    fj1 = wp.floor((yp + rp) * inv_h)
    if fi1 < 0.0 or fj1 < 0.0 or fi0 > float(nx - 1) or fj0 > float(ny - 1):
        return
    i0 = int(wp.max(fi0, 0.0))
    i1 = int(wp.min(fi1, float(nx - 1)))
    j0 = int(wp.max(fj0, 0.0))
    j1 = int(wp.min(fj1, float(ny - 1)))
    rp2 = rp * rp
    inv_rp2 = 1.0 / rp2
    for j in range(j0, j1 + 1):
        dy = float(j) * h - yp
        for i in range(i0, i1 + 1):
            dx = float(i) * h - xp
            d2 = dx * dx + dy * dy
            if d2 <= rp2:
                key = depth_key(zp - radius_z * wp.sqrt(wp.max(1.0 - d2 * inv_rp2, 0.0)), tid)
                # Keys only ever decrease: a plain read skips most atomics of hidden particles.
                if key < map_key[j, i]:
                    wp.atomic_min(map_key, j, i, key)


def splat_particles(particle_x, particle_count, P, W: float, H: float, h: float, radius_scale: float,
                    radius_z: float, near: float, map_key) -> None:
    """Reduces the depth keys of the live particles ``[0, particle_count[0])`` into ``map_key`` (Ny, Nx).

    ``map_key`` must hold ``EMPTY_KEY`` everywhere on entry (``resolve_maps`` leaves it so).
    ``radius_scale = r (W/2) |row 1 of P's 3x3|`` (pixels times w) and ``radius_z = r |row 3|``.
    """
    n = particle_x.shape[0]
    if n == 0:
        return
    wp.launch(splat_particles_kernel, dim=n,
              inputs=[particle_x, particle_count, P, float(W), float(H), float(h), float(radius_scale),
                      float(radius_z), float(near)],
              outputs=[map_key], device=map_key.device)


@wp.kernel
def resolve_maps_kernel(
    map_key: wp.array2d[wp.uint64],
    particle_dv: wp.array[float],
    depth: wp.array2d[float],
    accel: wp.array2d[float],
    mask: wp.array2d[float],
):
    j, i = wp.tid()
    key = map_key[j, i]
    map_key[j, i] = EMPTY_KEY
    if key == EMPTY_KEY:
        depth[j, i] = wp.inf
        accel[j, i] = 0.0
        mask[j, i] = 0.0
    else:
        depth[j, i] = key_depth(key)
        accel[j, i] = particle_dv[key_index(key)]
        mask[j, i] = 1.0


def resolve_maps(map_key, particle_dv, depth, accel, mask) -> None:
    """Decodes the keys into depth Z (+inf where empty), acceleration D (0 where empty) and
    coverage M (1/0), and resets ``map_key`` to ``EMPTY_KEY`` for the next splat."""
    wp.launch(resolve_maps_kernel, dim=map_key.shape, inputs=[map_key, particle_dv],
              outputs=[depth, accel, mask], device=map_key.device)
