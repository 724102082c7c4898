"""FLIP core: transfer, force, extrapolation and advection kernels against NumPy references,
then the solver against physical invariants (rest, conservation, solids, stirring)."""
import numpy as np
import pytest
import warp as wp

from foam_warp.kernels import advect, extrapolate, forces, g2p, p2g
from foam_warp.kernels.common import AIR, FLUID, SOLID
from foam_warp.sim.grid import Grid
from foam_warp.sim.state import GridState, TransferState, WaterState
from foam_warp.sim.transfer import METHODS, particles_to_grid

OFFSETS = ((0.0, 0.5, 0.5), (0.5, 0.0, 0.5), (0.5, 0.5, 0.0))
GRID = Grid((0.1, -0.2, 0.3), 0.05, (7, 6, 5))


def face_shapes(grid):
    return (grid.u_shape, grid.v_shape, grid.w_shape)


def face_positions(grid, axis):
    shape = face_shapes(grid)[axis]
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), axis=-1).astype(np.float64)
    return np.asarray(grid.lower) + grid.dx * (idx + np.asarray(OFFSETS[axis]))


def np_stencil(grid, axis, x):
    """Base index, fractions and clamp mask of one position, as kernels/common.sample_staggered."""
    shape = np.asarray(face_shapes(grid)[axis])
    g = (x - np.asarray(grid.lower)) / grid.dx - np.asarray(OFFSETS[axis])
    gc = np.clip(g, 0.0, shape - 1)
    base = np.clip(np.floor(gc).astype(int), 0, shape - 2)
    return base, gc - base, (gc == g).astype(float)


def np_p2g(grid, x, v, c):
    out = []
    for axis in range(3):
        shape = face_shapes(grid)[axis]
        num = np.zeros(shape)
        den = np.zeros(shape)
        for p in range(len(x)):
            base, f, _ = np_stencil(grid, axis, x[p])
            for d in np.ndindex(2, 2, 2):
                w = np.prod([f[a] if d[a] else 1.0 - f[a] for a in range(3)])
                idx = tuple(base + d)
                xf = np.asarray(grid.lower) + grid.dx * (np.asarray(idx) + OFFSETS[axis])
                num[idx] += w * (v[p, axis] + c[p, axis] @ (xf - x[p]))
                den[idx] += w
        out.append(np.where(den > 0, num / np.maximum(den, 1e-30), 0.0))
    return out


def make_state(grid, x, v, device, affine=None):
    n = len(x)
    water = WaterState.allocate(n, device)
    water.particle_x.assign(x.astype(np.float32))
    water.particle_v.assign(v.astype(np.float32))
    if affine is not None:
        water.particle_affine.assign(affine.astype(np.float32))
    water.particle_count.fill_(n)
    return water, GridState.allocate(grid, device), TransferState.allocate(grid, n, device)


def run_p2g(grid, water, fields, scratch, apic, method=None):
    particles_to_grid(grid, water, fields, scratch, apic, method)


def run_g2p(grid, water, fields, scratch, transfer, flip_ratio=0.97):
    g2p.g2p(
        water.particle_x, water.particle_count, fields.face_u, fields.face_v, fields.face_w,
        scratch.face_u_old, scratch.face_v_old, scratch.face_w_old, grid.lower, grid.dx, transfer, flip_ratio,
        water.particle_v, water.particle_affine, scratch.particle_dv_sum,
    )


def faces_of(fields):
    return (fields.face_u, fields.face_v, fields.face_w)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("apic", [False, True])
def test_p2g_matches_numpy(device, apic, method):
    rng = np.random.default_rng(1)
    n = 300
    # Positions over the whole domain and a little beyond, so the clamped border stencils are covered.
    x = rng.uniform(np.asarray(GRID.lower) - 0.2 * GRID.dx, np.asarray(GRID.upper) + 0.2 * GRID.dx, (n, 3))
    v = rng.normal(size=(n, 3))
    c = rng.normal(size=(n, 3, 3)) * 5.0 if apic else np.zeros((n, 3, 3))
    water, fields, scratch = make_state(GRID, x, v, device, c)
    water.particle_count.fill_(n - 20)  # the last 20 slots are not live and must not contribute
    run_p2g(GRID, water, fields, scratch, apic, method)
    ref = np_p2g(GRID, x[: n - 20], v[: n - 20], c[: n - 20])
    for axis, face in enumerate(faces_of(fields)):
        np.testing.assert_allclose(face.numpy(), ref[axis], rtol=1e-4, atol=1e-5)
    for old, face in zip((scratch.face_u_old, scratch.face_v_old, scratch.face_w_old), faces_of(fields)):
        np.testing.assert_array_equal(old.numpy(), face.numpy())


def test_sort_by_cell_bins_live_particles_stably(device):
    rng = np.random.default_rng(7)
    n = 400
    x = rng.uniform(np.asarray(GRID.lower) - 0.3 * GRID.dx, np.asarray(GRID.upper) + 0.3 * GRID.dx, (n, 3))
    v = rng.normal(size=(n, 3))
    water, fields, scratch = make_state(GRID, x, v, device)
    live = n - 37
    water.particle_count.fill_(live)
    s = scratch
    p2g.sort_by_cell(water.particle_x, water.particle_v, water.particle_affine, water.particle_count, GRID.lower,
                     GRID.dx, GRID.shape, False, s.sort_key, s.sort_index, s.cell_count, s.cell_start, s.sorted_x,
                     s.sorted_v, s.sorted_affine)
    nx, ny, nz = GRID.shape
    g = np.floor((x[:live].astype(np.float32) - np.asarray(GRID.lower, np.float32)) / np.float32(GRID.dx)).astype(int)
    g = np.clip(g, 0, np.asarray(GRID.shape) - 1)
    cell = (g[:, 0] * ny + g[:, 1]) * nz + g[:, 2]
    order = np.argsort(cell, kind="stable")
    start = np.concatenate([[0], np.cumsum(np.bincount(cell, minlength=GRID.cell_count))])
    np.testing.assert_array_equal(s.cell_start.numpy(), start)
    np.testing.assert_array_equal(s.sort_index.numpy()[:live], order)
    np.testing.assert_array_equal(s.sorted_x.numpy()[:live], x[:live].astype(np.float32)[order])
    np.testing.assert_array_equal(s.sorted_v.numpy()[:live], v[:live].astype(np.float32)[order])


@pytest.mark.parametrize("apic", [False, True])
def test_p2g_gather_matches_scatter_in_any_particle_order(device, apic):
    """Same faces from the atomic scatter and the sorted gather, for the particles in seeding order
    and shuffled; the gather is bit-for-bit repeatable."""
    rng = np.random.default_rng(8)
    n = 3000
    x = rng.uniform(GRID.lower, GRID.upper, (n, 3))
    x = x[np.lexsort((x[:, 2], x[:, 1], x[:, 0]))]
    v = rng.normal(size=(n, 3))
    c = rng.normal(size=(n, 3, 3)) if apic else np.zeros((n, 3, 3))
    results = {}
    for name, perm in (("sorted", np.arange(n)), ("shuffled", rng.permutation(n))):
        for method in METHODS:
            water, fields, scratch = make_state(GRID, x[perm], v[perm], device, c[perm])
            run_p2g(GRID, water, fields, scratch, apic, method)
            results[name, method] = [f.numpy().copy() for f in faces_of(fields)]
            if method == "gather":
                run_p2g(GRID, water, fields, scratch, apic, method)
                for a, f in zip(results[name, method], faces_of(fields)):
                    np.testing.assert_array_equal(f.numpy(), a)
    ref = results["sorted", "scatter"]
    for key, faces in results.items():
        for a, b in zip(faces, ref):
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6, err_msg=str(key))


def linear_field(grid, fields, a, b):
    """Writes ``u(x) = a + b x`` onto the faces (each component at its own face positions)."""
    for axis, face in enumerate(faces_of(fields)):
        xf = face_positions(grid, axis)
        face.assign((a[axis] + xf @ b[axis]).astype(np.float32))


def interior_points(grid, n, rng):
    lo = np.asarray(grid.lower) + 0.6 * grid.dx
    hi = np.asarray(grid.upper) - 0.6 * grid.dx
    return rng.uniform(lo, hi, (n, 3))


@pytest.mark.parametrize("transfer", ["pic", "apic", "flip"])
def test_g2p_reproduces_linear_field(device, transfer):
    rng = np.random.default_rng(2)
    a = rng.normal(size=3)
    b = rng.normal(size=(3, 3))
    x = interior_points(GRID, 200, rng)
    v0 = rng.normal(size=(200, 3))
    water, fields, scratch = make_state(GRID, x, v0, device)
    linear_field(GRID, fields, a, b)
    # The P2G velocities are zero, so FLIP adds the whole grid velocity to the particle's.
    run_g2p(GRID, water, fields, scratch, transfer, flip_ratio=0.9)
    u = a + x @ b.T
    expected = {"pic": u, "apic": u, "flip": 0.9 * (v0 + u) + 0.1 * u}[transfer]
    np.testing.assert_allclose(water.particle_v.numpy(), expected, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(scratch.particle_dv_sum.numpy(), expected - v0, rtol=1e-4, atol=1e-4)
    if transfer == "apic":
        np.testing.assert_allclose(water.particle_affine.numpy(), np.broadcast_to(b, (200, 3, 3)), rtol=1e-3, atol=1e-3)
    else:
        np.testing.assert_array_equal(water.particle_affine.numpy(), 0.0)


def test_apic_round_trip_conserves_momentum(device):
    rng = np.random.default_rng(3)
    n = 500
    x = interior_points(GRID, n, rng)
    v = rng.normal(size=(n, 3))
    c = rng.normal(size=(n, 3, 3)) * 3.0
    water, fields, scratch = make_state(GRID, x, v, device, c)
    run_p2g(GRID, water, fields, scratch, True)
    grid_momentum = [
        float((face.numpy().astype(np.float64) * weight.numpy()).sum())
        for face, weight in zip(faces_of(fields), (scratch.face_u_weight, scratch.face_v_weight, scratch.face_w_weight))
    ]
    np.testing.assert_allclose(grid_momentum, v.sum(axis=0), rtol=1e-4, atol=1e-3)
    run_g2p(GRID, water, fields, scratch, "apic")
    np.testing.assert_allclose(water.particle_v.numpy().astype(np.float64).sum(axis=0), v.sum(axis=0), rtol=1e-4, atol=1e-3)


def test_mark_cells_keeps_solids(device):
    grid = Grid((0.0, 0.0, 0.0), 0.1, (4, 3, 2))
    x = np.array([[0.05, 0.05, 0.05], [0.05, 0.06, 0.04], [0.35, 0.25, 0.15], [0.15, 0.15, 0.05]])
    water, fields, _ = make_state(grid, x, np.zeros_like(x), device)
    water.particle_count.fill_(3)
    cells = np.full(grid.shape, int(FLUID), np.int32)
    cells[3, 2, 1] = int(SOLID)
    fields.cell_type.assign(cells)
    p2g.clear_cells(fields.cell_type)
    np.testing.assert_array_equal(fields.cell_type.numpy(), int(AIR))
    cells = np.full(grid.shape, int(AIR), np.int32)
    cells[3, 2, 1] = int(SOLID)
    fields.cell_type.assign(cells)
    p2g.mark_fluid(water.particle_x, water.particle_count, grid.lower, grid.dx, fields.cell_type)
    expected = cells.copy()
    expected[0, 0, 0] = int(FLUID)
    np.testing.assert_array_equal(fields.cell_type.numpy(), expected)


def np_extrapolate(face, valid, layers):
    face = face.copy()
    valid = valid.copy()
    for _ in range(layers):
        new_face = np.zeros_like(face)
        new_valid = valid.copy()
        for idx in np.ndindex(face.shape):
            if valid[idx]:
                new_face[idx] = face[idx]
                continue
            vals = []
            for a in range(3):
                for s in (-1, 1):
                    nb = list(idx)
                    nb[a] += s
                    if 0 <= nb[a] < face.shape[a] and valid[tuple(nb)]:
                        vals.append(face[tuple(nb)])
            if vals:
                new_face[idx] = np.mean(vals)
                new_valid[idx] = True
        face, valid = new_face, new_valid
    return face, valid


@pytest.mark.parametrize("layers", [3, 4])
def test_extrapolation_fills_air_faces(device, layers):
    grid = Grid((0.0, 0.0, 0.0), 0.1, (9, 8, 7))
    rng = np.random.default_rng(4)
    cells = np.full(grid.shape, int(AIR), np.int32)
    cells[2:5, 1:3, 2:4] = int(FLUID)
    cells[0, :, :] = int(SOLID)
    fields = GridState.allocate(grid, device)
    scratch = TransferState.allocate(grid, 1, device)
    fields.cell_type.assign(cells)
    fluid = cells == int(FLUID)
    for axis, c in enumerate("uvw"):
        face = getattr(fields, f"face_{c}")
        values = rng.normal(size=face.shape)
        face.assign(values.astype(np.float32))
        pad = [(0, 0)] * 3
        pad[axis] = (1, 1)
        f = np.pad(fluid, pad)
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[axis] = slice(0, -1)
        hi[axis] = slice(1, None)
        valid = f[tuple(lo)] | f[tuple(hi)]
        ref, ref_valid = np_extrapolate(values, valid, layers)
        extrapolate.extrapolate_velocity(
            fields.cell_type, axis, layers, face,
            getattr(scratch, f"face_{c}_tmp"), getattr(scratch, f"face_{c}_valid_a"), getattr(scratch, f"face_{c}_valid_b"),
        )
        out = face.numpy()
        np.testing.assert_allclose(out, ref, rtol=1e-5, atol=1e-6)
        np.testing.assert_array_equal(out[valid], values[valid].astype(np.float32))
        # One layer out, every face next to a valid face is filled; beyond the last layer it is 0.
        assert ref_valid.sum() > valid.sum()
        assert np.all(out[~ref_valid] == 0.0)


def test_body_forces_match_formula(device):
    grid = Grid((-0.5, 0.0, -0.5), 0.1, (10, 8, 10))
    fields = GridState.allocate(grid, device)
    gravity = np.array([0.5, -9.81, 0.25])
    centers = np.array([[0.05, 0.3, -0.02], [0.2, 0.1, 0.1]])
    axes = np.array([[0.0, 1.0, 0.0], [1.0, 1.0, 0.5]])
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    strength = np.array([0.02, -0.01])
    softening = np.array([0.01, 0.05])
    dt = 0.004
    arr = lambda a, t: wp.array(np.asarray(a, np.float32), dtype=t, device=device)  # noqa: E731
    forces.add_body_forces(
        grid.lower, grid.dx, gravity, arr(centers, wp.vec3), arr(axes, wp.vec3), arr(strength, float), arr(softening, float),
        arr([dt], float), fields.face_u, fields.face_v, fields.face_w,
    )
    for axis, face in enumerate(faces_of(fields)):
        xf = face_positions(grid, axis)
        acc = np.broadcast_to(gravity, xf.shape).copy()
        for c, a, s, e in zip(centers, axes, strength, softening):
            d = xf - c
            r = d - (d @ a)[..., None] * a
            acc += s * np.cross(a, r) / ((np.sum(r * r, axis=-1) + e) ** 2)[..., None]
        np.testing.assert_allclose(face.numpy(), dt * acc[..., axis], rtol=1e-4, atol=1e-6)


def test_vortex_is_the_papers_field(device):
    """Axis z through the origin, s = 1, no softening: F = (-y, x, 0) / (x^2 + y^2)^2."""
    grid = Grid((0.3, 0.2, 0.0), 0.1, (4, 4, 3))
    fields = GridState.allocate(grid, device)
    vec = lambda a: wp.array(np.asarray(a, np.float32), dtype=wp.vec3, device=device)  # noqa: E731
    sca = lambda a: wp.array(np.asarray(a, np.float32), dtype=float, device=device)  # noqa: E731
    forces.add_body_forces(
        grid.lower, grid.dx, (0.0, 0.0, 0.0), vec([[0, 0, 0]]), vec([[0, 0, 1]]), sca([1.0]), sca([0.0]), sca([1.0]),
        fields.face_u, fields.face_v, fields.face_w,
    )
    for axis, face in enumerate(faces_of(fields)):
        xf = face_positions(grid, axis)
        r2 = xf[..., 0] ** 2 + xf[..., 1] ** 2
        ref = np.stack([-xf[..., 1], xf[..., 0], 0.0 * r2], axis=-1) / (r2**2)[..., None]
        np.testing.assert_allclose(face.numpy(), ref[..., axis], rtol=1e-4)


def test_advect_rk2_midpoint(device):
    rng = np.random.default_rng(5)
    a = rng.normal(size=3) * 0.1
    b = rng.normal(size=(3, 3))
    n = 100
    lo = np.asarray(GRID.lower) + 2.0 * GRID.dx
    hi = np.asarray(GRID.upper) - 2.0 * GRID.dx
    x = rng.uniform(lo, hi, (n, 3))
    x[0] = np.asarray(GRID.upper) - 0.1 * GRID.dx  # pushed out: must be clamped into the domain
    water, fields, _ = make_state(GRID, x, np.zeros_like(x), device)
    linear_field(GRID, fields, a, b)
    h = 0.01
    margin = 1e-3 * GRID.dx
    advect.advect_rk2(
        water.particle_count, fields.face_u, fields.face_v, fields.face_w, GRID.lower, GRID.upper, GRID.dx, margin,
        wp.array([h], dtype=float, device=device), water.particle_x,
    )
    vel = lambda y: a + y @ b.T  # noqa: E731
    ref = x + h * vel(x + 0.5 * h * vel(x))
    out = water.particle_x.numpy()
    np.testing.assert_allclose(out[1:], ref[1:], rtol=1e-5, atol=1e-6)
    assert np.all(out >= np.asarray(GRID.lower) + 0.5 * margin) and np.all(out <= np.asarray(GRID.upper) - 0.5 * margin)


def test_max_speed(device):
    rng = np.random.default_rng(6)
    v = rng.normal(size=(40000, 3))
    v[-1] = (100.0, 0.0, 0.0)  # not live
    water, _, _ = make_state(GRID, np.zeros((40000, 3)), v, device)
    water.particle_count.fill_(39999)
    out = wp.zeros(1, dtype=float, device=device)
    advect.max_speed(water.particle_v, water.particle_count, out)
    np.testing.assert_allclose(out.numpy()[0], np.linalg.norm(v[:-1], axis=1).max(), rtol=1e-6)


def make_scene(upper, resolution, blocks, dt, **sections):
    from foam_warp.scene.schema import Scene

    spec = {
        "name": "flip_test",
        "time": {"dt": dt, "fps": 1.0 / dt, "frames": 10, "cfl": 1.0},
        "domain": {"lower": [0, 0, 0], "upper": list(upper), "resolution": resolution},
        "fluid": {"blocks": [{"shape": "box", "lower": list(lo), "upper": list(hi)} for lo, hi in blocks]},
        "pressure": {"preconditioner": "jacobi", "tolerance": 1e-5, "max_iterations": 300},
    }
    for key, value in sections.items():
        spec[key] = spec.get(key, {}) | value if isinstance(value, dict) else value
    return Scene.model_validate(spec)


def live(solver):
    """Copies (on the CPU ``numpy()`` is a view) of the live positions and velocities."""
    n = int(solver.water.particle_count.numpy()[0])
    return solver.water.particle_x.numpy()[:n].copy(), solver.water.particle_v.numpy()[:n].copy()


def test_substep_count_follows_cfl(device):
    from foam_warp.sim.solver import MAX_SUBSTEPS, FlipSolver

    scene = make_scene((1, 1, 1), 8, [((0.25, 0.25, 0.25), (0.75, 0.75, 0.75))], 0.05,
                       fluid={"gravity": [0.0, 0.0, 0.0]}, time={"cfl": 0.5})
    solver = FlipSolver(scene, device)
    n = solver.water.capacity
    v = np.zeros((n, 3), np.float32)
    v[n // 2] = (0.0, 3.0, 4.0)  # 5 m/s: dt * 5 / (0.5 * 0.125) = 4 substeps
    solver.water.particle_v.assign(v)
    assert solver.substep_count(0.05) == 4
    v[n // 2] = (500.0, 0.0, 0.0)
    solver.water.particle_v.assign(v)
    assert solver.substep_count(0.05) == MAX_SUBSTEPS
    solver.water.particle_v.zero_()
    assert solver.substep_count(0.05) == 1


@pytest.mark.parametrize("transfer", ["flip", "pic", "apic"])
def test_free_fall_is_exact(device, transfer):
    """A blob away from the walls falls freely: a uniform field has no divergence, so the whole
    pipeline must give every particle v = g dt, d = |g| dt and the RK2 displacement of its substeps."""
    from foam_warp.sim.solver import FlipSolver

    g = np.array([1.0, -9.81, 0.5])
    dt = 0.05
    scene = make_scene((1, 1, 1), 8, [((0.25, 0.5, 0.25), (0.75, 0.75, 0.75))], dt,
                       fluid={"gravity": g.tolist(), "transfer": transfer}, time={"cfl": 0.15})
    solver = FlipSolver(scene, device)
    x0, _ = live(solver)
    solver.step(dt)
    stats = solver.frame_stats()
    n = stats["substeps"][0]
    assert n == 2  # dt * |g| dt / (cfl dx) = 1.32
    x1, v1 = live(solver)
    h = dt / n
    np.testing.assert_allclose(v1, np.broadcast_to(g * dt, v1.shape), rtol=1e-5, atol=1e-6)
    count = len(x1)
    np.testing.assert_allclose(np.linalg.norm(solver.scratch.particle_dv_sum.numpy()[:count], axis=1),
                               np.linalg.norm(g) * dt, rtol=1e-5)
    np.testing.assert_allclose(x1 - x0, np.broadcast_to(g * h * h * n * (n + 1) / 2, x1.shape), rtol=1e-4, atol=1e-6)
    assert stats["particle_count"] == count and stats["failed_solves"] == 0
    assert solver.time == pytest.approx(dt)
    assert solver.sim_time.numpy()[0] == pytest.approx(dt, rel=1e-6)


def test_tank_at_rest_stays_at_rest(device):
    from foam_warp.sim.solver import FlipSolver

    depth = 0.25
    dt = 1.0 / 30.0
    scene = make_scene((1.0, 0.5, 0.5), 16, [((0, 0, 0), (1.0, depth, 0.5))], dt)
    solver = FlipSolver(scene, device)
    x0, _ = live(solver)
    for _ in range(30):
        solver.step(dt)
    x1, v1 = live(solver)
    stats = solver.frame_stats()
    assert stats["failed_solves"] == 0 and len(x1) == len(x0)
    # "Well under 5 % of sqrt(g depth)": hydrostatic pressure balances gravity to solver tolerance.
    assert np.linalg.norm(v1, axis=1).max() < 0.01 * np.sqrt(9.81 * depth)
    assert np.abs(x1 - x0).max() < 0.1 * solver.grid.dx


def liquid_volume(solver, x):
    """Volume (m^3) where the particle density, counted on cells of dx/4 and smoothed by a Gaussian
    of dx/2, reaches half the seeding density: the liquid's volume, insensitive to the particle
    noise of single cells and to lone splashing particles."""
    from scipy import ndimage

    grid = solver.grid
    h = grid.dx / 4
    shape = tuple(4 * n for n in grid.shape)
    idx = np.clip(np.floor((x - np.asarray(grid.lower)) / h).astype(int), 0, np.asarray(shape) - 1)
    counts = np.bincount(np.ravel_multi_index(idx.T, shape), minlength=int(np.prod(shape))).reshape(shape)
    density = ndimage.gaussian_filter(counts.astype(np.float64), 2.0, mode="reflect")
    return float(np.count_nonzero(density >= 0.5 * solver.scene.fluid.particles_per_cell / 64)) * h**3


def test_dam_break_keeps_particles_and_volume(device):
    from foam_warp.sim.solver import FlipSolver

    dt = 1.0 / 60.0
    scene = make_scene((1.0, 0.5, 0.25), 16, [((0, 0, 0), (0.375, 0.375, 0.25))], dt)
    solver = FlipSolver(scene, device)
    x0, _ = live(solver)
    v_start = liquid_volume(solver, x0)
    assert v_start == pytest.approx(0.375 * 0.375 * 0.25, rel=0.01)
    lo, hi = np.asarray(solver.grid.lower), np.asarray(solver.grid.upper)
    for _ in range(30):
        solver.step(dt)
        x, _ = live(solver)
        assert len(x) == len(x0)
        assert np.all(x >= lo) and np.all(x <= hi)
        assert liquid_volume(solver, x) == pytest.approx(v_start, rel=0.03)
    x, v = live(solver)
    stats = solver.frame_stats()
    assert stats["failed_solves"] == 0
    assert np.linalg.norm(v, axis=1).max() > 1.0  # the column did collapse
    ids = solver.water.particle_id.numpy()[: len(x)]
    np.testing.assert_array_equal(np.sort(ids), np.arange(len(x)))


def test_rotating_box_stirs_water_and_keeps_particles_out(device):
    from foam_warp.sim.solver import FlipSolver

    dt = 1.0 / 60.0
    box = {"name": "paddle", "shape": "box", "center": [0.5, 0.2, 0.25], "size": [0.3, 0.3, 0.1],
           "motion": {"type": "rotate", "axis": [0, 1, 0], "angular_velocity": 4.0}}
    scene = make_scene((1.0, 0.5, 0.5), 16, [((0, 0, 0), (1.0, 0.25, 0.5))], dt, solids=[box])
    solver = FlipSolver(scene, device)
    lo, hi = np.asarray(solver.grid.lower), np.asarray(solver.grid.upper)
    for _ in range(24):
        solver.step(dt)
        x, _ = live(solver)
        assert np.all(x >= lo) and np.all(x <= hi)
        phi = solver.solids.query(x, solver.time)[0]
        assert phi.min() >= 0.0, f"a particle ends the step {-phi.min():.3g} m inside the paddle"
    _, v = live(solver)
    # Still water carries ~1e-12 m^2/s^2 of solver noise; the paddle tip moves at 0.6 m/s.
    assert 0.5 * np.mean(np.sum(v * v, axis=1)) > 1e-3
    assert solver.frame_stats()["failed_solves"] == 0


def test_capacity_holds_seeded_and_emitted_particles(device):
    from foam_warp.sim.solver import FlipSolver

    dt = 0.02
    emitter = {"shape": "box", "center": [0.5, 0.7, 0.5], "size": [0.25, 0.125, 0.25], "velocity": [0, -1, 0],
               "rate": 0.05, "start": 0.0, "stop": 0.1}
    scene = make_scene((1, 1, 1), 8, [((0, 0, 0), (1, 0.25, 1))], dt, emitters=[emitter], time={"frames": 5})
    solver = FlipSolver(scene, device)
    seeded = int(solver.water.particle_count.numpy()[0])
    assert solver.water.capacity == seeded + solver.emitters.max_particles(scene.duration())
    for _ in range(6):
        solver.step(dt)
    stats = solver.frame_stats()
    assert seeded < stats["particle_count"] <= solver.water.capacity
    ids = solver.water.particle_id.numpy()[: stats["particle_count"]]
    assert len(np.unique(ids)) == len(ids)


def test_timing_records_every_stage(device):
    from foam_warp.sim.solver import FlipSolver

    scene = make_scene((1, 1, 1), 8, [((0, 0, 0), (1, 0.5, 1))], 0.02)
    solver = FlipSolver(scene, device, timing=True)
    solver.step(0.02)
    n = solver.frame_stats()["substeps"][0]
    stages = ["emit", "p2g", "mark_cells", "forces", "boundary", "pressure", "extrapolate", "g2p", "advect", "clock", "push_out"]
    assert list(solver.stage_times) == stages
    for name, times in solver.stage_times.items():
        assert len(times) == (2 * n if name == "boundary" else n) and all(t >= 0.0 for t in times)
