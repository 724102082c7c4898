"""Particle-to-grid transfer onto the MAC faces, and cell marking.

Trilinear weights on the staggered faces (Zhu & Bridson 2005): every face receives ``w * v``
from the particles whose 8-sample stencil covers it, normalised by the summed weight ``w``. With
APIC (Jiang et al. 2015) the velocity carries the affine term ``C (x_face - x_p)``. The stencil is
exactly the one that ``common.sample_staggered`` interpolates with (clamped at the border
samples), so the transfer is the transpose of the grid-to-particle interpolation and conserves
momentum.

Two implementations of the same sums (``p2g`` picks by device):

- ``scatter`` (the CPU): every particle adds into its 8 samples of each face array with atomic
  adds, then each face is normalised. The CPU runs it serially, so it is deterministic.
- ``gather`` (CUDA): ``sort_by_cell`` bins the live particles by cell (a histogram, its exclusive
  scan into per-cell start offsets, and a stable ``wp.utils.radix_sort_pairs`` of (cell, index)
  over the key bits the grid needs), and copies x, v (and C) into cell order; then every face
  sums the particles of the cells its stencil can reach (2 along its normal, 3 along the other
  axes; a row of cells is one contiguous range) and normalises in registers. No atomics, no
  zeroing, each face written once; the order of the sums is fixed, so it is deterministic too,
  and a shuffled particle order costs only the sort's gather.

Both sum the same terms, in a different order (the results agree to float rounding).
"""
import warp as wp

from .common import AIR, FLUID, SOLID, cell_of

wp.set_module_options({"enable_backward": False})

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


def p2g_scatter(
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
    """The scatter transfer (see the module): atomic adds of every live particle, then normalisation.

    Writes the normalised face velocities into ``face_*`` and a copy into ``face_*_old``; faces no
    particle reaches get 0. Launches over the whole capacity: the live count stays on the device."""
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
def bin_kernel(
    particle_x: wp.array[wp.vec3],
    particle_count: wp.array[wp.int32],
    lower: wp.vec3,
    dx: float,
    nx: int,
    ny: int,
    nz: int,
    sort_key: wp.array[wp.int32],
    cell_count: wp.array[wp.int32],
):
    """Cell of each live particle (``sort_key[p]``) and its arrival slot in that cell
    (``sort_key[capacity + p]``, in whatever order the atomics ran)."""
    p = wp.tid()
    if p < particle_count[0]:
        c = cell_of(lower, dx, particle_x[p], nx, ny, nz)
        key = (c[0] * ny + c[1]) * nz + c[2]
        sort_key[p] = key
        sort_key[particle_x.shape[0] + p] = wp.atomic_add(cell_count, key, 1)


@wp.kernel
def place_kernel(
    sort_key: wp.array[wp.int32],
    cell_start: wp.array[wp.int32],
    particle_count: wp.array[wp.int32],
    capacity: int,
    sort_index: wp.array[wp.int32],
):
    p = wp.tid()
    if p < particle_count[0]:
        sort_index[cell_start[sort_key[p]] + sort_key[capacity + p]] = p


@wp.kernel
def order_cells_kernel(cell_start: wp.array[wp.int32], sort_index: wp.array[wp.int32]):
    """Shell sort (Knuth's gaps 1, 4, 13, 40, ...) of each cell's particle indices: ascending, so a
    stable order whatever the atomics did. A cell holds about 8 particles (one pass of insertion
    sort), but particles can pile up by the hundreds in cells at the walls (FLIP's density drift,
    where a splash hits the ceiling), where an insertion sort's k^2 steps held up a whole launch
    (35 ms a frame of the 128^3 dam break)."""
    c = wp.tid()
    begin = cell_start[c]
    end = cell_start[c + 1]
    h = int(1)
    while 3 * h + 1 < end - begin:
        h = 3 * h + 1
    while h >= 1:
        for i in range(begin + h, end):
            v = sort_index[i]
            j = i - h
            while j >= begin:
                u = sort_index[j]
                if u <= v:
                    break
                sort_index[j + h] = u
                j -= h
            sort_index[j + h] = v
        h = h // 3


@wp.kernel
def gather_sorted_kernel(
    sort_index: wp.array[wp.int32],
    particle_count: wp.array[wp.int32],
    apic: int,
    particle_x: wp.array[wp.vec3],
    particle_v: wp.array[wp.vec3],
    particle_affine: wp.array[wp.mat33],
    sorted_x: wp.array[wp.vec3],
    sorted_v: wp.array[wp.vec3],
    sorted_affine: wp.array[wp.mat33],
):
    s = wp.tid()
    if s >= particle_count[0]:
        return
    p = sort_index[s]
    sorted_x[s] = particle_x[p]
    sorted_v[s] = particle_v[p]
    if apic != 0:
        sorted_affine[s] = particle_affine[p]


def sort_by_cell(particle_x, particle_v, particle_affine, particle_count, lower, dx: float, shape, apic: bool,
                 sort_key, sort_index, cell_count, cell_start, sorted_x, sorted_v, sorted_affine, scan_temp=None):
    """Bins the live particles by cell and copies them in cell order (stable: by index within a cell).

    A counting sort: the cell and arrival slot of every particle, an exclusive scan of the cell
    counts, each particle placed at its cell's start plus its slot, then each cell's indices put
    in ascending order (a Shell sort per cell), so the order is the stable one and
    the same run after run. Nothing here allocates memory (``scan_temp``: the scan's scratch,
    ``wp.utils.array_scan_temp_storage_size`` bytes, None on the CPU), so it can run inside a
    conditional CUDA graph node (the substep loop).

    ``sort_key``: int32, twice the capacity (cells, then slots); ``sort_index``: int32, at least
    the capacity; ``cell_count``, ``cell_start``: int32, cells + 1; afterwards the particles of
    flat cell c are ``sorted_*[cell_start[c]:cell_start[c + 1]]``. ``sorted_affine`` is written
    only with ``apic``."""
    device = particle_x.device
    nx, ny, nz = (int(n) for n in shape)
    capacity = int(particle_x.shape[0])
    cells = nx * ny * nz
    cell_count.zero_()
    if capacity == 0:
        cell_start.zero_()
        return
    wp.launch(bin_kernel, dim=capacity, inputs=[particle_x, particle_count, wp.vec3(*lower), float(dx), nx, ny, nz],
              outputs=[sort_key, cell_count], device=device)
    wp.utils.array_scan(cell_count, cell_start, inclusive=False, temp_storage=scan_temp)
    wp.launch(place_kernel, dim=capacity, inputs=[sort_key, cell_start, particle_count, capacity],
              outputs=[sort_index], device=device)
    wp.launch(order_cells_kernel, dim=cells, inputs=[cell_start], outputs=[sort_index], device=device)
    wp.launch(gather_sorted_kernel, dim=capacity, inputs=[sort_index, particle_count, int(apic), particle_x, particle_v,
                                                          particle_affine],
              outputs=[sorted_x, sorted_v, sorted_affine], device=device)


@wp.kernel
def p2g_gather_kernel(
    sorted_x: wp.array[wp.vec3],
    sorted_v: wp.array[wp.vec3],
    sorted_affine: wp.array[wp.mat33],
    cell_start: wp.array[wp.int32],
    nx: int,
    ny: int,
    nz: int,
    lower: wp.vec3,
    dx: float,
    offset: wp.vec3,
    axis: int,
    apic: int,
    face: wp.array3d[float],
    face_old: wp.array3d[float],
):
    fi, fj, fk = wp.tid()
    idx = wp.vec3i(fi, fj, fk)
    # cells whose particles can reach this face: its stencil base is the particle's cell along the
    # face normal and the cell or the one below along the other axes
    lo = wp.vec3i(wp.max(fi - 1, 0), wp.max(fj - 1, 0), wp.max(fk - 1, 0))
    hi = wp.vec3i(wp.min(fi + wp.where(axis == 0, 0, 1), nx - 1), wp.min(fj + wp.where(axis == 1, 0, 1), ny - 1),
                  wp.min(fk + wp.where(axis == 2, 0, 1), nz - 1))
    fnx = face.shape[0]
    fny = face.shape[1]
    fnz = face.shape[2]
    xf = lower + dx * (wp.vec3(float(fi), float(fj), float(fk)) + offset)
    num = float(0.0)
    den = float(0.0)
    for ci in range(lo[0], hi[0] + 1):
        for cj in range(lo[1], hi[1] + 1):
            row = (ci * ny + cj) * nz
            for s in range(cell_start[row + lo[2]], cell_start[row + hi[2] + 1]):
                x = sorted_x[s]
                base, f, mask = staggered_stencil(fnx, fny, fnz, lower, dx, offset, x)
                d = idx - base
                if d[0] >= 0 and d[0] <= 1 and d[1] >= 0 and d[1] <= 1 and d[2] >= 0 and d[2] <= 1:
                    wx = wp.where(d[0] == 0, 1.0 - f[0], f[0])
                    wy = wp.where(d[1] == 0, 1.0 - f[1], f[1])
                    wz = wp.where(d[2] == 0, 1.0 - f[2], f[2])
                    w = wx * wy * wz
                    value = sorted_v[s][axis]
                    if apic != 0:
                        value += wp.dot(sorted_affine[s][axis], xf - x)
                    num += w * value
                    den += w
    u = wp.where(den > 0.0, num / wp.max(den, 1.0e-30), 0.0)
    face[fi, fj, fk] = u
    face_old[fi, fj, fk] = u


def p2g_gather(sorted_x, sorted_v, sorted_affine, cell_start, shape, lower, dx: float, apic: bool,
               face_u, face_v, face_w, face_u_old, face_v_old, face_w_old):
    """The gather transfer (see the module) of particles sorted by ``sort_by_cell``: every face of
    ``face_*`` and ``face_*_old`` written once (0 where no particle reaches)."""
    nx, ny, nz = (int(n) for n in shape)
    for axis, (face, old, offset) in enumerate(((face_u, face_u_old, U_OFFSET), (face_v, face_v_old, V_OFFSET),
                                                (face_w, face_w_old, W_OFFSET))):
        wp.launch(p2g_gather_kernel, dim=face.shape,
                  inputs=[sorted_x, sorted_v, sorted_affine, cell_start, nx, ny, nz, wp.vec3(*lower), float(dx),
                          offset, axis, int(apic)],
                  outputs=[face, old], device=face.device)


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
