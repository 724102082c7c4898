"""Fused preconditioned conjugate gradient kernels for the pressure system of ``pressure.py``.

The same iteration as ``warp.optim.linear.cg`` (x0 = 0, r = b, z = M r, p = z; then
q = A p, alpha = r.z / p.q, x += alpha p, r -= alpha q, z = M r, beta = r.z_new / r.z_old,
p = z + beta p, stopping when |r|^2 <= (tol |b|)^2 or after ``maxiter`` iterations), with every
dot product fused into the kernel that produces its operands: one launch for p, one for q = A p
with p.q, one for x and r with r.r, one for z = M r with r.z (``jacobi_dot`` here, or the
multigrid V-cycle's last half-sweep, ``multigrid.smooth_dot``) and a one-thread check.

Scalars stay on the device. ``dots`` (maxiter + 1, 3, ``reduction_slots``) holds per iteration
slot s the dot products r.z (column ``RZ``), p.q (``PQ``) and r.r (``RR``) of iterate s as one
partial sum per block, zeroed once per solve, so no kernel resets an accumulator; ``state`` is
[iteration, condition] (int32), the condition feeding ``wp.capture_while``. Reductions
(``multigrid.reduction_launch``) loop each thread over a strided share of the cells and sum each
block's values with ``wp.tile_sum`` into the block's slot; a reader adds the slots in a fixed
order (``dot_total``). No float atomics: a solve gives the same bits run after run, on CUDA as on
the CPU (where one thread sums in cell order).

Every vector is 0 at inactive cells (``diag`` 0) and the kernels only write active cells, so the
operator sums neighbours without reading their ``diag``.
"""
import warp as wp

from .multigrid import zeroed_neighbour_sum
from .reduce import REDUCTION_BLOCKS, reduction_launch, reduction_slots

wp.set_module_options({"enable_backward": False})

RZ = 0
PQ = 1
RR = 2
_BLOCKS = wp.constant(REDUCTION_BLOCKS)


@wp.func
def dot_total(dots: wp.array3d[float], slot: int, column: int):
    """The dot product recorded in dots[slot, column]: its blocks' partial sums added in a fixed
    order (cooperative: every thread of the block must call it). Slots past the array's last axis
    (``reduction_slots`` long) read as 0."""
    return wp.tile_sum(wp.tile_load(dots, shape=(1, 1, _BLOCKS), offset=(slot, column, 0)))[0]


@wp.kernel
def init_kernel(n: int, blocks: int, r: wp.array[float], p: wp.array[float], q: wp.array[float],
                dots: wp.array3d[float]):
    block, lane = wp.tid()
    v = float(0.0)
    for c in range(block * wp.block_dim() + lane, n, blocks * wp.block_dim()):
        b = r[c]
        p[c] = 0.0
        q[c] = 0.0
        v += b * b
    s = wp.tile_sum(wp.tile(v))
    if lane == 0:
        dots[0, RR, block] = s[0]


@wp.kernel
def start_kernel(tolerance: float, maxiter: int, dots: wp.array3d[float], tol_sq: wp.array[float],
                 state: wp.array[int]):
    _block, lane = wp.tid()
    bb = dot_total(dots, 0, RR)
    a = tolerance * wp.sqrt(bb)
    if lane == 0:
        tol_sq[0] = a * a
        state[0] = 0
        state[1] = wp.where(maxiter > 0 and bb > a * a, 1, 0)


@wp.kernel
def direction_kernel(n: int, nz: int, blocks: int, rows: wp.array[wp.uint8], diag: wp.array[wp.uint8],
                     z: wp.array[float], state: wp.array[int], dots: wp.array3d[float], p: wp.array[float]):
    block, lane = wp.tid()
    it = state[0]
    rz = dot_total(dots, it, RZ)
    old = dot_total(dots, wp.max(it - 1, 0), RZ)
    beta = float(0.0)
    if it > 0 and old != 0.0:
        beta = rz / old
    for c in range(block * wp.block_dim() + lane, n, blocks * wp.block_dim()):
        if rows[c / nz] != wp.uint8(0) and diag[c] != wp.uint8(0):
            p[c] = z[c] + beta * p[c]


@wp.kernel
def operator_dot_kernel(nx: int, ny: int, nz: int, blocks: int, rows: wp.array[wp.uint8], diag: wp.array[wp.uint8],
                        p: wp.array[float], state: wp.array[int], q: wp.array[float], dots: wp.array3d[float]):
    block, lane = wp.tid()
    v = float(0.0)
    for c in range(block * wp.block_dim() + lane, nx * ny * nz, blocks * wp.block_dim()):
        d = int(0)
        if rows[c / nz] != wp.uint8(0):
            d = int(diag[c])
        if d != 0:
            k = c % nz
            j = (c / nz) % ny
            i = c / (ny * nz)
            pc = p[c]
            qc = float(d) * pc - zeroed_neighbour_sum(p, c, i, j, k, nx, ny, nz)
            q[c] = qc
            v += pc * qc
    s = wp.tile_sum(wp.tile(v))
    if lane == 0:
        dots[state[0], PQ, block] = s[0]


@wp.kernel
def update_dot_kernel(n: int, nz: int, blocks: int, rows: wp.array[wp.uint8], diag: wp.array[wp.uint8],
                      p: wp.array[float], q: wp.array[float], state: wp.array[int], x: wp.array[float],
                      r: wp.array[float], dots: wp.array3d[float]):
    block, lane = wp.tid()
    it = state[0]
    pq = dot_total(dots, it, PQ)
    rz = dot_total(dots, it, RZ)
    alpha = float(0.0)
    if pq != 0.0:
        alpha = rz / pq
    v = float(0.0)
    for c in range(block * wp.block_dim() + lane, n, blocks * wp.block_dim()):
        if rows[c / nz] != wp.uint8(0) and diag[c] != wp.uint8(0):
            x[c] = x[c] + alpha * p[c]
            rc = r[c] - alpha * q[c]
            r[c] = rc
            v += rc * rc
    s = wp.tile_sum(wp.tile(v))
    if lane == 0:
        dots[it + 1, RR, block] = s[0]


@wp.kernel
def check_kernel(maxiter: int, dots: wp.array3d[float], tol_sq: wp.array[float], state: wp.array[int]):
    _block, lane = wp.tid()
    it = state[0] + 1
    rr = dot_total(dots, it, RR)
    if lane == 0:
        state[0] = it
        state[1] = wp.where(it < maxiter and rr > tol_sq[0], 1, 0)


@wp.kernel
def jacobi_dot_kernel(n: int, nz: int, blocks: int, rows: wp.array[wp.uint8], diag: wp.array[wp.uint8],
                      r: wp.array[float], state: wp.array[int], z: wp.array[float], dots: wp.array3d[float]):
    block, lane = wp.tid()
    v = float(0.0)
    for c in range(block * wp.block_dim() + lane, n, blocks * wp.block_dim()):
        if rows[c / nz] == wp.uint8(0):
            continue
        d = int(diag[c])
        zc = float(0.0)
        if d != 0:
            rc = r[c]
            zc = rc / float(d)
            v += rc * zc
        z[c] = zc
    s = wp.tile_sum(wp.tile(v))
    if lane == 0:
        dots[state[0], RZ, block] = s[0]


def init(r, p, q, dots):
    """p = q = 0 and dots[0, RR] += b . b for r = b (dots must be zeroed before)."""
    n = int(r.shape[0])
    blocks, bd = reduction_launch(n, r.device)
    wp.launch_tiled(init_kernel, dim=[blocks], inputs=[n, blocks, r, p, q], outputs=[dots], block_dim=bd,
                    device=r.device)


def _one_block(kernel, inputs, outputs, device):
    wp.launch_tiled(kernel, dim=[1], inputs=inputs, outputs=outputs, block_dim=reduction_launch(1, device)[1],
                    device=device)


def start(tolerance: float, maxiter: int, dots, tol_sq, state):
    """tol_sq = (tolerance |b|)^2, iteration 0, condition |b|^2 > tol_sq (and maxiter > 0)."""
    _one_block(start_kernel, [float(tolerance), int(maxiter), dots], [tol_sq, state], state.device)


def direction(shape, rows, diag, z, state, dots, p):
    """p = z + beta p on active cells, beta = r.z / r.z of the previous iterate (0 at iteration 0).
    ``rows``: ``pressure.active_rows`` (rows without an active cell are skipped unread)."""
    n = int(p.shape[0])
    blocks, bd = reduction_launch(n, p.device)
    wp.launch_tiled(direction_kernel, dim=[blocks], inputs=[n, int(shape[2]), blocks, rows, diag, z, state, dots],
                    outputs=[p], block_dim=bd, device=p.device)


def operator_dot(shape, rows, diag, p, state, q, dots):
    """q = A p on active cells and p . q recorded in dots[state[0], PQ]."""
    nx, ny, nz = shape
    blocks, bd = reduction_launch(nx * ny * nz, q.device)
    wp.launch_tiled(operator_dot_kernel, dim=[blocks], inputs=[nx, ny, nz, blocks, rows, diag, p, state],
                    outputs=[q, dots], block_dim=bd, device=q.device)


def update_dot(shape, rows, diag, p, q, state, x, r, dots):
    """alpha = r.z / p.q; x += alpha p, r -= alpha q on active cells; r . r recorded in
    dots[state[0] + 1, RR]."""
    n = int(r.shape[0])
    blocks, bd = reduction_launch(n, r.device)
    wp.launch_tiled(update_dot_kernel, dim=[blocks], inputs=[n, int(shape[2]), blocks, rows, diag, p, q, state],
                    outputs=[x, r, dots], block_dim=bd, device=r.device)


def check(maxiter: int, dots, tol_sq, state):
    """Next iteration; condition = iteration < maxiter and r.r > tol_sq."""
    _one_block(check_kernel, [int(maxiter), dots, tol_sq], [state], state.device)


def jacobi_dot(shape, rows, diag, r, state, z, dots):
    """z = D^-1 r on the active rows (0 at their inactive cells; z must be 0 in the other rows) and
    r . z recorded in dots[state[0], RZ]."""
    n = int(r.shape[0])
    blocks, bd = reduction_launch(n, r.device)
    wp.launch_tiled(jacobi_dot_kernel, dim=[blocks], inputs=[n, int(shape[2]), blocks, rows, diag, r, state],
                    outputs=[z, dots], block_dim=bd, device=r.device)


@wp.kernel
def record_solve_kernel(
    state: wp.array[wp.int32],
    dots: wp.array3d[float],
    tol_sq: wp.array[float],
    tolerance: float,
    stats_count: wp.array[int],
    stats_missed: wp.array[int],
    stats_iterations: wp.array[int],
    stats_residual: wp.array[float],
    stats_converged: wp.array[int],
):
    _block, lane = wp.tid()
    it = state[0]
    r_norm_sq = dot_total(dots, it, RR)  # r.r of the last iterate
    if lane != 0:
        return
    slot = wp.atomic_add(stats_count, 0, 1)
    converged = 1
    if r_norm_sq > tol_sq[0]:
        converged = 0
        wp.atomic_add(stats_missed, 0, 1)
    if slot >= 0 and slot < stats_iterations.shape[0]:
        rel = 0.0
        if tol_sq[0] > 0.0:
            # tol_sq = (tolerance * |b|)^2; for b = 0 the residual is 0 as well
            rel = tolerance * wp.sqrt(r_norm_sq / tol_sq[0])
        stats_iterations[slot] = it
        stats_residual[slot] = rel
        stats_converged[slot] = converged


def record_solve(state, dots, tol_sq, tolerance, stats_count, stats_missed, stats_iterations, stats_residual,
                 stats_converged):
    """Appends one CG solve (iterations state[0], relative residual |r| / |b| from its
    dot-product record, converged) to the device-side statistics."""
    _one_block(record_solve_kernel, [state, dots, tol_sq, float(tolerance)],
               [stats_count, stats_missed, stats_iterations, stats_residual, stats_converged], stats_count.device)
