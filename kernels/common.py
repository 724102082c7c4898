"""Shared grid conventions and interpolation functions for every stage.

MAC grid (Harlow & Welch 1965) with ``nx * ny * nz`` cells of edge ``dx`` whose lower
corner is ``lower`` (world units, metres):

- cell (i, j, k) has its centre at ``lower + dx * (i + 0.5, j + 0.5, k + 0.5)``;
- ``face_u`` has shape (nx + 1, ny, nz); u-face (i, j, k) sits at ``lower + dx * (i, j + 0.5, k + 0.5)``;
- ``face_v`` has shape (nx, ny + 1, nz); v-face (i, j, k) sits at ``lower + dx * (i + 0.5, j, k + 0.5)``;
- ``face_w`` has shape (nx, ny, nz + 1); w-face (i, j, k) sits at ``lower + dx * (i + 0.5, j + 0.5, k)``.

Cell types are ``AIR``, ``FLUID`` and ``SOLID`` (int32). Faces on the domain walls and
faces next to a solid cell are solid faces: they carry the solid's normal velocity and
the pressure projection leaves them alone.
"""
import warp as wp

AIR = wp.constant(0)
FLUID = wp.constant(1)
SOLID = wp.constant(2)


@wp.func
def clamp_int(x: int, lo: int, hi: int):
    return wp.max(lo, wp.min(x, hi))


@wp.func
def sample_staggered(f: wp.array3d[float], lower: wp.vec3, dx: float, offset: wp.vec3, x: wp.vec3):
    """Trilinear interpolation of a face array whose sample (i, j, k) sits at
    ``lower + dx * ((i, j, k) + offset)``; positions outside are clamped to the border samples."""
    g = wp.cw_div(x - lower, wp.vec3(dx, dx, dx)) - offset
    nx = f.shape[0]
    ny = f.shape[1]
    nz = f.shape[2]
    gx = wp.clamp(g[0], 0.0, float(nx - 1))
    gy = wp.clamp(g[1], 0.0, float(ny - 1))
    gz = wp.clamp(g[2], 0.0, float(nz - 1))
    i = wp.min(int(wp.floor(gx)), nx - 2)
    j = wp.min(int(wp.floor(gy)), ny - 2)
    k = wp.min(int(wp.floor(gz)), nz - 2)
    i = wp.max(i, 0)
    j = wp.max(j, 0)
    k = wp.max(k, 0)
    fx = gx - float(i)
    fy = gy - float(j)
    fz = gz - float(k)
    i1 = wp.min(i + 1, nx - 1)
    j1 = wp.min(j + 1, ny - 1)
    k1 = wp.min(k + 1, nz - 1)
    c00 = f[i, j, k] * (1.0 - fx) + f[i1, j, k] * fx
    c10 = f[i, j1, k] * (1.0 - fx) + f[i1, j1, k] * fx
    c01 = f[i, j, k1] * (1.0 - fx) + f[i1, j, k1] * fx
    c11 = f[i, j1, k1] * (1.0 - fx) + f[i1, j1, k1] * fx
    c0 = c00 * (1.0 - fy) + c10 * fy
    c1 = c01 * (1.0 - fy) + c11 * fy
    return c0 * (1.0 - fz) + c1 * fz


@wp.func
def sample_velocity(
    face_u: wp.array3d[float],
    face_v: wp.array3d[float],
    face_w: wp.array3d[float],
    lower: wp.vec3,
    dx: float,
    x: wp.vec3,
):
    """Grid velocity at world position ``x``, each component trilinear on its own faces."""
    u = sample_staggered(face_u, lower, dx, wp.vec3(0.0, 0.5, 0.5), x)
    v = sample_staggered(face_v, lower, dx, wp.vec3(0.5, 0.0, 0.5), x)
    w = sample_staggered(face_w, lower, dx, wp.vec3(0.5, 0.5, 0.0), x)
    return wp.vec3(u, v, w)


@wp.func
def cell_index(lower: wp.vec3, dx: float, x: wp.vec3):
    """Index of the cell holding ``x``, unclamped (outside the grid past a wall)."""
    g = (x - lower) / dx
    return wp.vec3i(int(wp.floor(g[0])), int(wp.floor(g[1])), int(wp.floor(g[2])))


@wp.func
def cell_of(lower: wp.vec3, dx: float, x: wp.vec3, nx: int, ny: int, nz: int):
    """Index of the cell holding ``x``, clamped into the grid."""
    c = cell_index(lower, dx, x)
    return wp.vec3i(clamp_int(c[0], 0, nx - 1), clamp_int(c[1], 0, ny - 1), clamp_int(c[2], 0, nz - 1))


PCG_INCREMENT = wp.constant(wp.uint32(2891336453))
"""Above 2^31: as a ``wp.uint32`` constant it is emitted as an unsigned C++ literal (an
inline ``wp.uint32(2891336453)`` is emitted through an int32 and draws a conversion warning)."""


@wp.func
def hash_u32(x: wp.uint32):
    """PCG-style integer hash, for deterministic per-item random streams."""
    x = x * wp.uint32(747796405) + PCG_INCREMENT
    w = ((x >> ((x >> wp.uint32(28)) + wp.uint32(4))) ^ x) * wp.uint32(277803737)
    return (w >> wp.uint32(22)) ^ w
