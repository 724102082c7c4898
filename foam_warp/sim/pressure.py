"""Pressure projection: matrix-free Poisson solve with preconditioned CG, then u -= grad p.

``PressureSolver.project`` makes the FLUID cells' face velocities divergence free: it solves
A p = -div u (``foam_warp.kernels.pressure``: free surface p = 0 in AIR cells, Neumann at SOLID
faces and domain walls) with a fused preconditioned CG (``cg.FusedCG``), preconditioned by
Jacobi (the inverse diagonal) or by one geometric multigrid V-cycle (``MultigridPreconditioner``,
after McAdams, Sifakis & Teran 2010), and subtracts the pressure gradient. Pressure is in units of
velocity * dx (dt / rho and dx folded in). Everything is allocated at construction; on CUDA a
projection is one graph: captured into the caller's graph when one is being captured, else into
a graph of its own, kept for the last set of input arrays. Iterations, relative residual and
convergence of every solve are recorded on the device and read back by ``read_stats``.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import warp as wp

from foam_warp.kernels import mg_block
from foam_warp.kernels import multigrid as mgk
from foam_warp.kernels import pcg
from foam_warp.kernels import pressure as pk

from .cg import FusedCG

PRECONDITIONERS = ("jacobi", "mg")


@dataclass
class MultigridLevel:
    """One level of the multigrid hierarchy, flat arrays of ``shape`` cells.

    level_type: AIR/FLUID/SOLID (uint8); level_diag: active-cell diagonal of A (uint8, 0 inactive);
    level_rows: 1 per (i, j) row holding an active cell (uint8, nx * ny; ``pressure.active_rows``);
    level_rhs, level_x: right-hand side and correction (units of velocity).
    Level 0 borrows its type/diag/rows from the solver and its rhs/x from the CG's vectors.
    """

    shape: tuple[int, int, int]
    level_type: wp.array
    level_diag: wp.array
    level_rows: wp.array
    level_rhs: wp.array | None
    level_x: wp.array | None


# Multigrid defaults: red-black Gauss-Seidel sweeps per level and direction, sweeps each way on the
# coarsest level, and the largest cells-per-axis count at which coarsening stops.
MG_SMOOTH_SWEEPS = 2
MG_COARSE_SWEEPS = 2
MG_COARSEST_SIZE = 4


def coarse_shape(shape):
    """Cells per axis of the next coarser level: ceil(n / 2)."""
    return tuple((n + 1) // 2 for n in shape)


class MultigridPreconditioner:
    """Symmetric geometric multigrid V-cycle z = M r for the CG (McAdams et al. 2010).

    Levels halve every axis (ceil) until the coarsest has at most ``coarsest_size`` cells per
    axis. Each level smooths with ``smooth_sweeps`` red-black Gauss-Seidel sweeps in the order
    red, black on the way down and black, red on the way up, so the post-smoother is the adjoint
    of the pre-smoother; the coarsest level runs ``coarse_sweeps`` forward then as many backward
    sweeps. With zero initial guesses on every level and R = P^T / 2 this makes M symmetric
    positive definite on the active cells, as CG requires. ``rebuild`` coarsens the cell types
    of level 0 down the hierarchy (device kernels only) and must run whenever they change.

    A level costs 4 * smooth_sweeps launches (``kernels/multigrid.py``): the first sweep in one
    launch, residual and restriction in one, prolongation with the first up half-sweep in one.
    With ``block_levels`` the coarse levels that fit ``mg_block.BLOCK_CELLS`` cells together
    (never level 0) run as one launch of one thread block (``kernels/mg_block.py``); their arrays
    are views into pooled arrays that kernel takes. ``first_block_level`` is the first of them
    (the level count when none is).
    """

    def __init__(self, shape, level0_type, level0_diag, level0_rows, device, smooth_sweeps: int = 2,
                 coarse_sweeps: int = 2, coarsest_size: int = 4, block_levels: bool = True):
        self.device = wp.get_device(device)
        if int(smooth_sweeps) < 1 or int(coarse_sweeps) < 1:
            raise ValueError(f"multigrid needs at least one sweep per level and on the coarsest level, got "
                             f"smooth_sweeps={smooth_sweeps}, coarse_sweeps={coarse_sweeps}")
        self.smooth_sweeps = int(smooth_sweeps)
        self.coarse_sweeps = int(coarse_sweeps)
        shapes = [tuple(shape)]
        while max(shapes[-1]) > coarsest_size:
            shapes.append(coarse_shape(shapes[-1]))
        sizes = [int(np.prod(sh)) for sh in shapes]
        # The coarse levels that fit one block's shared memory together run as one launch
        # (kernels/mg_block.py); level 0 never does, its last half-sweep carries the CG's r.z.
        first_block = len(shapes)
        if block_levels:
            while first_block > 1 and sum(sizes[first_block - 1:]) <= mg_block.BLOCK_CELLS:
                first_block -= 1
        self.first_block_level = first_block
        pool = sum(sizes[first_block:])
        pools = [wp.zeros(pool, dtype=t, device=self.device) for t in (wp.uint8, wp.uint8, float, float)]
        self._pools = pools
        meta = []
        self.levels = [MultigridLevel(shapes[0], level0_type, level0_diag, level0_rows, None, None)]
        offset = 0
        for l in range(1, len(shapes)):
            m = sizes[l]
            if l >= first_block:
                arrays = [p[offset: offset + m] for p in pools]
                meta.append([*shapes[l], offset])
                offset += m
            else:
                arrays = [wp.zeros(m, dtype=t, device=self.device) for t in (wp.uint8, wp.uint8, float, float)]
            rows = wp.zeros(shapes[l][0] * shapes[l][1], dtype=wp.uint8, device=self.device)
            self.levels.append(MultigridLevel(shapes[l], arrays[0], arrays[1], rows, arrays[2], arrays[3]))
        self._block_meta = wp.array(np.asarray(meta, np.int32).reshape(-1, 4), dtype=int, device=self.device)
        # where a lone V-cycle (no CG around it) adds its r.z
        self._dots = wp.zeros((1, 3, pcg.reduction_slots(self.device)), dtype=float, device=self.device)
        self._state = wp.zeros(2, dtype=wp.int32, device=self.device)

    @property
    def level_shapes(self):
        return [lv.shape for lv in self.levels]

    def rebuild(self):
        """Coarse cell types and diagonals from level 0's (which the caller has just written), and
        the coarse corrections zeroed, which ``vcycle(..., zeroed=True)`` relies on."""
        for l, (fine, coarse) in enumerate(zip(self.levels[:-1], self.levels[1:]), start=1):
            mgk.coarsen_cell_type(fine.shape, fine.level_type, coarse.shape, coarse.level_type)
            pk.level_diag(coarse.shape, coarse.level_type, coarse.level_diag)
            if l < self.first_block_level:  # the block V-cycle writes all of its levels' cells
                pk.active_rows(coarse.shape, coarse.level_diag, coarse.level_rows)
                coarse.level_x.zero_()

    def vcycle(self, r, z, state=None, dots=None, zeroed: bool = False):
        """z = M r: one V-cycle from a zero guess on every level, and r . z recorded in
        dots[state[0], RZ] (into a scratch record when ``state`` and ``dots`` are None).

        r must be 0 at inactive cells. Without ``zeroed``, z may hold anything before and is
        written everywhere (0 at inactive cells). With it, z and the coarse corrections must
        already be 0 at the inactive cells (z since the cell types last changed, the coarse levels
        since ``rebuild``), and only active cells are written: the CG's case."""
        if state is None:
            state, dots = self._state, self._dots
        write_inactive = not zeroed
        levels = self.levels
        rhs = [r] + [lv.level_rhs for lv in levels[1:]]
        x = [z] + [lv.level_x for lv in levels[1:]]
        last = len(levels) - 1
        # half-sweeps after the fused first sweep (down) and the fused prolongation + black (up)
        down = [0, 1] * (self.smooth_sweeps - 1)
        up = [0] + [1, 0] * (self.smooth_sweeps - 1)
        # levels smoothed launch by launch down to the block-resident ones (or to the coarsest)
        launched = min(self.first_block_level, last)
        for l in range(launched):
            lv, nxt = levels[l], levels[l + 1]
            mgk.smooth_first(lv.shape, lv.level_rows, lv.level_diag, rhs[l], x[l], write_inactive)
            for color in down:
                mgk.smooth(lv.shape, color, lv.level_rows, lv.level_diag, rhs[l], x[l])
            mgk.residual_restrict(lv.shape, lv.level_diag, rhs[l], x[l], nxt.shape, nxt.level_diag, rhs[l + 1])
        if self.first_block_level <= last:
            _, diag_pool, rhs_pool, x_pool = self._pools
            mg_block.block_vcycle(last - self.first_block_level + 1, self._block_meta, self.smooth_sweeps,
                                  self.coarse_sweeps, diag_pool, rhs_pool, x_pool)
        else:
            coarsest = levels[last]
            mgk.smooth_first(coarsest.shape, coarsest.level_rows, coarsest.level_diag, rhs[last], x[last],
                             write_inactive)
            half = [0, 1] * (self.coarse_sweeps - 1) + [1, 0] * self.coarse_sweeps
            self._smooth_sequence(coarsest, rhs[last], x[last], half, last == 0, state, dots)
        for l in range(launched - 1, -1, -1):
            lv, nxt = levels[l], levels[l + 1]
            mgk.prolong_smooth(nxt.shape, nxt.level_diag, x[l + 1], lv.shape, lv.level_rows, lv.level_diag, rhs[l],
                               x[l])
            self._smooth_sequence(lv, rhs[l], x[l], up, l == 0, state, dots)

    @staticmethod
    def _smooth_sequence(lv, rhs, x, colors, finest: bool, state, dots):
        """Half-sweeps of ``colors``; on the finest level the last one also sums r . z."""
        for h, color in enumerate(colors):
            if finest and h == len(colors) - 1:
                mgk.smooth_dot(lv.shape, color, lv.level_rows, lv.level_diag, rhs, x, state, pcg.RZ, dots)
            else:
                mgk.smooth(lv.shape, color, lv.level_rows, lv.level_diag, rhs, x)


class PressureSolver:
    """Projects MAC face velocities onto divergence-free fields (docs/design.md#stages).

    ``config`` is any object with ``preconditioner`` ("jacobi" | "mg"), ``tolerance`` (relative
    residual |b - A p| / |b| at which CG stops) and ``max_iterations``
    (the scene's ``PressureConfig``). Arrays:

    - pressure: wp.array3d[float], grid.shape, the last solution (velocity * dx; 0 outside FLUID);
    - stats_*: device-side record of the solves since the last ``read_stats``.
    """

    stats_capacity = 1024

    def __init__(self, grid, config, device, smooth_sweeps: int | None = None, coarse_sweeps: int | None = None,
                 coarsest_size: int | None = None, block_levels: bool = True, use_graphs: bool = True):
        self.device = wp.get_device(device)
        self.shape = tuple(int(n) for n in grid.shape)
        self.preconditioner = str(config.preconditioner)
        if self.preconditioner not in PRECONDITIONERS:
            raise ValueError(f"pressure.preconditioner must be one of {PRECONDITIONERS}, got {self.preconditioner!r}")
        self.tolerance = float(config.tolerance)
        self.max_iterations = int(config.max_iterations)
        n = int(np.prod(self.shape))
        self.cell_count = n
        d = self.device

        self._p = wp.zeros(n, dtype=float, device=d)
        self.pressure = self._p.reshape(self.shape)
        self._rhs = wp.zeros(n, dtype=float, device=d)
        self.level_type = wp.zeros(n, dtype=wp.uint8, device=d)
        self.level_diag = wp.zeros(n, dtype=wp.uint8, device=d)
        self.level_rows = wp.zeros(self.shape[0] * self.shape[1], dtype=wp.uint8, device=d)

        self.stats_count = wp.zeros(1, dtype=int, device=d)
        self.stats_missed = wp.zeros(1, dtype=int, device=d)
        self.stats_iterations = wp.zeros(self.stats_capacity, dtype=int, device=d)
        self.stats_residual = wp.zeros(self.stats_capacity, dtype=float, device=d)
        self.stats_converged = wp.zeros(self.stats_capacity, dtype=int, device=d)

        if self.preconditioner == "mg":
            self.multigrid = MultigridPreconditioner(
                self.shape, self.level_type, self.level_diag, self.level_rows, d,
                smooth_sweeps=MG_SMOOTH_SWEEPS if smooth_sweeps is None else smooth_sweeps,
                coarse_sweeps=MG_COARSE_SWEEPS if coarse_sweeps is None else coarse_sweeps,
                coarsest_size=MG_COARSEST_SIZE if coarsest_size is None else coarsest_size,
                block_levels=block_levels)
            precondition = self._vcycle
        else:
            self.multigrid = None
            precondition = self._jacobi

        # The device-side convergence loop (a conditional graph node) keeps the solve capturable on
        # CUDA; without it, on the CPU, or with use_graphs=False (kernel-by-kernel profiling), the
        # CG reads its condition on the host every iteration.
        self.device_loop = d.is_cuda and use_graphs and wp.is_conditional_graph_supported()
        self._cg = FusedCG(self.shape, self.level_rows, self.level_diag, self._rhs, self._p, precondition,
                           self.tolerance, self.max_iterations, self.device_loop)
        self._graph = None
        self._graph_key = None

    def _vcycle(self, r, z, state, dots):
        self.multigrid.vcycle(r, z, state, dots, zeroed=True)

    def _jacobi(self, r, z, state, dots):
        pcg.jacobi_dot(self.shape, self.level_rows, self.level_diag, r, state, z, dots)

    def project(self, cell_type, face_u, face_v, face_w) -> None:
        """Solves A p = -div u on FLUID cells and subtracts grad p from the faces (in place).

        Graph-capturable on CUDA; when called outside a capture there, the projection runs as a
        graph of its own, captured again only when the arrays change.
        """
        d = self.device
        if d.is_cuda and self.device_loop and not d.is_capturing:
            key = (cell_type.ptr, face_u.ptr, face_v.ptr, face_w.ptr)
            if self._graph_key != key:
                with wp.ScopedCapture(device=d) as capture:
                    self._project(cell_type, face_u, face_v, face_w)
                self._graph, self._graph_key = capture.graph, key
            wp.capture_launch(self._graph)
        else:
            self._project(cell_type, face_u, face_v, face_w)

    def _project(self, cell_type, face_u, face_v, face_w):
        self.assemble(cell_type, face_u, face_v, face_w)
        self.solve()
        pk.subtract_gradient(cell_type, self.pressure, face_u, face_v, face_w)

    def assemble(self, cell_type, face_u, face_v, face_w):
        """Active cells and diagonal of A from ``cell_type`` (and the multigrid levels), rhs = -div u, p = 0."""
        pk.cell_type_to_level(cell_type, self.level_type)
        pk.level_diag(self.shape, self.level_type, self.level_diag)
        pk.active_rows(self.shape, self.level_diag, self.level_rows)
        if self.multigrid is not None:
            self.multigrid.rebuild()
        pk.divergence_rhs(self.shape, face_u, face_v, face_w, self.level_diag, self._rhs, self._p)

    def solve(self):
        """Runs CG on the assembled system into ``pressure`` and records the solve's statistics."""
        cg = self._cg
        cg.run()
        pcg.record_solve(cg.state, cg.dots, cg.tol_sq, self.tolerance, self.stats_count, self.stats_missed,
                        self.stats_iterations, self.stats_residual, self.stats_converged)

    def read_stats(self) -> list[dict]:
        """Host readback (a synchronisation point, once per frame) of the solves since the last call.

        Returns one ``{"iterations", "residual" (relative), "converged"}`` per solve and resets the
        record. Warns (``RuntimeWarning``) when a solve missed its tolerance within
        ``max_iterations``, or when more solves ran than the record holds.
        """
        count = int(self.stats_count.numpy()[0])
        missed = int(self.stats_missed.numpy()[0])
        kept = min(count, self.stats_capacity)
        return self.stats_from_host(count, missed, self.stats_iterations.numpy()[:kept],
                                    self.stats_residual.numpy()[:kept], self.stats_converged.numpy()[:kept])

    def stats_from_host(self, count: int, missed: int, iters, res, conv) -> list[dict]:
        """``read_stats`` from values the caller read back itself (``stats_count``, ``stats_missed``
        and the first ``min(count, stats_capacity)`` entries of the record arrays, e.g. in one
        gathered copy): same result and warnings, and the device record is reset."""
        kept = min(count, self.stats_capacity)
        self.stats_count.zero_()
        self.stats_missed.zero_()
        stats = [{"iterations": int(iters[s]), "residual": float(res[s]), "converged": bool(conv[s])}
                 for s in range(kept)]
        if count > kept:
            warnings.warn(f"pressure: {count} solves since the last readback, only the first {kept} kept "
                          f"({missed} missed the tolerance in all)", RuntimeWarning, stacklevel=2)
        if missed:
            worst = max((s["residual"] for s in stats if not s["converged"]), default=float("nan"))
            warnings.warn(f"pressure: {missed} of {count} solves missed tolerance {self.tolerance:g} within "
                          f"{self.max_iterations} iterations ({self.preconditioner}; worst relative residual "
                          f"{worst:.3g})", RuntimeWarning, stacklevel=2)
        return stats
