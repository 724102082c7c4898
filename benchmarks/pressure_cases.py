"""Pressure benchmark cases: the dam-break projection with jacobi and mg, and the same system for peers.

``bench_pressure`` times ``PressureSolver.project`` on a dam-break layout (benchmarks/README.md#yardsticks:
water x < 0.4, y < 0.6 of a cube, full depth, AIR above and beside it, domain walls all round)
whose faces hold one step of gravity plus P2G-like noise. ``assemble_scipy`` builds the identical
matrix and right-hand side as ``scipy.sparse`` CSR on the active cells, so the harness can solve
it with ``scipy.sparse.linalg.cg``, pyamg or ``cupyx`` at the same tolerance and compare answers.

    python -m benchmarks.pressure_cases --device cpu --res 64
"""
from __future__ import annotations

import argparse
import json
from types import SimpleNamespace

import numpy as np
import warp as wp

from benchmarks.timing import measure

AIR, FLUID, SOLID = 0, 1, 2


def dam_break_case(res: int, seed: int = 0, dt: float = 0.006, noise: float = 0.05):
    """Cell types (res^3, int32) and face velocities (m/s, float32) of a dam break one step in.

    Faces of FLUID cells carry v = -9.81 dt plus Gaussian noise of ``noise`` m/s on every
    component (the noise of a particle-to-grid transfer); domain-wall faces are 0.
    """
    shape = (res, res, res)
    cell_type = np.full(shape, AIR, np.int32)
    cell_type[: max(1, int(0.4 * res)), : max(1, int(0.6 * res)), :] = FLUID
    rng = np.random.default_rng(seed)
    fluid = cell_type == FLUID
    faces = []
    for axis in range(3):
        fshape = list(shape)
        fshape[axis] += 1
        touch = np.zeros(fshape, bool)
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[axis] = slice(0, res)
        hi[axis] = slice(1, res + 1)
        touch[tuple(lo)] |= fluid
        touch[tuple(hi)] |= fluid
        f = noise * rng.standard_normal(fshape).astype(np.float32)
        if axis == 1:
            f += np.float32(-9.81 * dt)
        f[~touch] = 0.0
        wall = [slice(None)] * 3
        wall[axis] = [0, res]
        f[tuple(wall)] = 0.0
        faces.append(f.astype(np.float32))
    return cell_type, faces[0], faces[1], faces[2]


def assemble_scipy(cell_type, face_u=None, face_v=None, face_w=None):
    """The pressure system of ``foam_warp.kernels.pressure`` as ``scipy.sparse``, on the active cells.

    Returns ``(A, b, cells)``: A (CSR, float64, SPD on every region that touches AIR), b = -div u
    (None without faces) and the flat indices ``(i * ny + j) * nz + k`` of the active cells, so that
    ``pressure.numpy().ravel()[cells]`` is the solution of A p = b. Active cells are FLUID cells
    with at least one non-solid neighbour inside the domain.
    """
    import scipy.sparse as sp

    cell_type = np.asarray(cell_type)
    shape = cell_type.shape
    n = cell_type.size
    open_ = np.pad(cell_type != SOLID, 1, constant_values=False)
    flat = np.arange(n).reshape(shape)
    diag = np.zeros(shape, np.int64)
    centre = tuple(slice(1, s + 1) for s in shape)
    shifts = []
    for axis in range(3):
        for step in (-1, 1):
            sl = list(centre)
            sl[axis] = slice(1 + step, shape[axis] + 1 + step)
            shifts.append((axis, step, open_[tuple(sl)]))
            diag += open_[tuple(sl)]
    active = (cell_type == FLUID) & (diag > 0)
    rows = [flat[active]]
    cols = [flat[active]]
    vals = [diag[active].astype(np.float64)]
    for axis, step, _ in shifts:
        nb = np.roll(flat, -step, axis=axis)
        nb_active = np.roll(active, -step, axis=axis)
        inside = np.ones(shape, bool)
        edge = [slice(None)] * 3
        edge[axis] = -1 if step == 1 else 0
        inside[tuple(edge)] = False
        m = active & nb_active & inside
        rows.append(flat[m])
        cols.append(nb[m])
        vals.append(-np.ones(int(m.sum())))
    full = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))
    cells = flat[active]
    A = full[cells][:, cells].tocsr()
    b = None
    if face_u is not None:
        div = (np.diff(face_u, axis=0) + np.diff(face_v, axis=1) + np.diff(face_w, axis=2)).astype(np.float64)
        b = -div.ravel()[cells]
    return A, b, cells


def projection_case(device, res: int, preconditioner: str, tolerance: float = 1e-5, max_iterations: int = 1000,
                    seed: int = 0, **solver_options):
    """The res^3 dam break (``dam_break_case``) on ``device`` with a ``PressureSolver``:
    ``(solver, cell_type, source faces, work faces, run)``; ``run()`` restores the work faces
    from the source (three device copies) and projects them."""
    from foam_warp.sim.grid import Grid
    from foam_warp.sim.pressure import PressureSolver

    cell_type, fu, fv, fw = dam_break_case(res, seed=seed)
    grid = Grid((0.0, 0.0, 0.0), 1.0 / res, cell_type.shape)
    config = SimpleNamespace(preconditioner=preconditioner, tolerance=tolerance, max_iterations=max_iterations)
    solver = PressureSolver(grid, config, device, **solver_options)
    ct = wp.array(cell_type, dtype=wp.int32, device=device)
    src = [wp.array(f, dtype=float, device=device) for f in (fu, fv, fw)]
    faces = [wp.empty_like(f) for f in src]

    def run():
        for dst, s in zip(faces, src):
            wp.copy(dst, s)
        solver.project(ct, *faces)

    return solver, ct, src, faces, run


def bench_pressure(device, res: int, preconditioner: str, tolerance: float = 1e-5, max_iterations: int = 1000,
                   warmup: int = 2, repeat: int = 10, seed: int = 0, **solver_options) -> dict:
    """Times one projection of the res^3 dam break (``dam_break_case``) with ``PressureSolver``.

    ``solver_options`` go to ``PressureSolver`` (multigrid ``smooth_sweeps``, ``coarse_sweeps``,
    ``coarsest_size``).
    Each timed call restores the faces (three device copies) and projects. Returns
    median/min/max ms, the iterations, relative residual and convergence of the solve, the
    max |div u| left on FLUID cells relative to before, sizes, multigrid levels and the device.
    """
    from foam_warp.kernels import pressure as pk

    device = wp.get_device(device)
    solver, ct, src, faces, run = projection_case(device, res, preconditioner, tolerance, max_iterations, seed,
                                                  **solver_options)
    cell_type = ct.numpy()
    div = wp.zeros(cell_type.shape, dtype=float, device=device)
    pk.divergence(ct, *src, div)
    div0 = float(np.abs(div.numpy()).max())
    timing = measure(run, device=device, warmup=warmup, repeat=repeat)
    stats = solver.read_stats()
    pk.divergence(ct, *faces, div)
    div1 = float(np.abs(div.numpy()).max())
    last = stats[-1]
    return {
        "case": "pressure",
        "preconditioner": preconditioner,
        "res": res,
        "cells": int(cell_type.size),
        "fluid_cells": int((cell_type == FLUID).sum()),
        "tolerance": tolerance,
        **timing,
        "iterations": last["iterations"],
        "residual": last["residual"],
        "converged": all(s["converged"] for s in stats),
        "max_div_relative": div1 / div0 if div0 > 0 else 0.0,
        **solver_options,
        "levels": [list(s) for s in solver.multigrid.level_shapes] if solver.multigrid is not None else None,
        "device": device.name if device.is_cuda else "cpu",
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--res", type=int, nargs="+", default=[64])
    parser.add_argument("--preconditioner", nargs="+", default=["jacobi", "mg"])
    parser.add_argument("--tolerance", type=float, default=1e-5)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args(argv)
    wp.config.log_level = wp.LOG_WARNING
    wp.init()
    for res in args.res:
        for pc in args.preconditioner:
            print(json.dumps(bench_pressure(args.device, res, pc, args.tolerance, repeat=args.repeat)), flush=True)


if __name__ == "__main__":
    main()
