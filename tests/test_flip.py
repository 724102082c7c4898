"""FLIP core: transfer, force, extrapolation and advection kernels against NumPy references (the
whole solver: test_flip_solver.py)."""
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


@pytest.mark.parametrize("pile", [0, 150])
def test_sort_by_cell_bins_live_particles_stably(device, pile):
    """``pile``: that many particles in one cell, every other one (as particles pushed out of a wall pile up)."""
    rng = np.random.default_rng(7)
    n = 400
    x = rng.uniform(np.asarray(GRID.lower) - 0.3 * GRID.dx, np.asarray(GRID.upper) + 0.3 * GRID.dx, (n, 3))
    x[: 2 * pile : 2] = np.asarray(GRID.lower) + GRID.dx * rng.uniform(0.1, 0.9, (pile, 3))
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


def np_face_weights(grid, x):
    """Summed trilinear P2G weight of every face (the partition of unity each particle spreads)."""
    out = []
    for axis in range(3):
        weight = np.zeros(face_shapes(grid)[axis])
        for p in range(len(x)):
            base, f, _ = np_stencil(grid, axis, x[p])
            for d in np.ndindex(2, 2, 2):
                weight[tuple(base + d)] += np.prod([f[a] if d[a] else 1.0 - f[a] for a in range(3)])
        out.append(weight)
    return out


@pytest.mark.parametrize("method", METHODS)
def test_apic_round_trip_conserves_momentum(device, method):
    """Grid momentum (face velocity x its summed weight) equals the particles' after an APIC P2G,
    and again after the G2P. The weights come from NumPy: only the scatter keeps them on the
    device (``TransferState.face_*_weight``), the gather normalises in registers."""
    rng = np.random.default_rng(3)
    n = 500
    x = interior_points(GRID, n, rng)
    v = rng.normal(size=(n, 3))
    c = rng.normal(size=(n, 3, 3)) * 3.0
    water, fields, scratch = make_state(GRID, x, v, device, c)
    run_p2g(GRID, water, fields, scratch, True, method)
    weights = np_face_weights(GRID, x.astype(np.float32).astype(np.float64))
    grid_momentum = [float((face.numpy().astype(np.float64) * w).sum()) for face, w in zip(faces_of(fields), weights)]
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
