"""Foam stage, dynamics: spray, surface foam and bubbles (kernels/foam_advect.py), domain and solids."""
import json

import numpy as np
import warp as wp

from foam_warp.foam.system import AIR_DRAG, BUBBLE_DRAG, BUBBLE_RISE, FoamSystem
from foam_warp.scene.objects import SolidConfig
from foam_warp.sim.solids import SolidSet
from test_foam import GRID, foam_config, uniform_fields
from test_foam_triangles import make_camera


def put_particles(system, x, v, device, lifetime=10.0):
    f = system.foam
    n = len(x)
    x_all = np.zeros((f.capacity, 3), np.float32)
    v_all = np.zeros((f.capacity, 3), np.float32)
    x_all[:n], v_all[:n] = x, v
    f.foam_x.assign(wp.array(x_all, dtype=wp.vec3, device=device))
    f.foam_v.assign(wp.array(v_all, dtype=wp.vec3, device=device))
    f.foam_lifetime.fill_(lifetime)
    f.foam_age.zero_()
    f.foam_id.assign(wp.array(np.arange(f.capacity), dtype=wp.int64, device=device))
    f.foam_count.assign(wp.array([n], dtype=wp.int32, device=device))


def test_spray_falls_bubbles_rise_surface_follows(device):
    system = FoamSystem(foam_config(max_particles=64), GRID, make_camera(), seed=0, device=device)
    fields = uniform_fields(GRID, device, fluid_below=0.5)
    x0 = np.array([[0.5, 0.9, 0.5], [0.5, 0.2, 0.5], [0.3, 0.53, 0.4]], np.float32)
    put_particles(system, x0, np.zeros_like(x0), device)
    dt, steps = 0.01, 10
    for _ in range(steps):
        system.advance(dt, fields, None, None)
    out = system.host_arrays()
    np.testing.assert_array_equal(out["kinds"], [0, 2, 1])
    # NumPy references of the three update rules
    vs, ys, vb, yb = 0.0, 0.9, 0.0, 0.2
    for _ in range(steps):
        vs = (vs - 9.81 * dt) / (1.0 + AIR_DRAG * dt)
        ys += vs * dt
        vb = BUBBLE_RISE + (vb - BUBBLE_RISE) * np.exp(-BUBBLE_DRAG * dt)
        yb += vb * dt
    x, v = out["positions"], out["velocities"]
    assert v[0, 1] < 0 and x[0, 1] < 0.9
    assert v[1, 1] > 0 and x[1, 1] > 0.2
    np.testing.assert_allclose([v[0, 1], x[0, 1], v[1, 1], x[1, 1]], [vs, ys, vb, yb], rtol=1e-4)
    np.testing.assert_allclose(x[2], x0[2], atol=1e-6)
    np.testing.assert_allclose(x[:, [0, 2]], x0[:, [0, 2]], atol=1e-6)


def test_surface_foam_follows_grid_velocity(device):
    system = FoamSystem(foam_config(max_particles=8), GRID, make_camera(), seed=0, device=device)
    fields = uniform_fields(GRID, device, u=(0.3, 0.0, -0.2), fluid_below=0.5)
    x0 = np.array([[0.3, 0.47, 0.4]], np.float32)
    put_particles(system, x0, np.zeros_like(x0), device)
    for _ in range(5):
        system.advance(0.02, fields, None, None)
    out = system.host_arrays()
    assert out["kinds"][0] == 1
    np.testing.assert_allclose(out["positions"][0], x0[0] + 0.1 * np.array([0.3, 0.0, -0.2]), atol=1e-5)
    np.testing.assert_allclose(out["velocities"][0], [0.3, 0.0, -0.2], atol=1e-6)


def test_foam_stays_in_domain(device):
    system = FoamSystem(foam_config(max_particles=8), GRID, make_camera(), seed=0, device=device)
    fields = uniform_fields(GRID, device)
    x0 = np.array([[0.02, 0.05, 0.98]], np.float32)
    put_particles(system, x0, np.array([[-5.0, -5.0, 5.0]], np.float32), device)
    for _ in range(5):
        system.advance(0.02, fields, None, None)
    x = system.host_arrays()["positions"]
    assert np.all(x >= 0.0) and np.all(x <= 1.0)


def test_a_step_past_a_wall_is_reflected_not_stopped_at_it(device):
    """Spray thrown at the walls ends as far inside as it would have gone past them (at most half a
    cell) with no velocity into them; clamped to the wall it would stay there."""
    system = FoamSystem(foam_config(max_particles=8), GRID, make_camera(), seed=0, device=device)
    fields = uniform_fields(GRID, device)
    dx, dt = GRID.dx, 0.02
    x0 = np.array([[0.02, 0.5, 0.98], [0.5, 0.01, 0.5]], np.float32)
    v0 = np.array([[-2.0, 0.0, 5.0], [0.0, -1.0, 0.0]], np.float32)
    put_particles(system, x0, v0, device)
    system.advance(dt, fields, None, None)
    out = system.host_arrays()
    # NumPy reference: the ballistic step, then the reflection at the walls less 1e-3 dx
    v = (v0 + np.array([0.0, -9.81, 0.0]) * dt) / (1.0 + AIR_DRAG * dt)
    x = free = x0 + v * dt
    lo, hi = 1e-3 * dx, 1.0 - 1e-3 * dx
    past_lo, past_hi = x < lo, x > hi
    x = np.where(past_lo, lo + np.minimum(lo - x, 0.5 * dx), x)
    x = np.where(past_hi, hi - np.minimum(x - hi, 0.5 * dx), x)
    v = np.where(past_lo, np.maximum(v, 0.0), np.where(past_hi, np.minimum(v, 0.0), v))
    assert past_lo[0, 0] and past_hi[0, 2] and past_lo[1, 1]
    assert lo - free[0, 0] < 0.5 * dx < free[0, 2] - hi   # one mirrored, one capped at half a cell
    np.testing.assert_allclose(out["positions"], x, atol=1e-6)
    np.testing.assert_allclose(out["velocities"], v, atol=1e-6)
    d = np.minimum(out["positions"] - lo, hi - out["positions"])
    assert np.all(d[past_lo | past_hi] > 0.1 * dx)


def test_no_foam_inside_solids(device, tmp_path):
    center, radius = np.array([0.5, 0.5, 0.5]), 0.2
    solid = SolidConfig.model_validate_json(json.dumps(
        {"name": "ball", "shape": "sphere", "center": center.tolist(), "radius": radius, "motion": {"type": "static"}}
    ))
    solids = SolidSet([solid], GRID, device, tmp_path)
    system = FoamSystem(foam_config(max_particles=512), GRID, make_camera(), seed=0, device=device)
    fields = uniform_fields(GRID, device, fluid_below=0.5)
    rng = np.random.default_rng(2)
    d = rng.normal(size=(300, 3))
    x0 = center + d / np.linalg.norm(d, axis=1, keepdims=True) * radius * rng.random((300, 1)) ** (1 / 3) * 0.95
    put_particles(system, x0.astype(np.float32), np.zeros((300, 3), np.float32), device)
    sim_time = wp.zeros(1, dtype=float, device=device)
    system.advance(0.01, fields, solids, sim_time)
    x = system.host_arrays()["positions"]
    assert len(x) == 300
    assert np.all(np.linalg.norm(x - center, axis=1) >= radius - 1e-4)
