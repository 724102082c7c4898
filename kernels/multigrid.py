"""Geometric multigrid V-cycle kernels for the pressure Poisson problem.

After McAdams, Sifakis & Teran 2010, "A parallel multigrid Poisson solver for fluids simulation
on large grids" (SCA): cell-centred levels with ceil(n / 2) cells per axis, cell types coarsened
by "AIR if any child is AIR, else FLUID if any child is FLUID, else SOLID" (children outside the
fine grid count as SOLID), the same 7-point operator rediscretised on every level (``pressure.py``),
trilinear prolongation P and restriction R = P^T / 2 (the full-weighting stencil 1/8, 3/8, 3/8,
1/8 per axis times the (2h / h)^2 = 4 of the coarse operator's scaling), and red-black
Gauss-Seidel smoothing. Vectors are flat per level, ``(i * ny + j) * nz + k``, with the byte
``diag`` of ``pressure.py`` marking the active cells; every kernel writes 0 at inactive cells.

That invariant lets the smoother and the residual sum the neighbours' values without reading the
neighbours' ``diag`` (``zeroed_neighbour_sum``): an inactive neighbour (AIR, p = 0, or SOLID,
left out of the operator) holds exactly 0 there. The sums match ``pressure.neighbour_sum`` bit for
bit; they only skip its six byte loads and branches, the Gauss-Seidel kernel being most of a solve.
"""
import warp as wp

from .common import AIR, FLUID, SOLID
from .pressure import active_value, flat_index


@wp.kernel
def coarsen_cell_type_kernel(
    fnx: int, fny: int, fnz: int, fine_type: wp.array[wp.uint8], cny: int, cnz: int, coarse_type: wp.array[wp.uint8]
):
    ci, cj, ck = wp.tid()
    has_air = int(0)
    has_fluid = int(0)
    for di in range(2):
        for dj in range(2):
            for dk in range(2):
                i = 2 * ci + di
                j = 2 * cj + dj
                k = 2 * ck + dk
                if i < fnx and j < fny and k < fnz:
                    t = int(fine_type[flat_index(i, j, k, fny, fnz)])
                    if t == AIR:
                        has_air = 1
                    if t == FLUID:
                        has_fluid = 1
    t = SOLID
    if has_air != 0:
        t = AIR
    elif has_fluid != 0:
        t = FLUID
    coarse_type[flat_index(ci, cj, ck, cny, cnz)] = wp.uint8(t)


def coarsen_cell_type(fine_shape, fine_type, coarse_shape, coarse_type):
    """Cell types of the next coarser level (McAdams et al. 2010, section 4)."""
    fnx, fny, fnz = fine_shape
    wp.launch(coarsen_cell_type_kernel, dim=coarse_shape,
              inputs=[fnx, fny, fnz, fine_type, coarse_shape[1], coarse_shape[2]], outputs=[coarse_type],
              device=coarse_type.device)


@wp.func
def zeroed_neighbour_sum(x: wp.array[float], c: int, i: int, j: int, k: int, nx: int, ny: int, nz: int):
    """Sum of x over the in-domain 6-neighbours of flat cell c = (i, j, k), for an x that is 0 at
    every inactive cell (the multigrid vectors): equals ``neighbour_sum``."""
    sj = nz
    si = ny * nz
    s = 0.0
    if i > 0:
        s += x[c - si]
    if i < nx - 1:
        s += x[c + si]
    if j > 0:
        s += x[c - sj]
    if j < ny - 1:
        s += x[c + sj]
    if k > 0:
        s += x[c - 1]
    if k < nz - 1:
        s += x[c + 1]
    return s


@wp.kernel
def red_black_gauss_seidel_kernel(
    nx: int,
    ny: int,
    nz: int,
    color: int,
    first: int,
    diag: wp.array[wp.uint8],
    rhs: wp.array[float],
    x: wp.array[float],
):
    i, j, kk = wp.tid()
    k = 2 * kk + ((i + j + color) & 1)
    if k >= nz:
        return
    c = flat_index(i, j, k, ny, nz)
    d = int(diag[c])
    v = 0.0
    if d != 0:
        s = rhs[c]
        if first == 0:
            s += zeroed_neighbour_sum(x, c, i, j, k, nx, ny, nz)
        v = s / float(d)
    x[c] = v


def red_black_gauss_seidel(shape, color: int, first: bool, diag, rhs, x):
    """One half-sweep of Gauss-Seidel on the cells with (i + j + k) % 2 == color.

    ``first`` treats x as zero (the first half-sweep from a zero guess), so x may hold anything
    before it; every cell of that color is written (0 at inactive cells).
    """
    nx, ny, nz = shape
    wp.launch(red_black_gauss_seidel_kernel, dim=(nx, ny, (nz + 1) // 2),
              inputs=[nx, ny, nz, int(color), int(first), diag, rhs], outputs=[x], device=x.device)


@wp.kernel
def residual_kernel(
    nx: int, ny: int, nz: int, diag: wp.array[wp.uint8], rhs: wp.array[float], x: wp.array[float],
    res: wp.array[float]
):
    i, j, k = wp.tid()
    c = flat_index(i, j, k, ny, nz)
    d = int(diag[c])
    r = 0.0
    if d != 0:
        r = rhs[c] - (float(d) * x[c] - zeroed_neighbour_sum(x, c, i, j, k, nx, ny, nz))
    res[c] = r


def residual(shape, diag, rhs, x, res):
    """res = rhs - A x on active cells, 0 elsewhere."""
    nx, ny, nz = shape
    wp.launch(residual_kernel, dim=shape, inputs=[nx, ny, nz, diag, rhs, x], outputs=[res], device=res.device)


@wp.func
def child_weight(d: int):
    """Trilinear weight of a fine cell at offset d in {-1, 0, 1, 2} from 2 * I in its coarse cell I's stencil."""
    if d == 0 or d == 1:
        return 0.75
    return 0.25


@wp.kernel
def restrict_kernel(
    fnx: int,
    fny: int,
    fnz: int,
    fine_res: wp.array[float],
    cny: int,
    cnz: int,
    coarse_diag: wp.array[wp.uint8],
    coarse_rhs: wp.array[float],
):
    ci, cj, ck = wp.tid()
    c = flat_index(ci, cj, ck, cny, cnz)
    s = 0.0
    if coarse_diag[c] != wp.uint8(0):
        for di in range(-1, 3):
            i = 2 * ci + di
            if i >= 0 and i < fnx:
                wi = child_weight(di)
                for dj in range(-1, 3):
                    j = 2 * cj + dj
                    if j >= 0 and j < fny:
                        wij = wi * child_weight(dj)
                        for dk in range(-1, 3):
                            k = 2 * ck + dk
                            if k >= 0 and k < fnz:
                                s += wij * child_weight(dk) * fine_res[flat_index(i, j, k, fny, fnz)]
    coarse_rhs[c] = 0.5 * s


def restrict(fine_shape, fine_res, coarse_shape, coarse_diag, coarse_rhs):
    """coarse_rhs = P^T fine_res / 2 on active coarse cells (fine_res is 0 at inactive fine cells)."""
    fnx, fny, fnz = fine_shape
    wp.launch(restrict_kernel, dim=coarse_shape,
              inputs=[fnx, fny, fnz, fine_res, coarse_shape[1], coarse_shape[2], coarse_diag],
              outputs=[coarse_rhs], device=coarse_rhs.device)


@wp.func
def parent_offset(i: int):
    """The second coarse cell of fine cell i's trilinear stencil: I - 1 for even i, I + 1 for odd i."""
    return 2 * (i & 1) - 1


@wp.kernel
def prolong_kernel(
    cnx: int,
    cny: int,
    cnz: int,
    coarse_diag: wp.array[wp.uint8],
    coarse_x: wp.array[float],
    fny: int,
    fnz: int,
    fine_diag: wp.array[wp.uint8],
    fine_x: wp.array[float],
):
    i, j, k = wp.tid()
    f = flat_index(i, j, k, fny, fnz)
    if fine_diag[f] == wp.uint8(0):
        return
    ci = i >> 1
    cj = j >> 1
    ck = k >> 1
    oi = ci + parent_offset(i)
    oj = cj + parent_offset(j)
    ok = ck + parent_offset(k)
    s = 0.0
    for a in range(2):
        ii = wp.where(a == 0, ci, oi)
        wa = wp.where(a == 0, 0.75, 0.25)
        for b in range(2):
            jj = wp.where(b == 0, cj, oj)
            wab = wa * wp.where(b == 0, 0.75, 0.25)
            for c in range(2):
                kk = wp.where(c == 0, ck, ok)
                s += wab * wp.where(c == 0, 0.75, 0.25) * active_value(coarse_x, coarse_diag, ii, jj, kk, cnx, cny, cnz)
    fine_x[f] = fine_x[f] + s


def prolong(coarse_shape, coarse_diag, coarse_x, fine_shape, fine_diag, fine_x):
    """fine_x += P coarse_x (trilinear interpolation of the coarse correction) on active fine cells."""
    cnx, cny, cnz = coarse_shape
    wp.launch(prolong_kernel, dim=fine_shape,
              inputs=[cnx, cny, cnz, coarse_diag, coarse_x, fine_shape[1], fine_shape[2], fine_diag],
              outputs=[fine_x], device=fine_x.device)


@wp.kernel
def axpby_kernel(x: wp.array[float], y: wp.array[float], alpha: float, beta: float, z: wp.array[float]):
    c = wp.tid()
    r = alpha * x[c]
    if beta != 0.0:
        r += beta * y[c]
    z[c] = r


def axpby(x, y, alpha, beta, z):
    """z = alpha * x + beta * y."""
    wp.launch(axpby_kernel, dim=z.shape[0], inputs=[x, y, float(alpha), float(beta)], outputs=[z], device=z.device)
