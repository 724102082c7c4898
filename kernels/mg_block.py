"""The coarse end of the multigrid V-cycle in one launch: one thread block, vectors in shared memory.

Below about 20^3 cells a level's launches cost more than its work. ``block_vcycle`` runs the whole
V-cycle from such a level down to the coarsest and back up as one block of ``BLOCK_DIM``
threads, x and rhs of all those levels in shared memory, with a block barrier
(``wp.tile_scatter_masked``) where ``multigrid.py`` has a launch boundary. Every pass calls the
same per-cell functions as the launch-per-pass kernels, so it computes the same numbers. The
module's block size is fixed (``set_module_options``) so that graph capture finds it loaded.
"""
from typing import Any

import warp as wp

from .multigrid import (colour_cell, first_value, prolong_smooth_value, restricted_residual,
                        smooth_value)
from .pressure import flat_index
from .reduce import cooperative

# Cells the block holds in shared memory (x and rhs, 4 B each: 64 KiB in all), threads per block.
BLOCK_CELLS = 8192
BLOCK_DIM = 512
wp.set_module_options({"block_dim": BLOCK_DIM, "max_unroll": 1, "enable_backward": False})
_BLOCK_CELLS = wp.constant(BLOCK_CELLS)


@wp.func
def block_sweep_cell(t: int, m: int, half: int, nx: int, ny: int, nz: int, color: int, o: int,
                     diag: wp.array[wp.uint8], B: Any, X: Any, prolong: int, co: int, cnx: int, cny: int, cnz: int):
    """(c, value, ok) of thread item t of a half-sweep of ``color`` over the level at offset o:
    the Gauss-Seidel value of its cell, with the coarse correction of the level at co first when
    ``prolong``; ok is False where t names no fluid cell of this colour."""
    if t >= m:
        return int(0), float(0.0), False
    kk = t % half
    j = (t / half) % ny
    i = t / (half * ny)
    k = colour_cell(i, j, kk, color)
    if k >= nz:
        return int(0), float(0.0), False
    c = o + flat_index(i, j, k, ny, nz)
    d = int(diag[c])
    if d == 0:
        return c, float(0.0), False
    if prolong != 0:
        return c, prolong_smooth_value(X, co, cnx, cny, cnz, d, diag, B, X, c, i, j, k, nx, ny, nz), True
    return c, smooth_value(d, B, X, c, i, j, k, nx, ny, nz), True


@wp.kernel
def block_vcycle_kernel(
    levels: int,
    meta: wp.array2d[int],
    sweeps: int,
    coarse_sweeps: int,
    diag: wp.array[wp.uint8],
    rhs: wp.array[float],
    x: wp.array[float],
):
    """The V-cycle below a level, run by one thread block with x and rhs in shared memory.

    ``meta[l] = (nx, ny, nz, offset)`` of level l (0 = the finest of these levels) inside the pooled
    ``diag``, ``rhs``, ``x``; rhs of level 0 is read, x of level 0 is written. Every pass is the
    arithmetic of the launch-per-pass kernels above (the same functions), with a block barrier
    (``tile_scatter_masked``) where those have a launch boundary."""
    _block, lane = wp.tid()
    bd = wp.block_dim()
    X = wp.tile_zeros(shape=_BLOCK_CELLS, dtype=float, storage="shared")
    B = wp.tile_zeros(shape=_BLOCK_CELLS, dtype=float, storage="shared")
    n0 = meta[0, 0] * meta[0, 1] * meta[0, 2]
    o0 = meta[0, 3]
    for base in range(0, n0, bd):
        c = base + lane
        ok = c < n0
        v = float(0.0)
        if ok:
            v = rhs[o0 + c]
        wp.tile_scatter_masked(B, o0 + c, v, ok)
    last = levels - 1
    # down: first sweep, further sweeps, residual + restriction; then the coarsest level
    for l in range(levels):
        nx = meta[l, 0]
        ny = meta[l, 1]
        nz = meta[l, 2]
        o = meta[l, 3]
        n = nx * ny * nz
        for base in range(0, n, bd):
            c = base + lane
            ok = c < n
            v = float(0.0)
            if ok:
                k = c % nz
                j = (c / nz) % ny
                i = c / (ny * nz)
                v = first_value(diag, B, o + c, i, j, k, nx, ny, nz)
            wp.tile_scatter_masked(X, o + c, v, ok)
        half = (nz + 1) // 2
        m = nx * ny * half
        passes = 2 * (sweeps - 1)
        if l == last:
            passes = 2 * (coarse_sweeps - 1) + 2 * coarse_sweeps
        for h in range(passes):
            color = h & 1
            if l == last and h >= 2 * (coarse_sweeps - 1):
                color = 1 - color  # the backward sweeps: black, red
            for base in range(0, m, bd):
                c, v, ok = block_sweep_cell(base + lane, m, half, nx, ny, nz, color, o, diag, B, X, 0, 0, 0, 0, 0)
                wp.tile_scatter_masked(X, c, v, ok)
        if l < last:
            cnx = meta[l + 1, 0]
            cny = meta[l + 1, 1]
            cnz = meta[l + 1, 2]
            co = meta[l + 1, 3]
            cn = cnx * cny * cnz
            for base in range(0, cn, bd):
                c = base + lane
                ok = c < cn
                v = float(0.0)
                if ok:
                    ck = c % cnz
                    cj = (c / cnz) % cny
                    ci = c / (cny * cnz)
                    if int(diag[co + c]) != 0:
                        v = restricted_residual(diag, B, X, o, nx, ny, nz, ci, cj, ck)
                wp.tile_scatter_masked(B, co + c, v, ok)
    # up: prolongation + black half-sweep, then red, (black, red) x (sweeps - 1)
    for u in range(last):
        l = last - 1 - u
        nx = meta[l, 0]
        ny = meta[l, 1]
        nz = meta[l, 2]
        o = meta[l, 3]
        cnx = meta[l + 1, 0]
        cny = meta[l + 1, 1]
        cnz = meta[l + 1, 2]
        co = meta[l + 1, 3]
        half = (nz + 1) // 2
        m = nx * ny * half
        for h in range(2 * sweeps):
            color = 1 - (h & 1)
            prolong = int(h == 0)
            for base in range(0, m, bd):
                c, v, ok = block_sweep_cell(base + lane, m, half, nx, ny, nz, color, o, diag, B, X, prolong,
                                            co, cnx, cny, cnz)
                wp.tile_scatter_masked(X, c, v, ok)
    for base in range(0, n0, bd):
        c = base + lane
        if c < n0:
            x[o0 + c] = X[o0 + c]


def block_vcycle(levels: int, meta, sweeps: int, coarse_sweeps: int, diag, rhs, x):
    """The V-cycle of the ``levels`` pooled levels described by ``meta`` (see the kernel), one block."""
    bd = BLOCK_DIM if cooperative(x.device) else 1
    wp.launch_tiled(block_vcycle_kernel, dim=[1], inputs=[int(levels), meta, int(sweeps), int(coarse_sweeps), diag],
                    outputs=[rhs, x], block_dim=bd, device=x.device)
