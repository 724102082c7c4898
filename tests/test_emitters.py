"""Fluid seeding of blocks and continuous emitters (rates, windows, capacity, ids, motion)."""
import math
from types import SimpleNamespace as NS

import numpy as np
import pytest
import warp as wp

from foam_warp.sim.emitters import EmitterSet, seed_blocks
from foam_warp.sim.grid import Grid
from foam_warp.sim.solids import SolidSet

GRID = Grid.from_domain((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), 16)


def make_water(capacity, device, count=0, next_id=0):
    """Arrays with WaterState's names (the FLIP helper owns the class)."""
    return NS(
        particle_x=wp.zeros(capacity, dtype=wp.vec3, device=device),
        particle_v=wp.zeros(capacity, dtype=wp.vec3, device=device),
        particle_affine=wp.zeros(capacity, dtype=wp.mat33, device=device),
        particle_id=wp.full(capacity, -1, dtype=wp.int64, device=device),
        particle_count=wp.array([count], dtype=wp.int32, device=device),
        next_id=wp.array([next_id], dtype=wp.int64, device=device),
        capacity=capacity,
    )


def run(emitters, water, dt, steps, t0=0.0):
    """Steps the emitters with a device clock; returns the live count after each step."""
    sim_time = wp.array([t0], dtype=float, device=water.particle_x.device)
    substep_dt = wp.array([dt], dtype=float, device=water.particle_x.device)
    counts = []
    for s in range(steps):
        sim_time.assign([t0 + s * dt])
        emitters.emit(sim_time, substep_dt, dt, water)
        counts.append(int(water.particle_count.numpy()[0]))
    return counts


def totals(em):
    """The emitters' device counters (the solver gathers them into its frame statistics)."""
    return {"emitted": int(em.emit_total.numpy()[0]), "dropped": int(em.emit_dropped.numpy()[0])}


def live(water):
    n = int(water.particle_count.numpy()[0])
    return water.particle_x.numpy()[:n], water.particle_v.numpy()[:n], water.particle_id.numpy()[:n]


def nozzle(**kw):
    base = dict(shape="nozzle", center=(0.5, 0.7, 0.5), radius=0.06, size=None, direction=None,
                velocity=(0.0, -1.5, 0.0), rate=2.0e-3, start=0.0, stop=None, motion=None)
    base.update(kw)
    return NS(**base)


def test_seed_grid_aligned_box_count_and_determinism():
    block = NS(shape="box", lower=(0.125, 0.0, 0.25), upper=(0.5, 0.375, 0.75), center=None, radius=None)
    cells = 6 * 6 * 8
    a = seed_blocks([block], GRID, 8, seed=3)
    assert a.shape == (8 * cells, 3) and a.dtype == np.float32
    assert np.all(a >= np.array(block.lower) - 1e-6) and np.all(a <= np.array(block.upper) + 1e-6)
    np.testing.assert_array_equal(a, seed_blocks([block], GRID, 8, seed=3))
    assert not np.array_equal(a, seed_blocks([block], GRID, 8, seed=4))
    # Stratified: each of the 2x2x2 sub-cells of every cell holds exactly one particle.
    sub = np.floor((a - GRID.lower) / (GRID.dx / 2)).astype(int)
    assert len(np.unique(sub, axis=0)) == len(a)
    # Any other count is uniform per cell, still exactly ppc per cell; overlapping blocks don't double up.
    b = seed_blocks([block, block], GRID, 5, seed=3)
    assert b.shape == (5 * cells, 3)
    _, per_cell = np.unique(np.floor((b - GRID.lower) / GRID.dx).astype(int), axis=0, return_counts=True)
    assert np.all(per_cell == 5)


def test_seed_sphere_volume_and_solids(device):
    block = NS(shape="sphere", center=(0.5, 0.5, 0.5), radius=0.3, lower=None, upper=None)
    pts = seed_blocks([block], GRID, 8, seed=0)
    assert np.all(np.linalg.norm(pts - 0.5, axis=1) <= 0.3 + 1e-6)
    expected = 8 * (4.0 / 3.0 * np.pi * 0.3**3) / GRID.dx**3
    assert abs(len(pts) - expected) < 0.02 * expected
    solids = SolidSet([NS(name="b", shape="box", center=(0.5, 0.5, 0.5), size=(0.25, 0.25, 0.25), motion=None)], GRID, device)
    kept = seed_blocks([block], GRID, 8, seed=0, solids=solids)
    assert np.all(solids.query(kept, 0.0)[0] >= 0.0)
    removed = len(pts) - len(kept)
    assert removed == 8 * 4**3  # the grid-aligned box covers 4^3 cells
    # The same candidates are generated: the kept points are the sphere's points outside the box.
    outside = np.any(np.abs(pts - 0.5) > 0.125, axis=1)
    np.testing.assert_array_equal(kept, pts[outside])


def test_nozzle_rate_exact_over_steps(device):
    ppc, dt, steps = 8, 0.004, 40
    em = EmitterSet([nozzle(rate=3.0e-2)], GRID, ppc, seed=1, device=device)
    water = make_water(20000, device, count=10, next_id=100)
    counts = run(em, water, dt, steps)
    rate = 3.0e-2 * ppc / GRID.dx**3
    for s, c in enumerate(counts):
        assert c - 10 == math.floor(rate * dt * (s + 1) + 1e-6)
    x, v, ids = live(water)
    new = slice(10, None)
    np.testing.assert_array_equal(ids[new], np.arange(100, 100 + counts[-1] - 10))
    assert int(water.next_id.numpy()[0]) == 100 + counts[-1] - 10
    np.testing.assert_allclose(v[new], np.tile([0.0, -1.5, 0.0], (counts[-1] - 10, 1)))
    # On the disc of radius 0.06 facing down, moved on by at most |v| dt.
    r = np.hypot(x[new, 0] - 0.5, x[new, 2] - 0.5)
    assert r.max() <= 0.06 + 1e-6
    depth = 0.7 - x[new, 1]
    assert depth.min() >= -1e-6 and depth.max() <= 1.5 * dt + 1e-6
    assert em.max_particles(steps * dt) >= counts[-1] - 10
    assert totals(em) == {"emitted": counts[-1] - 10, "dropped": 0}


def test_start_stop_window(device):
    ppc, dt = 8, 0.01
    em = EmitterSet([nozzle(start=0.035, stop=0.0875, rate=1.0e-2)], GRID, ppc, seed=1, device=device)
    water = make_water(5000, device)
    counts = run(em, water, dt, 15)
    rate = 1.0e-2 * ppc / GRID.dx**3
    assert counts[2] == 0  # [0.02, 0.03) is before the start
    for s, c in enumerate(counts):
        window = max(0.0, min(0.0875, (s + 1) * dt) - 0.035)
        assert abs(c - rate * window) < 1.0 + 1e-6
    assert counts[-1] == counts[9] == math.floor(rate * (0.0875 - 0.035) + 1e-6)


def test_capacity_caps_and_counts_drops(device):
    configs = [nozzle(rate=2.0e-2), nozzle(center=(0.3, 0.7, 0.3), shape="sphere", radius=0.05, rate=2.0e-2)]
    em = EmitterSet(configs, GRID, 8, seed=2, device=device)
    water = make_water(1000, device, count=900, next_id=5)
    counts = run(em, water, 0.01, 10)
    total = 2 * math.floor(2.0e-2 * 8 / GRID.dx**3 * 0.1 + 1e-6)
    assert total > 100
    assert counts[-1] == 1000
    assert totals(em) == {"emitted": 100, "dropped": total - 100}
    _, _, ids = live(water)
    np.testing.assert_array_equal(ids[900:], np.arange(5, 105))


def test_box_and_sphere_fill_their_shapes(device):
    box = NS(shape="box", center=(0.3, 0.6, 0.4), size=(0.2, 0.1, 0.3), radius=None, direction=None,
             velocity=(0.0, 0.0, 0.0), rate=0.5, start=0.0, stop=None, motion=None)
    sphere = NS(shape="sphere", center=(0.7, 0.4, 0.6), radius=0.12, size=None, direction=None,
                velocity=(0.0, 0.0, 0.0), rate=0.5, start=0.0, stop=None, motion=None)
    em = EmitterSet([box, sphere], GRID, 8, seed=3, device=device)
    water = make_water(10000, device)
    run(em, water, 0.01, 5)
    x, _, ids = live(water)
    assert len(np.unique(ids)) == len(ids)
    in_box = np.all(np.abs(x - [0.3, 0.6, 0.4]) <= np.array([0.1, 0.05, 0.15]) + 1e-6, axis=1)
    in_ball = np.linalg.norm(x - [0.7, 0.4, 0.6], axis=1) <= 0.12 + 1e-6
    assert np.all(in_box | in_ball)
    n = 2 * math.floor(0.5 * 8 / GRID.dx**3 * 0.05 + 1e-6)
    assert len(x) == n and in_box.sum() == n // 2
    # Uniform in the volume: the mean lies near the centre and the radial distribution of the ball is r^2.
    np.testing.assert_allclose(x[in_box].mean(axis=0), [0.3, 0.6, 0.4], atol=0.01)
    r = np.linalg.norm(x[in_ball] - [0.7, 0.4, 0.6], axis=1) / 0.12
    assert abs(np.mean(r**3) - 0.5) < 0.05


def test_same_seed_same_particles(device):
    runs = []
    for seed in (7, 7, 8):
        em = EmitterSet([nozzle()], GRID, 8, seed=seed, device=device)
        water = make_water(4000, device)
        run(em, water, 0.005, 4)
        runs.append(live(water)[0])
    np.testing.assert_array_equal(runs[0], runs[1])
    assert runs[0].shape == runs[2].shape and not np.array_equal(runs[0], runs[2])


def test_rotating_emitter_turns_its_velocity(device):
    omega, dt, steps = 3.0, 0.01, 30
    cfg = nozzle(center=(0.5, 0.5, 0.5), velocity=(1.0, 0.0, 0.0), radius=0.03, rate=5.0e-2,
                 motion=NS(type="rotate", axis=(0.0, 1.0, 0.0), pivot=(0.5, 0.5, 0.5), angular_velocity=omega))
    em = EmitterSet([cfg], GRID, 8, seed=4, device=device)
    water = make_water(5000, device)
    counts = [0] + run(em, water, dt, steps)
    x, v, _ = live(water)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose(v[:, 1], 0.0, atol=1e-6)
    for s in range(steps):
        vs = v[counts[s] : counts[s + 1]]
        # Rotation about +y by angle a takes (1, 0, 0) to (cos a, 0, -sin a).
        angle = np.unwrap(np.arctan2(-vs[:, 2], vs[:, 0]))
        lo, hi = omega * s * dt, omega * (s + 1) * dt
        wrapped = (angle - lo + np.pi) % (2 * np.pi) - np.pi + lo
        assert np.all(wrapped >= lo - 1e-4) and np.all(wrapped <= hi + 1e-4)
    # The nozzle disc turns with the emitter: particles lie in the plane through the pivot normal to v.
    along = np.einsum("ij,ij->i", x - 0.5, v)
    assert along.min() >= -1e-5 and along.max() <= dt + 1e-5


@wp.kernel
def advance_clock(dt: wp.array[float], sim_time: wp.array[float]):
    sim_time[0] = sim_time[0] + dt[0]


def _emission_push_out_run(device, graph: bool):
    """40 steps of a nozzle emitting inside a rotating paddle, pushed out each step: eagerly, or
    one eager step, one captured (recording runs nothing) and 39 graph replays."""
    solids = SolidSet([NS(name="paddle", shape="box", center=(0.5, 0.3, 0.5), size=(0.3, 0.1, 0.3),
                          motion=NS(type="rotate", axis=(0.0, 1.0, 0.0), pivot=(0.5, 0.3, 0.5), angular_velocity=2.0))],
                      GRID, device)
    em = EmitterSet([nozzle(center=(0.5, 0.32, 0.5), rate=3.0e-2, velocity=(0.0, -0.5, 0.0))], GRID, 8, seed=1,
                    device=device)
    water = make_water(20000, device)
    sim_time = wp.zeros(1, dtype=float, device=device)
    dt = 0.004
    substep_dt = wp.array([dt], dtype=float, device=device)

    def step():
        em.emit(sim_time, substep_dt, dt, water)
        solids.push_out(sim_time, water.particle_x, water.particle_v, water.particle_count)
        wp.launch(advance_clock, dim=1, inputs=[substep_dt], outputs=[sim_time], device=device)

    if graph:
        step()
        with wp.ScopedCapture(device) as capture:
            step()
        for _ in range(39):
            wp.capture_launch(capture.graph)
    else:
        for _ in range(40):
            step()
    return solids, water, dt


def test_emission_and_push_out_capture_in_a_cuda_graph(device):
    if not wp.get_device(device).is_cuda:
        pytest.skip("CUDA graphs exist on CUDA devices only")
    solids, water, dt = _emission_push_out_run(device, graph=True)
    rate = 3.0e-2 * 8 / GRID.dx**3
    assert int(water.particle_count.numpy()[0]) == math.floor(rate * dt * 40 + 1e-6)
    x, v, ids = live(water)
    assert len(np.unique(ids)) == len(ids)
    # The nozzle sits inside the paddle: every particle was pushed out, onto the paddle's faces.
    sd = solids.query(x, 39 * dt)[0]
    assert np.all(sd >= 0.0) and np.all(sd < 0.5 * GRID.dx)
    # The replayed graph does what the same steps do eagerly.
    _, eager, _ = _emission_push_out_run(device, graph=False)
    xe, ve, ide = live(eager)
    np.testing.assert_array_equal(ids, ide)
    np.testing.assert_allclose(x, xe, atol=1e-6)
    np.testing.assert_allclose(v, ve, atol=1e-5)


def test_emission_inside_a_solid_is_pushed_out(device):
    solids, water, dt = _emission_push_out_run(device, graph=False)
    x, _, _ = live(water)
    assert len(x) == math.floor(3.0e-2 * 8 / GRID.dx**3 * dt * 40 + 1e-6)
    sd = solids.query(x, 39 * dt)[0]
    assert np.all(sd >= 0.0) and np.all(sd < 0.5 * GRID.dx)


def test_scene_file_models(device):
    """The schema's models (not namespaces) drive solids, seeding and emitters."""
    from pathlib import Path

    from foam_warp.scene.loader import load_scene

    scenes = Path(__file__).resolve().parents[1] / "scenes"
    corridor = load_scene(scenes / "u_corridor.yaml")
    d = corridor.domain
    grid = Grid.from_domain(d.lower, d.upper, 24)
    solids = SolidSet(corridor.solids, grid, device, scenes)
    pts = seed_blocks(corridor.fluid.blocks, grid, 8, corridor.seed, solids)
    assert len(pts) > 0 and np.all(solids.query(pts, 0.0)[0] >= 0.0)
    # The divider's mid-plane (local z = 0) is solid, the corridor's centre line is not.
    c = np.array(corridor.solids[0].center)
    phi = solids.query(c + np.array([[-0.2, 0.1, 0.0], [-0.2, 0.1, 0.12]]), 0.0)[0]
    assert phi[0] < 0 < phi[1]

    pour = load_scene(scenes / "rotating_emitter.yaml")
    em = EmitterSet(pour.emitters, Grid.from_domain(pour.domain.lower, pour.domain.upper, 16), 4, pour.seed, device)
    water = make_water(2000, device)
    run(em, water, 0.01, 3)
    _, v, _ = live(water)
    assert len(v) > 0
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), np.linalg.norm([1.6, -0.4, 0.0]), rtol=1e-5)
