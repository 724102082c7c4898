"""The fused multigrid and CG kernels against NumPy references of the unfused steps they replace:
first sweep, half-sweep, residual + restriction, prolongation + half-sweep, half-sweep + dot,
the block-resident coarse V-cycle against the launch-per-pass one, and the fused CG's iterates."""
from types import SimpleNamespace

import numpy as np
import pytest
import warp as wp

from foam_warp.kernels import multigrid as mgk
from foam_warp.kernels import pcg
from foam_warp.kernels import pressure as pk
from foam_warp.sim.grid import Grid
from foam_warp.sim.pressure import MultigridPreconditioner, PressureSolver, coarse_shape
from tests.test_pressure import reference_system, tank_with_obstacle

AIR, FLUID, SOLID = 0, 1, 2


def level(ct, device):
    """(diag array, active-rows array, dense A, active mask) of cell types ``ct``."""
    A, active = reference_system(ct)
    level_type = wp.zeros(ct.size, dtype=wp.uint8, device=device)
    diag = wp.zeros(ct.size, dtype=wp.uint8, device=device)
    rows = wp.zeros(ct.shape[0] * ct.shape[1], dtype=wp.uint8, device=device)
    pk.cell_type_to_level(wp.array(ct, dtype=wp.int32, device=device), level_type)
    pk.level_diag(ct.shape, level_type, diag)
    pk.active_rows(ct.shape, diag, rows)
    np.testing.assert_array_equal(rows.numpy(), active.reshape(ct.shape).any(axis=2).ravel())
    return diag, rows, A, active


def colours(shape):
    i, j, k = np.unravel_index(np.arange(int(np.prod(shape))), shape)
    return (i + j + k) % 2


def np_half_sweep(A, active, rhs, x, colour, col):
    d = np.diag(A)
    off = A - np.diag(d)
    upd = np.where(active, (rhs - off @ x) / np.where(active, d, 1.0), 0.0)
    out = x.copy()
    m = active & (col == colour)
    out[m] = upd[m]
    return out


def random_types(shape, rng):
    ct = rng.choice([AIR, SOLID, FLUID, FLUID, FLUID, FLUID], size=shape).astype(np.int32)
    ct[0, 0, 0] = AIR
    ct[:, -2:, :] = AIR  # rows without an active cell, which the sweeps skip
    return ct


def np_prolong(cshape, cactive, xc, shape):
    """Trilinear P of the McAdams hierarchy (weights 3/4, 1/4 per axis), inactive coarse cells 0."""
    xc = np.where(cactive, xc, 0.0).reshape(cshape)
    out = np.zeros(shape)
    for idx in np.ndindex(shape):
        s = 0.0
        for a in np.ndindex(2, 2, 2):
            cc = [idx[t] // 2 if a[t] == 0 else idx[t] // 2 + 2 * (idx[t] & 1) - 1 for t in range(3)]
            w = np.prod([0.75 if a[t] == 0 else 0.25 for t in range(3)])
            if all(0 <= cc[t] < cshape[t] for t in range(3)):
                s += w * xc[tuple(cc)]
        out[idx] = s
    return out.ravel()


def test_first_sweep_is_red_then_black_from_zero(device):
    rng = np.random.default_rng(11)
    shape = (6, 5, 7)
    ct = random_types(shape, rng)
    diag, rows, A, active = level(ct, device)
    rhs = np.where(active, rng.standard_normal(ct.size), 0.0).astype(np.float32)
    x = wp.array(np.full(ct.size, np.nan, np.float32), device=device)  # anything before
    mgk.smooth_first(shape, rows, diag, wp.array(rhs, device=device), x)
    col = colours(shape)
    want = np_half_sweep(A, active, rhs, np.zeros(ct.size), 0, col)
    want = np_half_sweep(A, active, rhs, want, 1, col)
    np.testing.assert_allclose(x.numpy(), want, rtol=1e-5, atol=1e-6)
    assert np.all(x.numpy()[~active] == 0.0)
    # active cells only, on an x already 0 at the inactive ones: the same result
    x0 = np.where(active, np.nan, 0.0).astype(np.float32)
    x = wp.array(x0, device=device)
    mgk.smooth_first(shape, rows, diag, wp.array(rhs, device=device), x, write_inactive=False)
    np.testing.assert_allclose(x.numpy(), want, rtol=1e-5, atol=1e-6)


def test_residual_restrict_is_full_weighting_of_the_residual(device):
    rng = np.random.default_rng(12)
    shape = (7, 6, 5)
    ct = random_types(shape, rng)
    diag, rows, A, active = level(ct, device)
    rhs = np.where(active, rng.standard_normal(ct.size), 0.0).astype(np.float32)
    col = colours(shape)
    x = np_half_sweep(A, active, rhs, np.where(active, rng.standard_normal(ct.size), 0.0), 1, col).astype(np.float32)
    cshape = coarse_shape(shape)
    ctype = wp.zeros(int(np.prod(cshape)), dtype=wp.uint8, device=device)
    cdiag = wp.zeros_like(ctype)
    mgk.coarsen_cell_type(shape, wp.array(ct.astype(np.uint8).ravel(), device=device), cshape, ctype)
    pk.level_diag(cshape, ctype, cdiag)
    crhs = wp.array(np.full(ctype.shape[0], 7.0, np.float32), device=device)
    mgk.residual_restrict(shape, diag, wp.array(rhs, device=device), wp.array(x, device=device), cshape, cdiag, crhs)
    r = np.where(active, rhs - A @ x, 0.0)
    assert np.abs(r[col == 1]).max() < 1e-5  # black rows were just solved
    cactive = cdiag.numpy() > 0
    # restriction = P^T / 2, with P the trilinear prolongation
    P = np.stack([np_prolong(cshape, np.eye(len(cactive))[c] > 0, np.ones(len(cactive)), shape)
                  for c in range(len(cactive))], axis=1)
    want = 0.5 * P.T @ r
    got = crhs.numpy()
    np.testing.assert_allclose(got[cactive], want[cactive], rtol=1e-4, atol=1e-5)
    assert np.all(got[~cactive] == 7.0)  # inactive coarse cells are not written


def test_prolong_smooth_is_correction_then_black_half_sweep(device):
    rng = np.random.default_rng(13)
    shape = (8, 7, 6)
    ct = random_types(shape, rng)
    diag, rows, A, active = level(ct, device)
    cshape = coarse_shape(shape)
    ctype = wp.zeros(int(np.prod(cshape)), dtype=wp.uint8, device=device)
    cdiag = wp.zeros_like(ctype)
    mgk.coarsen_cell_type(shape, wp.array(ct.astype(np.uint8).ravel(), device=device), cshape, ctype)
    pk.level_diag(cshape, ctype, cdiag)
    cactive = cdiag.numpy() > 0
    xc = np.where(cactive, rng.standard_normal(len(cactive)), 0.0).astype(np.float32)
    rhs = np.where(active, rng.standard_normal(ct.size), 0.0).astype(np.float32)
    x0 = np.where(active, rng.standard_normal(ct.size), 0.0).astype(np.float32)
    x = wp.array(x0, device=device)
    mgk.prolong_smooth(cshape, cdiag, wp.array(xc, device=device), shape, rows, diag, wp.array(rhs, device=device),
                       x)
    col = colours(shape)
    corrected = x0 + np.where(active, np_prolong(cshape, cactive, xc, shape), 0.0)
    want = np_half_sweep(A, active, rhs, corrected, 1, col)
    got = x.numpy()
    black = col == 1
    np.testing.assert_allclose(got[black], want[black], rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(got[~black], x0[~black])  # red cells: left for the red half-sweep
    # ... which then gives the unfused result
    mgk.smooth(shape, 0, rows, diag, wp.array(rhs, device=device), x)
    np.testing.assert_allclose(x.numpy(), np_half_sweep(A, active, rhs, want, 0, col), rtol=1e-5, atol=1e-5)


def test_smooth_dot_sums_r_dot_z_into_its_slot(device):
    rng = np.random.default_rng(14)
    shape = (5, 6, 7)
    ct = random_types(shape, rng)
    diag, rows, A, active = level(ct, device)
    rhs = np.where(active, rng.standard_normal(ct.size), 0.0).astype(np.float32)
    x0 = np.where(active, rng.standard_normal(ct.size), 0.0).astype(np.float32)
    x = wp.array(x0, device=device)
    dots = wp.zeros((3, 3, pcg.reduction_slots(device)), dtype=float, device=device)
    state = wp.array([2, 0], dtype=wp.int32, device=device)
    mgk.smooth_dot(shape, 0, rows, diag, wp.array(rhs, device=device), x, state, pcg.RZ, dots)
    want = np_half_sweep(A, active, rhs, x0, 0, colours(shape))
    np.testing.assert_allclose(x.numpy(), want, rtol=1e-5, atol=1e-5)
    d = dots.numpy()
    assert d[2, pcg.RZ].sum() == pytest.approx(float(rhs @ want), rel=1e-5)
    d[2, pcg.RZ] = 0.0
    assert np.all(d == 0.0)


def test_block_vcycle_matches_the_launched_levels(device):
    rng = np.random.default_rng(15)
    shape = (21, 17, 12)
    ct = tank_with_obstacle(shape)
    ct[rng.random(shape) < 0.05] = SOLID
    level_type = wp.zeros(ct.size, dtype=wp.uint8, device=device)
    diag = wp.zeros(ct.size, dtype=wp.uint8, device=device)
    rows = wp.zeros(shape[0] * shape[1], dtype=wp.uint8, device=device)
    pk.cell_type_to_level(wp.array(ct, dtype=wp.int32, device=device), level_type)
    pk.level_diag(shape, level_type, diag)
    pk.active_rows(shape, diag, rows)
    active = diag.numpy() > 0
    r = wp.array(np.where(active, rng.standard_normal(ct.size), 0.0).astype(np.float32), device=device)
    out = {}
    for block in (True, False):
        mg = MultigridPreconditioner(shape, level_type, diag, rows, device, block_levels=block)
        mg.rebuild()
        z = wp.array(np.full(ct.size, np.nan, np.float32), device=device)
        mg.vcycle(r, z)
        out[block] = (z.numpy(), mg.first_block_level, len(mg.levels))
    assert out[True][1] == 1 and out[False][1] == out[False][2]  # 11x9x6 and below fit one block
    # the same per-cell functions; on CUDA the two modules may contract multiply-adds differently
    np.testing.assert_allclose(out[True][0], out[False][0], rtol=1e-5, atol=1e-6 * np.abs(out[False][0]).max())
    assert np.all(out[True][0][~active] == 0.0)


def random_faces(rng, shape):
    """Random float32 face values of the three staggered axes of a grid of ``shape`` cells."""
    return [rng.standard_normal((shape[0] + (a == 0), shape[1] + (a == 1), shape[2] + (a == 2))).astype(np.float32)
            for a in range(3)]


@pytest.mark.parametrize("preconditioner", ["jacobi", "mg"])
def test_fused_cg_follows_the_textbook_recurrence(device, preconditioner):
    """Iterations, final residual and solution of the fused CG against a float64 NumPy PCG with the
    same preconditioner (Jacobi exactly; mg through the solver's own V-cycle)."""
    rng = np.random.default_rng(16)
    shape = (10, 9, 8)
    ct = tank_with_obstacle(shape)
    faces = random_faces(rng, shape)
    config = SimpleNamespace(preconditioner=preconditioner, tolerance=1e-5, max_iterations=200)
    solver = PressureSolver(Grid((0.0, 0.0, 0.0), 0.1, shape), config, device)
    arrays = [wp.array(a, device=device) for a in (ct, *faces)]
    solver.assemble(*arrays)
    b = solver._rhs.numpy().astype(np.float64)
    A, active = reference_system(ct)
    d = np.diag(A)

    def M(r):
        if preconditioner == "jacobi":
            return np.where(active, r / np.where(active, d, 1.0), 0.0)
        z = wp.zeros(r.shape[0], dtype=float, device=device)
        solver.multigrid.vcycle(wp.array(r.astype(np.float32), device=device), z)
        return z.numpy().astype(np.float64)

    x = np.zeros_like(b)
    r = b.copy()
    z = M(r)
    p = z.copy()
    rz = r @ z
    tol_sq = (1e-5 * np.linalg.norm(b)) ** 2
    it = 0
    while it < 200 and r @ r > tol_sq:
        q = A @ p
        alpha = rz / (p @ q)
        x += alpha * p
        r -= alpha * q
        it += 1
        z = M(r)
        rz, rz_old = r @ z, rz
        p = z + rz / rz_old * p
    solver.solve()
    (stats,) = solver.read_stats()
    assert stats["converged"] and abs(stats["iterations"] - it) <= 1
    np.testing.assert_allclose(solver.pressure.numpy().ravel(), x, rtol=0, atol=1e-4 * np.abs(x).max())


@pytest.mark.parametrize("preconditioner", ["jacobi", "mg"])
def test_projection_is_bitwise_repeatable(device, preconditioner):
    """No float atomics in the solve: the same input gives the same bits (on CUDA as on the CPU)."""
    rng = np.random.default_rng(17)
    shape = (20, 18, 16)
    ct = tank_with_obstacle(shape)
    faces = random_faces(rng, shape)
    config = SimpleNamespace(preconditioner=preconditioner, tolerance=1e-5, max_iterations=300)
    solver = PressureSolver(Grid((0.0, 0.0, 0.0), 0.05, shape), config, device)
    ct_wp = wp.array(ct, device=device)
    results = []
    for _ in range(2):
        arrays = [wp.array(f, device=device) for f in faces]
        solver.project(ct_wp, *arrays)
        results.append([solver.pressure.numpy().copy()] + [a.numpy() for a in arrays])
    for a, b in zip(*results):
        np.testing.assert_array_equal(a, b)
    assert all(s["converged"] for s in solver.read_stats())


@pytest.mark.parametrize("block_levels", [True, False])
def test_a_solve_does_not_depend_on_the_previous_cell_types(device, block_levels):
    """The CG's V-cycle writes active cells only, relying on zeros left at the inactive ones: a
    solve after one on other cell types must match a fresh solver's, bit for bit."""
    rng = np.random.default_rng(18)
    shape = (18, 16, 14)
    first = tank_with_obstacle(shape)
    first[:, : shape[1] - 3, :] = FLUID  # fuller: cells active now, inactive in the second solve
    second = tank_with_obstacle(shape)
    faces = random_faces(rng, shape)
    config = SimpleNamespace(preconditioner="mg", tolerance=1e-5, max_iterations=300)
    grid = Grid((0.0, 0.0, 0.0), 0.05, shape)
    reused = PressureSolver(grid, config, device, block_levels=block_levels)
    reused.project(wp.array(first, device=device), *[wp.array(f, device=device) for f in faces])
    fresh = PressureSolver(grid, config, device, block_levels=block_levels)
    for solver in (reused, fresh):
        solver.project(wp.array(second, device=device), *[wp.array(f, device=device) for f in faces])
    np.testing.assert_array_equal(reused.pressure.numpy(), fresh.pressure.numpy())


def test_launch_counts_of_a_vcycle_and_a_cg_iteration(monkeypatch):
    """The fused structure: 8 launches per launched level (2 sweeps each way) plus one for the
    block-resident levels, and 4 launches plus the V-cycle per CG iteration (launches stubbed, CPU)."""
    config = SimpleNamespace(preconditioner="mg", tolerance=1e-5, max_iterations=10)
    solver = PressureSolver(Grid((0.0, 0.0, 0.0), 1.0 / 64, (64, 64, 64)), config, "cpu")
    assert solver.multigrid.level_shapes[-1] == (4, 4, 4) and solver.multigrid.first_block_level == 2
    kernels = []
    monkeypatch.setattr(wp, "launch", lambda kernel, *a, **k: kernels.append(kernel.key))
    monkeypatch.setattr(wp, "launch_tiled", lambda kernel, *a, **k: kernels.append(kernel.key))
    solver.multigrid.vcycle(solver._rhs, solver._cg.z)
    assert len(kernels) == 2 * 8 + 1 and kernels.count("block_vcycle_kernel") == 1
    kernels.clear()
    solver._cg.iteration()
    assert len(kernels) == 4 + 17


COOPERATIVE_SCRIPT = """
import sys
import numpy as np
import warp as wp
from types import SimpleNamespace
wp.config.log_level = wp.LOG_WARNING
wp.config.enable_cpu_blocks = sys.argv[1] == "1"
from foam_warp.sim.grid import Grid
from foam_warp.sim.pressure import PressureSolver
from tests.test_multigrid_fused import random_faces
from tests.test_pressure import tank_with_obstacle
shape = (30, 26, 22)
rng = np.random.default_rng(3)
faces = random_faces(rng, shape)
for pc in ("mg", "jacobi"):
    s = PressureSolver(Grid((0, 0, 0), 0.05, shape), SimpleNamespace(preconditioner=pc, tolerance=1e-5,
                       max_iterations=300), "cpu")
    s.project(wp.array(tank_with_obstacle(shape), device="cpu"), *[wp.array(f, device="cpu") for f in faces])
    np.save(sys.argv[2] + pc + ".npy", s.pressure.numpy())
    print(pc, s.read_stats()[-1]["iterations"])
"""


def test_cooperative_blocks_give_the_serial_answer(tmp_path):
    """The CUDA launch shapes (multi-lane reductions, the 512-thread block V-cycle with its
    barriers) run on the CPU's cooperative blocks and agree with the serial CPU path."""
    import os
    import subprocess
    import sys

    out = {}
    for coop in ("0", "1"):
        prefix = str(tmp_path / f"p{coop}_")
        run = subprocess.run([sys.executable, "-c", COOPERATIVE_SCRIPT, coop, prefix], capture_output=True, text=True,
                             cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))), timeout=600)
        assert run.returncode == 0, run.stderr
        counts = [line for line in run.stdout.splitlines() if line.startswith(("mg ", "jacobi "))]
        out[coop] = (counts, {pc: np.load(prefix + pc + ".npy") for pc in ("mg", "jacobi")})
    assert len(out["0"][0]) == 2 and out["0"][0] == out["1"][0]  # same iteration counts
    for pc in ("mg", "jacobi"):
        a, b = out["0"][1][pc], out["1"][1][pc]
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-5 * np.abs(a).max())
