"""Foam candidate region (Eq 12) and marching squares over it (Algorithm 1 steps 8-9).

Candidates (Kim & Kim 2022, Eq 12): on the (Ny, Nx) node lattice of the screen maps,

    C*[j, i] = 1  if M[j, i] = 1 and D*[j, i] > gamma and F*[j, i] > beta,  else 0,

with D* the denoised acceleration map, F* the curvature of the denoised depth map and M the
coverage mask (an uncovered node never becomes a candidate, whatever the filters left there).

Marching squares fills the *inside* of the binary field C* with triangles. Cell (j, i) is the
square between nodes (i, j), (i + 1, j), (i + 1, j + 1), (i, j + 1) (corners c0..c3,
counter-clockwise with x to the right and y up); node (i, j) sits at pixel (i*h, j*h). Walking
the cell's boundary c0, e0, c1, e1, c2, e2, c3, e3 (e_k the midpoint of the edge from c_k to
c_(k+1)) and keeping the inside corners and the midpoints of the edges whose two corners differ
gives the inside polygon of every one of the 16 cases; it is convex and is fanned from its first
vertex into (vertices - 2) triangles, all counter-clockwise. Vertices sit at edge midpoints
because C* is binary. The two saddle cases (5 and 10: diagonal corners inside) are resolved
deterministically as *connected* (the centre, with the corner average 1/2, counts as inside), so
they give a hexagon of 4 triangles; a cell gives at most 4 triangles, hence the capacity
4 (Nx - 1)(Ny - 1). The area covered per cell is 0, 1/8, 1/2, 3/4, 7/8 or 1 cell for 0, 1,
2 adjacent, 2 diagonal, 3 or 4 inside corners.

Variable-size output by count, exclusive scan, write: the triangles of cell c = j (Nx - 1) + i
start at the scan of the per-cell counts, so their order is deterministic (row-major cells, fan
order within a cell) and the triangle count stays on the device.
"""
import warp as wp


@wp.kernel
def candidates_kernel(
    mask: wp.array2d[float],
    accel_f: wp.array2d[float],
    curvature: wp.array2d[float],
    gamma: float,
    beta: float,
    candidate: wp.array2d[float],
):
    j, i = wp.tid()
    c = float(0.0)
    if mask[j, i] > 0.5 and accel_f[j, i] > gamma and curvature[j, i] > beta:
        c = 1.0
    candidate[j, i] = c


def compute_candidates(mask, accel_f, curvature, gamma: float, beta: float, candidate) -> None:
    """C* of Eq 12 into ``candidate`` (Ny, Nx), 1.0 inside and 0.0 outside."""
    if candidate.size == 0:
        return
    wp.launch(
        candidates_kernel,
        dim=candidate.shape,
        inputs=[mask, accel_f, curvature, float(gamma), float(beta)],
        outputs=[candidate],
        device=candidate.device,
    )


@wp.func
def cell_case(candidate: wp.array2d[float], j: int, i: int):
    """4-bit case of cell (j, i): bit k set when corner c_k is inside C*."""
    case = int(0)
    if candidate[j, i] > 0.5:
        case = case | 1
    if candidate[j, i + 1] > 0.5:
        case = case | 2
    if candidate[j + 1, i + 1] > 0.5:
        case = case | 4
    if candidate[j + 1, i] > 0.5:
        case = case | 8
    return case


@wp.func
def boundary_point_kept(case: int, p: int):
    """Whether boundary point p (even: corner p/2, odd: midpoint of edge (p-1)/2) is a vertex of
    the inside polygon of ``case``."""
    k = p >> 1
    inside_a = (case >> k) & 1
    if (p & 1) == 0:
        return inside_a == 1
    inside_b = (case >> ((k + 1) & 3)) & 1
    return inside_a != inside_b


@wp.func
def boundary_point_offset(p: int):
    """Position of boundary point p in the unit cell, in cell units."""
    o = wp.vec2(0.0, 0.0)
    if p == 1:
        o = wp.vec2(0.5, 0.0)
    elif p == 2:
        o = wp.vec2(1.0, 0.0)
    elif p == 3:
        o = wp.vec2(1.0, 0.5)
    elif p == 4:
        o = wp.vec2(1.0, 1.0)
    elif p == 5:
        o = wp.vec2(0.5, 1.0)
    elif p == 6:
        o = wp.vec2(0.0, 1.0)
    elif p == 7:
        o = wp.vec2(0.0, 0.5)
    return o


@wp.func
def polygon_size(case: int):
    n = int(0)
    for p in range(8):
        if boundary_point_kept(case, p):
            n += 1
    return n


@wp.func
def polygon_vertex(case: int, v: int):
    """The v-th vertex (cell units) of the inside polygon of ``case``, counter-clockwise."""
    seen = int(0)
    out = wp.vec2(0.0, 0.0)
    for p in range(8):
        if boundary_point_kept(case, p):
            if seen == v:
                out = boundary_point_offset(p)
            seen += 1
    return out


@wp.kernel
def count_cell_triangles_kernel(candidate: wp.array2d[float], cell_tris: wp.array[wp.int32]):
    j, i = wp.tid()
    nx1 = candidate.shape[1] - 1
    n = polygon_size(cell_case(candidate, j, i))
    t = int(0)
    if n >= 3:
        t = n - 2
    cell_tris[j * nx1 + i] = t


@wp.kernel
def total_triangles_kernel(
    cell_tris: wp.array[wp.int32], cell_offset: wp.array[wp.int32], tri_count: wp.array[wp.int32]
):
    last = cell_tris.shape[0] - 1
    tri_count[0] = cell_offset[last] + cell_tris[last]


@wp.kernel
def write_cell_triangles_kernel(
    candidate: wp.array2d[float],
    cell_offset: wp.array[wp.int32],
    h: float,
    tri_xy: wp.array2d[wp.vec2],
):
    j, i = wp.tid()
    nx1 = candidate.shape[1] - 1
    case = cell_case(candidate, j, i)
    n = polygon_size(case)
    if n < 3:
        return
    base = cell_offset[j * nx1 + i]
    origin = wp.vec2(float(i), float(j))
    v0 = (origin + polygon_vertex(case, 0)) * h
    for t in range(n - 2):
        tri_xy[base + t, 0] = v0
        tri_xy[base + t, 1] = (origin + polygon_vertex(case, t + 1)) * h
        tri_xy[base + t, 2] = (origin + polygon_vertex(case, t + 2)) * h


def triangle_capacity(nx: int, ny: int) -> int:
    """Most triangles marching squares can give on an (ny, nx) lattice: 4 per cell."""
    return 4 * max(nx - 1, 0) * max(ny - 1, 0)


def marching_squares(candidate, h: float, cell_tris, cell_offset, tri_xy, tri_count) -> None:
    """Triangles filling the inside of ``candidate`` (Ny, Nx) into ``tri_xy``.

    ``cell_tris``, ``cell_offset``: int32 scratch of (Ny - 1)(Nx - 1) entries (per-cell triangle
    counts and their exclusive scan). ``tri_xy``: (capacity, 3) vec2, the vertices in pixels
    (x = i*h, y = j*h), counter-clockwise; ``tri_count`` (1,) int32 receives the count on the device.
    """
    ny, nx = candidate.shape
    if nx < 2 or ny < 2:
        tri_count.zero_()
        return
    device = candidate.device
    wp.launch(count_cell_triangles_kernel, dim=(ny - 1, nx - 1), inputs=[candidate], outputs=[cell_tris], device=device)
    wp.utils.array_scan(cell_tris, cell_offset, inclusive=False)
    wp.launch(total_triangles_kernel, dim=1, inputs=[cell_tris, cell_offset], outputs=[tri_count], device=device)
    wp.launch(
        write_cell_triangles_kernel,
        dim=(ny - 1, nx - 1),
        inputs=[candidate, cell_offset, float(h)],
        outputs=[tri_xy],
        device=device,
    )
