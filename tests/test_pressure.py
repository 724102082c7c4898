"""Pressure projection: operator against an explicit reference, divergence after projection,
jacobi vs mg vs a direct solve, the multigrid V-cycle's symmetry, and the solve statistics."""
import warnings
from types import SimpleNamespace

import numpy as np
import pytest
import scipy.sparse.linalg as sla
import warp as wp

from benchmarks.pressure_cases import assemble_scipy, dam_break_case
from foam_warp.kernels import multigrid as mgk
from foam_warp.kernels import pressure as pk
from foam_warp.sim.grid import Grid
from foam_warp.sim.pressure import PressureSolver

AIR, FLUID, SOLID = 0, 1, 2


def config(preconditioner, tolerance=1e-5, max_iterations=500):
    return SimpleNamespace(preconditioner=preconditioner, tolerance=tolerance, max_iterations=max_iterations)


def make_solver(shape, preconditioner, device, **kw):
    return PressureSolver(Grid((0.0, 0.0, 0.0), 1.0 / max(shape), tuple(shape)), config(preconditioner, **kw), device)


def reference_system(cell_type):
    """Dense A and the active mask, written cell by cell from the definition."""
    nx, ny, nz = cell_type.shape
    n = cell_type.size
    idx = lambda i, j, k: (i * ny + j) * nz + k  # noqa: E731
    A = np.zeros((n, n))
    active = np.zeros(n, bool)
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                if cell_type[i, j, k] != FLUID:
                    continue
                c = idx(i, j, k)
                for di, dj, dk in ((-1, 0, 0), (1, 0, 0), (0, -1, 0), (0, 1, 0), (0, 0, -1), (0, 0, 1)):
                    a, b, e = i + di, j + dj, k + dk
                    if not (0 <= a < nx and 0 <= b < ny and 0 <= e < nz) or cell_type[a, b, e] == SOLID:
                        continue
                    A[c, c] += 1.0
                    if cell_type[a, b, e] == FLUID:
                        A[c, idx(a, b, e)] -= 1.0
                active[c] = A[c, c] > 0
    A[:, ~active] = 0.0
    A[~active, :] = 0.0
    return A, active


def random_faces(shape, rng):
    nx, ny, nz = shape
    return (rng.standard_normal((nx + 1, ny, nz)).astype(np.float32),
            rng.standard_normal((nx, ny + 1, nz)).astype(np.float32),
            rng.standard_normal((nx, ny, nz + 1)).astype(np.float32))


def tank_with_obstacle(shape):
    """Water in the lower half, AIR above, a SOLID box through the surface."""
    nx, ny, nz = shape
    ct = np.full(shape, AIR, np.int32)
    ct[:, : ny // 2, :] = FLUID
    ct[nx // 3: nx // 3 + 3, 1: ny - 2, nz // 4: nz // 4 + 4] = SOLID
    return ct


def solid_faces(ct):
    """Masks of the faces the projection must leave alone: walls and faces next to a SOLID cell."""
    nx, ny, nz = ct.shape
    solid = np.pad(ct == SOLID, 1, constant_values=True)
    masks = []
    for axis in range(3):
        lo = [slice(1, s + 1) for s in ct.shape]
        hi = [slice(1, s + 1) for s in ct.shape]
        lo[axis] = slice(0, ct.shape[axis] + 1)
        hi[axis] = slice(1, ct.shape[axis] + 2)
        masks.append(solid[tuple(lo)] | solid[tuple(hi)])
    return masks


def test_operator_and_rhs_match_reference(device):
    rng = np.random.default_rng(1)
    shape = (9, 7, 6)
    ct = rng.choice([AIR, FLUID, SOLID], size=shape, p=[0.25, 0.55, 0.2]).astype(np.int32)
    ct[1:4, 2:5, 2:5] = SOLID
    ct[2, 3, 3] = FLUID  # walled in on all six sides: an inactive FLUID cell
    A_ref, active = reference_system(ct)
    assert not active[(2 * 7 + 3) * 6 + 3]

    solver = make_solver(shape, "jacobi", device)
    fu, fv, fw = random_faces(shape, rng)
    arrays = [wp.array(a, device=device) for a in (ct, fu, fv, fw)]
    solver.assemble(*arrays)
    diag = solver.level_diag.numpy().astype(float)
    np.testing.assert_array_equal(diag, np.diag(A_ref))

    x = rng.standard_normal(ct.size).astype(np.float32)
    y = rng.standard_normal(ct.size).astype(np.float32)
    xa, ya, za = (wp.array(v, device=device) for v in (x, y, np.zeros_like(x)))
    pk.laplacian(shape, solver.level_diag, xa, ya, 2.0, -0.5, za)
    xm = np.where(active, x, 0.0)  # A ignores whatever sits in inactive cells
    np.testing.assert_allclose(za.numpy(), 2.0 * A_ref @ xm - 0.5 * y, rtol=1e-5, atol=1e-5)

    div = (np.diff(fu, axis=0) + np.diff(fv, axis=1) + np.diff(fw, axis=2)).ravel()
    np.testing.assert_allclose(solver._rhs.numpy(), np.where(active, -div, 0.0), rtol=1e-6, atol=1e-6)

    A_sp, b_sp, cells = assemble_scipy(ct, fu, fv, fw)
    np.testing.assert_array_equal(cells, np.flatnonzero(active))
    np.testing.assert_allclose(A_sp.toarray(), A_ref[np.ix_(cells, cells)])
    np.testing.assert_allclose(b_sp, -div[cells], rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("preconditioner", ["jacobi", "mg"])
def test_projection_removes_divergence(device, preconditioner):
    rng = np.random.default_rng(2)
    shape = (16, 14, 12)
    ct = tank_with_obstacle(shape)
    fu, fv, fw = random_faces(shape, rng)  # solid and wall faces too: a moving solid's velocity
    masks = solid_faces(ct)
    tol = 1e-6
    solver = make_solver(shape, preconditioner, device, tolerance=tol)
    arrays = [wp.array(a, device=device) for a in (ct, fu, fv, fw)]
    div = wp.zeros(shape, dtype=float, device=device)
    pk.divergence(arrays[0], *arrays[1:], div)
    div0 = div.numpy().copy()
    solver.project(*arrays)
    pk.divergence(arrays[0], *arrays[1:], div)
    div1 = div.numpy()

    stats = solver.read_stats()
    assert len(stats) == 1 and stats[0]["converged"] and stats[0]["residual"] <= tol
    fluid = ct == FLUID
    assert np.linalg.norm(div1[fluid]) <= 5 * tol * np.linalg.norm(div0[fluid])
    assert np.abs(div1[fluid]).max() <= 20 * tol * np.abs(div0[fluid]).max()
    p = solver.pressure.numpy()
    assert np.all(p[~fluid] == 0.0) and np.abs(p[fluid]).max() > 0.0
    for before, arr, m in zip((fu, fv, fw), arrays[1:], masks):
        after = arr.numpy()
        np.testing.assert_array_equal(after[m], before[m])
    # AIR-AIR faces are not touched either
    air = ct == AIR
    np.testing.assert_array_equal(arrays[1].numpy()[1:-1][air[1:] & air[:-1]], fu[1:-1][air[1:] & air[:-1]])


def test_mg_and_jacobi_reach_the_same_pressure(device):
    rng = np.random.default_rng(3)
    shape = (17, 13, 11)  # odd sizes exercise ceil(n / 2) coarsening
    ct = tank_with_obstacle(shape)
    ct[3:6, shape[1] // 2: shape[1] // 2 + 3, 2:5] = FLUID  # a blob above the surface
    fu, fv, fw = random_faces(shape, rng)
    tol = 1e-6
    pressures = {}
    for pc in ("jacobi", "mg"):
        solver = make_solver(shape, pc, device, tolerance=tol)
        solver.project(*[wp.array(a, device=device) for a in (ct, fu, fv, fw)])
        assert solver.read_stats()[0]["converged"]
        pressures[pc] = solver.pressure.numpy().ravel()
    A, b, cells = assemble_scipy(ct, fu, fv, fw)
    exact = sla.spsolve(A.tocsc(), b)
    scale = np.linalg.norm(exact)
    assert np.linalg.norm(pressures["mg"] - pressures["jacobi"]) <= 1e-3 * scale
    for pc in ("jacobi", "mg"):
        assert np.linalg.norm(pressures[pc][cells] - exact) <= 1e-3 * scale


def test_mg_needs_a_quarter_of_jacobi_iterations_on_a_dam_break(device):
    ct, fu, fv, fw = dam_break_case(32)
    iterations = {}
    for pc in ("jacobi", "mg"):
        solver = make_solver(ct.shape, pc, device, tolerance=1e-5, max_iterations=1000)
        solver.project(*[wp.array(a, device=device) for a in (ct, fu, fv, fw)])
        (s,) = solver.read_stats()
        assert s["converged"]
        iterations[pc] = s["iterations"]
    assert iterations["mg"] * 4 <= iterations["jacobi"], iterations


def test_missed_tolerance_is_counted_and_warned(device):
    ct, fu, fv, fw = dam_break_case(12)
    solver = make_solver(ct.shape, "jacobi", device, tolerance=1e-6, max_iterations=2)
    arrays = [wp.array(a, device=device) for a in (ct, fu, fv, fw)]
    solver.project(*arrays)
    solver.project(*[wp.array(a, device=device) for a in (ct, fu, fv, fw)])
    with pytest.warns(RuntimeWarning, match="2 of 2 solves missed tolerance"):
        stats = solver.read_stats()
    assert [s["converged"] for s in stats] == [False, False]
    assert all(s["iterations"] == 2 and s["residual"] > 1e-6 for s in stats)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert solver.read_stats() == []


def test_vcycle_is_symmetric_positive_definite(device):
    rng = np.random.default_rng(4)
    shape = (13, 10, 7)
    ct = tank_with_obstacle(shape)
    ct[rng.random(shape) < 0.08] = SOLID
    ct[rng.random(shape) < 0.05] = AIR
    solver = make_solver(shape, "mg", device)
    fu, fv, fw = random_faces(shape, rng)
    solver.assemble(*[wp.array(a, device=device) for a in (ct, fu, fv, fw)])
    active = solver.level_diag.numpy() > 0
    assert len(solver.multigrid.levels) >= 3

    def apply(v):
        r = wp.array(np.where(active, v, 0.0).astype(np.float32), device=device)
        z = wp.array(np.full(v.shape, np.nan, np.float32), device=device)  # M must not read z
        solver.multigrid.vcycle(r, z)
        return z.numpy().astype(np.float64)

    for _ in range(3):
        a = np.where(active, rng.standard_normal(ct.size), 0.0)
        b = np.where(active, rng.standard_normal(ct.size), 0.0)
        Ma, Mb = apply(a), apply(b)
        assert np.all(Ma[~active] == 0.0)
        scale = np.linalg.norm(Ma) * np.linalg.norm(b)
        assert abs(Ma @ b - a @ Mb) <= 1e-5 * scale
        assert Ma @ a > 0.0 and Mb @ b > 0.0


def test_coarse_cell_types_follow_mcadams(device):
    rng = np.random.default_rng(5)
    shape = (7, 6, 5)
    fine = rng.choice([AIR, FLUID, SOLID], size=shape, p=[0.1, 0.6, 0.3]).astype(np.uint8)
    cshape = (4, 3, 3)
    coarse = wp.zeros(int(np.prod(cshape)), dtype=wp.uint8, device=device)
    mgk.coarsen_cell_type(shape, wp.array(fine.ravel(), device=device), cshape, coarse)
    expected = np.empty(cshape, np.uint8)
    for idx in np.ndindex(cshape):
        children = fine[tuple(slice(2 * c, 2 * c + 2) for c in idx)]
        expected[idx] = AIR if (children == AIR).any() else FLUID if (children == FLUID).any() else SOLID
    np.testing.assert_array_equal(coarse.numpy().reshape(cshape), expected)


def test_projection_captures_into_a_graph(device):
    if not wp.get_device(device).is_cuda:
        pytest.skip("CUDA graph capture")
    ct, fu, fv, fw = dam_break_case(16)
    solver = make_solver(ct.shape, "mg", device)
    arrays = [wp.array(a, device=device) for a in (ct, fu, fv, fw)]
    with wp.ScopedCapture(device=device) as capture:
        solver.project(*arrays)
    wp.capture_launch(capture.graph)
    p_graph = solver.pressure.numpy().copy()
    reference = make_solver(ct.shape, "mg", device)
    reference.project(*[wp.array(a, device=device) for a in (ct, fu, fv, fw)])
    np.testing.assert_allclose(p_graph, reference.pressure.numpy(), rtol=1e-5, atol=1e-6)
    (s,) = solver.read_stats()
    assert s["converged"] and s["iterations"] > 0


def test_smoother_and_residual_match_the_dense_operator(device):
    """One red-black half-sweep and the residual on a level with AIR, SOLID and FLUID cells, x zero
    at the inactive cells (as the V-cycle keeps it), against the dense A of the definition."""
    rng = np.random.default_rng(5)
    shape = (5, 6, 7)
    ct = rng.choice([AIR, SOLID, FLUID, FLUID, FLUID], size=shape).astype(np.int32)
    A, active = reference_system(ct)
    level_type = wp.zeros(ct.size, dtype=wp.uint8, device=device)
    diag = wp.zeros(ct.size, dtype=wp.uint8, device=device)
    pk.cell_type_to_level(wp.array(ct, dtype=wp.int32, device=device), level_type)
    pk.level_diag(shape, level_type, diag)
    np.testing.assert_array_equal(diag.numpy(), np.diag(A).astype(np.uint8))
    rhs = np.where(active, rng.standard_normal(ct.size), 0.0).astype(np.float32)
    x0 = np.where(active, rng.standard_normal(ct.size), 0.0).astype(np.float32)
    res = wp.zeros(ct.size, dtype=float, device=device)
    mgk.residual(shape, diag, wp.array(rhs, device=device), wp.array(x0, device=device), res)
    np.testing.assert_allclose(res.numpy(), np.where(active, rhs - A @ x0, 0.0), atol=1e-5)
    x = wp.array(x0, device=device)
    rows = wp.zeros(shape[0] * shape[1], dtype=wp.uint8, device=device)
    pk.active_rows(shape, diag, rows)
    mgk.smooth(shape, 1, rows, diag, wp.array(rhs, device=device), x)
    i, j, k = np.unravel_index(np.arange(ct.size), shape)
    black = (i + j + k) % 2 == 1
    d = np.diag(A)
    want = x0.astype(np.float64).copy()
    off = A - np.diag(d)
    upd = np.where(d > 0, (rhs - off @ x0) / np.where(d > 0, d, 1.0), 0.0)
    want[black] = upd[black]
    np.testing.assert_allclose(x.numpy(), want, atol=1e-5)
