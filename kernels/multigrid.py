"""Geometric multigrid V-cycle kernels for the pressure Poisson problem.

After McAdams, Sifakis & Teran 2010, "A parallel multigrid Poisson solver for fluids simulation
on large grids" (SCA): cell-centred levels with ceil(n / 2) cells per axis, cell types coarsened
by "AIR if any child is AIR, else FLUID if any child is FLUID, else SOLID" (children outside the
fine grid count as SOLID), the same 7-point operator rediscretised on every level (``pressure.py``),
trilinear prolongation P and restriction R = P^T / 2 (the full-weighting stencil 1/8, 3/8, 3/8,
1/8 per axis times the (2h / h)^2 = 4 of the coarse operator's scaling), and red-black
Gauss-Seidel smoothing (red: (i + j + k) even). Vectors are flat per level,
``(i * ny + j) * nz + k``, with the byte ``diag`` of ``pressure.py`` marking the active cells.

Invariant: every vector the V-cycle reads is 0 at inactive cells. ``smooth_first`` can write
every cell (0 at inactive ones); the other kernels write active cells only, so a dam break that is
mostly air costs one byte load per air cell. The invariant also lets the stencils sum neighbours
without reading their ``diag`` (``zeroed_neighbour_sum``): an inactive neighbour holds exactly 0.

The V-cycle of a level is fused into few launches, each the same arithmetic as the unfused
sequence (red half-sweep, black half-sweep, residual, restriction, prolongation, ...):

- ``smooth_first``: the first red-black sweep from a zero guess in one launch (a black cell
  computes its red neighbours' values rhs / diag on the fly, bit for bit what the red half-sweep
  stores);
- ``smooth``: one half-sweep;
- ``residual_restrict``: residual and restriction in one launch. A down-smoother ends on a black
  half-sweep, after which the residual of every black cell is 0 in exact arithmetic (Gauss-Seidel
  solves that row), so only red residuals are computed and restricted;
- ``prolong_smooth``: correction x += P x_coarse fused with the first up half-sweep (black): a
  black cell adds the prolonged correction to its red neighbours on the fly; the red cells keep
  their uncorrected value, which the following red half-sweep overwrites without reading;
- ``smooth_dot``: a half-sweep that also sums r . z over both colours (the CG's dot product).
"""
from typing import Any

import warp as wp

from .common import AIR, FLUID, SOLID
from .pressure import flat_index
from .reduce import reduction_launch

# Unrolling the 4 x 4 x 4 restriction and 6 x 8 prolongation loops costs 150 to 250 registers a
# thread and with them the occupancy these memory-bound kernels need; so no loop unrolls.
wp.set_module_options({"max_unroll": 1, "enable_backward": False})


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
def zeroed_neighbour_sum(x: Any, c: int, i: int, j: int, k: int, nx: int, ny: int, nz: int):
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


@wp.func
def zero_guess_value(diag: Any, rhs: Any, n: int):
    """What the first red half-sweep from x = 0 stores at cell n: rhs / diag, 0 if inactive."""
    d = int(diag[n])
    v = 0.0
    if d != 0:
        v = rhs[n] / float(d)
    return v


@wp.func
def zero_guess_neighbour_sum(diag: Any, rhs: Any, c: int, i: int, j: int, k: int,
                             nx: int, ny: int, nz: int):
    """``zeroed_neighbour_sum`` of the red values ``zero_guess_value`` around a black cell."""
    sj = nz
    si = ny * nz
    s = 0.0
    if i > 0:
        s += zero_guess_value(diag, rhs, c - si)
    if i < nx - 1:
        s += zero_guess_value(diag, rhs, c + si)
    if j > 0:
        s += zero_guess_value(diag, rhs, c - sj)
    if j < ny - 1:
        s += zero_guess_value(diag, rhs, c + sj)
    if k > 0:
        s += zero_guess_value(diag, rhs, c - 1)
    if k < nz - 1:
        s += zero_guess_value(diag, rhs, c + 1)
    return s


@wp.func
def first_value(diag: Any, rhs: Any, c: int, i: int, j: int, k: int, nx: int, ny: int, nz: int):
    """x at cell c after the first red-black sweep from x = 0 (0 at inactive cells)."""
    d = int(diag[c])
    v = 0.0
    if d != 0:
        s = rhs[c]
        if ((i + j + k) & 1) == 1:
            s += zero_guess_neighbour_sum(diag, rhs, c, i, j, k, nx, ny, nz)
        v = s / float(d)
    return v


@wp.kernel
def smooth_first_kernel(nx: int, ny: int, nz: int, write_inactive: int, rows: wp.array[wp.uint8],
                        diag: wp.array[wp.uint8], rhs: wp.array[float], x: wp.array[float]):
    i, j, k = wp.tid()
    c = flat_index(i, j, k, ny, nz)
    if write_inactive == 0:
        if rows[i * ny + j] == wp.uint8(0):
            return
        if diag[c] == wp.uint8(0):
            return
    x[c] = first_value(diag, rhs, c, i, j, k, nx, ny, nz)


def smooth_first(shape, rows, diag, rhs, x, write_inactive: bool = True):
    """The first red-black Gauss-Seidel sweep (red, then black) from x = 0, in one launch.

    With ``write_inactive`` every cell is written (0 at inactive cells), so x may hold anything
    before; without, only active cells are (rows without one skipped, ``pressure.active_rows``),
    for an x that is already 0 at the inactive ones."""
    nx, ny, nz = shape
    wp.launch(smooth_first_kernel, dim=shape, inputs=[nx, ny, nz, int(write_inactive), rows, diag, rhs],
              outputs=[x], device=x.device)


@wp.func
def colour_cell(i: int, j: int, kk: int, color: int):
    """k of the cell of ``color`` ((i + j + k) % 2) in pair kk of row (i, j)."""
    return 2 * kk + ((i + j + color) & 1)


@wp.func
def active_colour_cell(i: int, j: int, kk: int, color: int, ny: int, nz: int, rows: wp.array[wp.uint8],
                       diag: wp.array[wp.uint8], offset: int):
    """(k, c, d) of the cell of ``color`` in pair kk of row (i, j): its k, its flat index plus
    ``offset`` and its diagonal; d = 0 when the cell lies past nz, its row holds no active cell
    (``rows``; a zero-length array: no row mask) or it is not a fluid cell."""
    k = colour_cell(i, j, kk, color)
    if k >= nz:
        return k, int(0), int(0)
    if rows.shape[0] > 0:
        if rows[i * ny + j] == wp.uint8(0):
            return k, int(0), int(0)
    c = offset + flat_index(i, j, k, ny, nz)
    return k, c, int(diag[c])


@wp.func
def smooth_value(d: int, rhs: Any, x: Any, c: int, i: int, j: int, k: int, nx: int, ny: int, nz: int):
    """Gauss-Seidel update of active cell c (diagonal d) from its neighbours."""
    return (rhs[c] + zeroed_neighbour_sum(x, c, i, j, k, nx, ny, nz)) / float(d)


@wp.kernel
def smooth_kernel(
    nx: int,
    ny: int,
    nz: int,
    color: int,
    rows: wp.array[wp.uint8],
    diag: wp.array[wp.uint8],
    rhs: wp.array[float],
    x: wp.array[float],
):
    i, j, kk = wp.tid()
    k, c, d = active_colour_cell(i, j, kk, color, ny, nz, rows, diag, 0)
    if d == 0:
        return
    x[c] = smooth_value(d, rhs, x, c, i, j, k, nx, ny, nz)


def smooth(shape, color: int, rows, diag, rhs, x):
    """One Gauss-Seidel half-sweep on the active cells with (i + j + k) % 2 == color (``rows``:
    ``pressure.active_rows``)."""
    nx, ny, nz = shape
    wp.launch(smooth_kernel, dim=(nx, ny, (nz + 1) // 2), inputs=[nx, ny, nz, int(color), rows, diag, rhs],
              outputs=[x], device=x.device)


@wp.func
def cell_residual(diag: Any, rhs: Any, x: Any, c: int, i: int, j: int, k: int, nx: int, ny: int, nz: int):
    """(rhs - A x) at cell c, 0 at inactive cells."""
    d = int(diag[c])
    r = 0.0
    if d != 0:
        r = rhs[c] - (float(d) * x[c] - zeroed_neighbour_sum(x, c, i, j, k, nx, ny, nz))
    return r


@wp.kernel
def residual_kernel(
    nx: int, ny: int, nz: int, diag: wp.array[wp.uint8], rhs: wp.array[float], x: wp.array[float],
    res: wp.array[float]
):
    i, j, k = wp.tid()
    c = flat_index(i, j, k, ny, nz)
    res[c] = cell_residual(diag, rhs, x, c, i, j, k, nx, ny, nz)


def residual(shape, diag, rhs, x, res):
    """res = rhs - A x on active cells, 0 elsewhere (the unfused reference of ``residual_restrict``)."""
    nx, ny, nz = shape
    wp.launch(residual_kernel, dim=shape, inputs=[nx, ny, nz, diag, rhs, x], outputs=[res], device=res.device)


@wp.func
def child_weight(d: int):
    """Trilinear weight of a fine cell at offset d in {-1, 0, 1, 2} from 2 * I in its coarse cell I's stencil."""
    if d == 0 or d == 1:
        return 0.75
    return 0.25


@wp.func
def restricted_residual(fine_diag: Any, fine_rhs: Any, fine_x: Any, fo: int, fnx: int, fny: int, fnz: int,
                        ci: int, cj: int, ck: int):
    """(P^T r / 2) at coarse cell (ci, cj, ck) of the red fine residuals (fine level at offset fo)."""
    s = float(0.0)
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
                        # black residuals are 0 after a down-smoother that ends on black
                        if k >= 0 and k < fnz and ((i + j + k) & 1) == 0:
                            f = fo + flat_index(i, j, k, fny, fnz)
                            s += wij * child_weight(dk) * cell_residual(fine_diag, fine_rhs, fine_x, f, i, j, k,
                                                                        fnx, fny, fnz)
    return 0.5 * s


@wp.kernel
def residual_restrict_kernel(
    fnx: int,
    fny: int,
    fnz: int,
    fine_diag: wp.array[wp.uint8],
    fine_rhs: wp.array[float],
    fine_x: wp.array[float],
    cny: int,
    cnz: int,
    coarse_diag: wp.array[wp.uint8],
    coarse_rhs: wp.array[float],
):
    ci, cj, ck = wp.tid()
    c = flat_index(ci, cj, ck, cny, cnz)
    if coarse_diag[c] == wp.uint8(0):
        return
    coarse_rhs[c] = restricted_residual(fine_diag, fine_rhs, fine_x, 0, fnx, fny, fnz, ci, cj, ck)


def residual_restrict(fine_shape, fine_diag, fine_rhs, fine_x, coarse_shape, coarse_diag, coarse_rhs):
    """coarse_rhs = P^T (fine_rhs - A fine_x) / 2 on active coarse cells, for a fine_x whose last
    half-sweep was black (its black residuals are 0). Inactive coarse cells are not written."""
    fnx, fny, fnz = fine_shape
    wp.launch(residual_restrict_kernel, dim=coarse_shape,
              inputs=[fnx, fny, fnz, fine_diag, fine_rhs, fine_x, coarse_shape[1], coarse_shape[2], coarse_diag],
              outputs=[coarse_rhs], device=coarse_rhs.device)


@wp.func
def parent_offset(i: int):
    """The second coarse cell of fine cell i's trilinear stencil: I - 1 for even i, I + 1 for odd i."""
    return 2 * (i & 1) - 1


@wp.func
def coarse_value(x: Any, o: int, i: int, j: int, k: int, nx: int, ny: int, nz: int):
    """x at cell (i, j, k) of a level at offset o, 0 outside it (x is 0 at inactive cells)."""
    v = float(0.0)
    if i >= 0 and j >= 0 and k >= 0 and i < nx and j < ny and k < nz:
        v = x[o + flat_index(i, j, k, ny, nz)]
    return v


@wp.func
def prolonged(coarse_x: Any, co: int, i: int, j: int, k: int, cnx: int, cny: int, cnz: int):
    """(P coarse_x) at fine cell (i, j, k): trilinear interpolation of the 8 nearest coarse cells."""
    ci = i >> 1
    cj = j >> 1
    ck = k >> 1
    oi = ci + parent_offset(i)
    oj = cj + parent_offset(j)
    ok = ck + parent_offset(k)
    s = float(0.0)
    for a in range(2):
        ii = wp.where(a == 0, ci, oi)
        wa = wp.where(a == 0, 0.75, 0.25)
        for b in range(2):
            jj = wp.where(b == 0, cj, oj)
            wab = wa * wp.where(b == 0, 0.75, 0.25)
            for c in range(2):
                kk = wp.where(c == 0, ck, ok)
                s += wab * wp.where(c == 0, 0.75, 0.25) * coarse_value(coarse_x, co, ii, jj, kk, cnx, cny, cnz)
    return s


@wp.func
def prolong_smooth_value(coarse_x: Any, co: int, cnx: int, cny: int, cnz: int, d: int, diag: Any, rhs: Any,
                         x: Any, c: int, i: int, j: int, k: int, nx: int, ny: int, nz: int):
    """Gauss-Seidel update of active black cell c (diagonal d) from its red neighbours, each active
    one corrected by P coarse_x; neighbours in the order of ``zeroed_neighbour_sum``."""
    s = float(0.0)
    for nb in range(6):
        axis = nb >> 1
        step = 2 * (nb & 1) - 1
        ni = i + wp.where(axis == 0, step, 0)
        nj = j + wp.where(axis == 1, step, 0)
        nk = k + wp.where(axis == 2, step, 0)
        if ni >= 0 and nj >= 0 and nk >= 0 and ni < nx and nj < ny and nk < nz:
            n = c + (ni - i) * ny * nz + (nj - j) * nz + (nk - k)
            v = x[n]
            if int(diag[n]) != 0:
                v = v + prolonged(coarse_x, co, ni, nj, nk, cnx, cny, cnz)
            s += v
    return (rhs[c] + s) / float(d)


@wp.kernel
def prolong_smooth_kernel(
    cnx: int,
    cny: int,
    cnz: int,
    coarse_diag: wp.array[wp.uint8],
    coarse_x: wp.array[float],
    nx: int,
    ny: int,
    nz: int,
    rows: wp.array[wp.uint8],
    diag: wp.array[wp.uint8],
    rhs: wp.array[float],
    x: wp.array[float],
):
    i, j, kk = wp.tid()
    k, c, d = active_colour_cell(i, j, kk, 1, ny, nz, rows, diag, 0)
    if d == 0:
        return
    x[c] = prolong_smooth_value(coarse_x, 0, cnx, cny, cnz, d, diag, rhs, x, c, i, j, k, nx, ny, nz)


def prolong_smooth(coarse_shape, coarse_diag, coarse_x, fine_shape, fine_rows, fine_diag, fine_rhs, fine_x):
    """x += P coarse_x followed by a black half-sweep, in one launch over the black cells.

    Afterwards the black cells hold what the unfused pair stores; the red cells lack the
    correction, so a red half-sweep (which overwrites them unread) must follow."""
    cnx, cny, cnz = coarse_shape
    nx, ny, nz = fine_shape
    wp.launch(prolong_smooth_kernel, dim=(nx, ny, (nz + 1) // 2),
              inputs=[cnx, cny, cnz, coarse_diag, coarse_x, nx, ny, nz, fine_rows, fine_diag, fine_rhs],
              outputs=[fine_x],
              device=fine_x.device)


@wp.kernel
def smooth_dot_kernel(
    nx: int,
    ny: int,
    nz: int,
    color: int,
    blocks: int,
    rows: wp.array[wp.uint8],
    diag: wp.array[wp.uint8],
    rhs: wp.array[float],
    x: wp.array[float],
    state: wp.array[int],
    column: int,
    dots: wp.array3d[float],
):
    block, lane = wp.tid()
    half = (nz + 1) // 2
    v = float(0.0)
    for m in range(block * wp.block_dim() + lane, nx * ny * half, blocks * wp.block_dim()):
        kk = m % half
        j = (m / half) % ny
        i = m / (half * ny)
        if rows[i * ny + j] == wp.uint8(0):
            continue
        for h in range(2):
            k = 2 * kk + h
            if k < nz:
                c = flat_index(i, j, k, ny, nz)
                d = int(diag[c])
                if d != 0:
                    xc = x[c]
                    if ((i + j + k + color) & 1) == 0:
                        xc = smooth_value(d, rhs, x, c, i, j, k, nx, ny, nz)
                        x[c] = xc
                    v += rhs[c] * xc
    s = wp.tile_sum(wp.tile(v))
    if lane == 0:
        dots[state[0], column, block] = s[0]


def smooth_dot(shape, color: int, rows, diag, rhs, x, state, column: int, dots):
    """A half-sweep of ``color`` that then records sum(rhs * x) over all cells as the partial sums
    dots[state[0], column, block] of its blocks (``pcg.dot_total`` adds them up)."""
    nx, ny, nz = shape
    blocks, bd = reduction_launch(nx * ny * ((nz + 1) // 2), x.device)
    wp.launch_tiled(smooth_dot_kernel, dim=[blocks],
                    inputs=[nx, ny, nz, int(color), blocks, rows, diag, rhs, x, state, int(column)], outputs=[dots],
                    block_dim=bd, device=x.device)
