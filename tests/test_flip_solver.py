"""The FLIP solver against physical invariants: CFL substeps, free fall, rest, conservation,
solids, stirring, capacity and its stage list."""
import numpy as np
import pytest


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
