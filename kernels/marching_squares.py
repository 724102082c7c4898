"""Foam candidate weights (Eq 12) and marching squares over them (Algorithm 1 steps 8-9).

Candidates (Kim & Kim 2022, Eq 12): the paper keeps a node when D* > gamma and F* > beta, with
D* the denoised acceleration map and F* the curvature of the denoised depth map. Here both
criteria are physical quantities through smooth ramps, and C* is a weight in [0, 1] on the
(Ny, Nx) node lattice of the screen maps:

    a[j, i]  = D*[j, i] / dt_D                       (m/s^2; D* is |v(t + dt_D) - v(t)| in m/s,
                                                      measured over the step length dt_D)
    k[j, i]  = mean curvature of Z* at the world scale R (1/m, ``crest_curvature``)
    C*[j, i] = M[j, i] * ramp(a; a_lo, a_hi) * ramp(k; k_lo, k_hi)
    ramp(x; lo, hi) = 0 for x <= lo, 1 for x >= hi, s^2 (3 - 2 s) with s = (x - lo)/(hi - lo) between

(``smooth_ramp`` below; lo = hi is a step at lo). An uncovered node (M = 0) never becomes a
candidate, whatever the filters left there. The paper's hard cuts are the limit
lo = hi = gamma / dt_D and lo = hi = beta. **Departure:** the paper thresholds F* of Eq 11 (van
der Laan's curvature, one node apart); that F* sees the spheres of single particles on a map
whose nodes are finer than the particles and not on a coarser one, so the foam changed threefold
between 200x150 and 400x300 maps. ``k`` is the same mean curvature (1/m) of the same denoised
depth Z*, measured over a fixed world radius R = 10 cm (``kernels/crest.py``,
``crest_curvature``): a quadric height field fitted by least squares to the nodes of two rings
(R, R/2) lifted to view space with the exact perspective, its mean curvature with the slope terms
of the height-field formula (as van der Laan's F*). A tilted plane reads 0 and a sphere 1/rho
wherever it is seen (the ring-mean Laplacian used before read a flat, tilted still surface as
curved: median 1.2 1/m, tenth of its nodes over 13 1/m). F* is still computed and written to the maps.

Marching squares fills the region {C* > 0} with triangles; emission (kernels/foam_emit.py) weights
the triangles of cell (j, i) by ``cell_weight``: the mean C* of the cell's four corners over the
fraction of the cell its triangles fill. A cell's triangles then carry the cell's share of the
integral of C* (each node's C* times its node area, a quarter to each of the node's four cells),
so the candidate surface that emits is sum_nodes C* x node area at any map resolution, however
thin or spotty the region {C* > 0} is. (Weighting each triangle by C* at its centroid, as before,
counts an isolated candidate node at 35% of its area: 4 corner triangles of 1/8 cell with C* at
1 - 1/6 of the way to the outside nodes. The region gets spottier at finer grids and coarser maps,
so the dam break's foam changed by 71% from grid 32 to 64 and by 34% from 200x150 to 400x300
screens, where the integral of C* changes by 13% and 3.5%.) Cell (j, i) is the
square between nodes (i, j), (i + 1, j), (i + 1, j + 1), (i, j + 1) (corners c0..c3,
counter-clockwise with x to the right and y up); node (i, j) sits at pixel (i*h, j*h). Walking
the cell's boundary c0, e0, c1, e1, c2, e2, c3, e3 (e_k the midpoint of the edge from c_k to
c_(k+1)) and keeping the inside corners and the midpoints of the edges whose two corners differ
gives the inside polygon of every one of the 16 cases; it is convex and is fanned from its first
vertex into (vertices - 2) triangles, all counter-clockwise. Vertices sit at edge midpoints
(the region is the binary field C* > 0). The two saddle cases (5 and 10: diagonal corners inside) are resolved
deterministically as *connected* (the centre, with the corner average 1/2, counts as inside), so
they give a hexagon of 4 triangles; a cell gives at most 4 triangles, hence the capacity
4 (Nx - 1)(Ny - 1). The area covered per cell is 0, 1/8, 1/2, 3/4, 7/8 or 1 cell for 0, 1,
2 adjacent, 2 diagonal, 3 or 4 inside corners.

Variable-size output by count, exclusive scan, write: the triangles of cell c = j (Nx - 1) + i
start at the scan of the per-cell counts, so their order is deterministic (row-major cells, fan
order within a cell) and the triangle count stays on the device.
"""
import warp as wp

from .crest import CREST_SCALE, crest_curvature

wp.set_module_options({"enable_backward": False})


@wp.func
def smooth_ramp(x: float, lo: float, hi: float):
    """0 for x <= lo, 1 for x >= hi, smoothstep s^2 (3 - 2 s), s = (x - lo)/(hi - lo), between."""
    if x <= lo:
        return 0.0
    if x >= hi:
        return 1.0
    s = (x - lo) / (hi - lo)
    return s * s * (3.0 - 2.0 * s)


@wp.kernel
def candidates_kernel(
    mask: wp.array2d[float],
    accel_f: wp.array2d[float],
    depth_f: wp.array2d[float],
    depth_scale: float,
    depth_offset: float,
    inv_fx: float,
    inv_fy: float,
    scale: float,
    inv_dt: float,
    accel_lo: float,
    accel_hi: float,
    curv_lo: float,
    curv_hi: float,
    candidate: wp.array2d[float],
):
    j, i = wp.tid()
    c = float(0.0)
    if mask[j, i] > 0.5:
        ramp_a = smooth_ramp(accel_f[j, i] * inv_dt, accel_lo, accel_hi)
        if ramp_a > 0.0:
            k = crest_curvature(depth_f, mask, j, i, depth_scale, depth_offset, inv_fx, inv_fy, scale)
            c = ramp_a * smooth_ramp(k, curv_lo, curv_hi)
    candidate[j, i] = c


def compute_candidates(mask, accel_f, depth_f, camera, accel_dt: float, acceleration, curvature_ramp,
                       candidate, scale: float = CREST_SCALE) -> None:
    """C* of Eq 12 (module docstring) into ``candidate`` (Ny, Nx), a weight in [0, 1].

    ``depth_f``: Z* (clip z'), with ``camera`` (depth_scale, depth_offset, projection) taking it to
    view space; ``accel_dt``: the step length (s) that D* was measured over;
    ``acceleration``: (lo, hi) m/s^2; ``curvature_ramp``: (lo, hi) 1/m; ``scale``: R (m) of
    ``crest_curvature``."""
    if candidate.size == 0:
        return
    wp.launch(
        candidates_kernel,
        dim=candidate.shape,
        inputs=[mask, accel_f, depth_f, float(camera.depth_scale), float(camera.depth_offset),
                1.0 / float(camera.projection[0, 0]), 1.0 / float(camera.projection[1, 1]), float(scale),
                1.0 / float(accel_dt), float(acceleration[0]), float(acceleration[1]),
                float(curvature_ramp[0]), float(curvature_ramp[1])],
        outputs=[candidate],
        device=candidate.device,
    )


@wp.func
def cell_case(candidate: wp.array2d[float], j: int, i: int):
    """4-bit case of cell (j, i): bit k set when corner c_k is inside {C* > 0}."""
    case = int(0)
    if candidate[j, i] > 0.0:
        case = case | 1
    if candidate[j, i + 1] > 0.0:
        case = case | 2
    if candidate[j + 1, i + 1] > 0.0:
        case = case | 4
    if candidate[j + 1, i] > 0.0:
        case = case | 8
    return case


@wp.func
def inside_fraction(case: int):
    """Fraction of a cell that marching squares fills in case ``case`` (``cell_case``): 0, 1/8, 1/2,
    3/4, 7/8 or 1 for 0, 1, 2 adjacent, 2 diagonal (the connected saddle), 3 or 4 inside corners."""
    n = (case & 1) + ((case >> 1) & 1) + ((case >> 2) & 1) + ((case >> 3) & 1)
    f = float(0.0)
    if n == 1:
        f = 0.125
    elif n == 2:
        f = 0.5
        if case == 5 or case == 10:
            f = 0.75
    elif n == 3:
        f = 0.875
    elif n == 4:
        f = 1.0
    return f


@wp.func
def cell_weight(candidate: wp.array2d[float], j: int, i: int):
    """Emission weight of the triangles of cell (j, i) (module docstring): the mean C* of its four
    corners over ``inside_fraction``, so that the cell's triangles, area times weight, sum to the
    cell's area times its mean corner C*; 0 for a cell without triangles. At most 2 (one corner of
    C* = 1)."""
    f = inside_fraction(cell_case(candidate, j, i))
    if f == 0.0:
        return 0.0
    mean = 0.25 * (candidate[j, i] + candidate[j, i + 1] + candidate[j + 1, i + 1] + candidate[j + 1, i])
    return mean / f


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
    """Triangles filling {``candidate`` > 0} (Ny, Nx) into ``tri_xy``.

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
