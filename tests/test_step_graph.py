"""One graph per step: the device substep count against the host formula, the step's device
clocks, the frame statistics' single copy, the stage clock, and (on CUDA) a captured step
against the same step run eagerly."""
import math
import warnings

import numpy as np
import pytest
import warp as wp

from foam_warp.kernels import substeps
from foam_warp.stage_clock import StageClock

from test_flip_solver import live, make_scene

CUDA = ["cuda:0"] if wp.is_cuda_available() else []


def host_count(speed, emitter_speed, gravity_norm, dt, cfl, dx, cap):
    """The host formula of the substep count (what the solver computed before it moved to the device)."""
    bound = max(float(np.float32(speed)), emitter_speed) + gravity_norm * dt
    return int(min(max(math.ceil(dt * bound / (cfl * dx)), 1), cap))


def test_plan_substeps_matches_host_formula(device):
    rng = np.random.default_rng(3)
    out_n = wp.zeros(1, dtype=wp.int32, device=device)
    left = wp.zeros(1, dtype=wp.int32, device=device)
    h = wp.zeros(1, dtype=float, device=device)
    speed = wp.zeros(1, dtype=float, device=device)
    cases = [(0.0, 0.0, 0.0, 0.02, 1.0, 0.1), (5.0, 0.0, 0.0, 0.05, 0.5, 0.125), (500.0, 0.0, 9.81, 0.05, 0.5, 0.125)]
    for _ in range(200):
        cases.append((float(rng.exponential(3.0)), float(rng.choice([0.0, rng.uniform(0, 4)])), float(rng.uniform(0, 12)),
                      float(rng.uniform(1e-3, 0.05)), float(rng.uniform(0.2, 5.0)), float(rng.uniform(0.004, 0.1))))
    for v, e, g, dt, cfl, dx in cases:
        speed.fill_(v)
        substeps.plan_substeps(speed, e, g * dt, dt, cfl * dx, 64, out_n, left, h)
        n = host_count(v, e, g, dt, cfl, dx, 64)
        assert int(out_n.numpy()[0]) == n and int(left.numpy()[0]) == n
        # The substep length is the host's float64 dt / n rounded to float32, bit for bit.
        assert h.numpy()[0] == np.float32(dt / n)
    for bad in (math.inf, math.nan):
        speed.fill_(bad)
        substeps.plan_substeps(speed, 0.0, 0.0, 0.02, 0.02, 64, out_n, left, h)
        assert int(out_n.numpy()[0]) == 64


def test_step_clocks_and_substep_record(device):
    from foam_warp.sim.solver import FlipSolver

    dt = 0.02
    scene = make_scene((1, 1, 1), 8, [((0.25, 0.5, 0.25), (0.75, 0.75, 0.75))], dt, time={"cfl": 0.05})
    solver = FlipSolver(scene, device)
    counts = []
    for _ in range(5):
        counts.append(solver.substep_count(dt))
        solver.step(dt)
    # The float64 step clock adds dt exactly as the host clock does; the substep clock is its float32.
    assert solver.step_clock.numpy()[0] == solver.time == sum([dt] * 5)
    stats = solver.frame_stats()
    assert stats["substeps"] == counts and counts[0] < counts[-1]  # the blob falls faster
    assert len(stats["pressure_iterations"]) == sum(counts)
    assert solver.frame_stats()["substeps"] == [] and solver.frame_stats()["pressure_iterations"] == []
    solver.time = 0.25  # a restart sets both clocks
    solver.step(dt)
    assert solver.step_clock.numpy()[0] == solver.time == 0.25 + dt
    assert solver.sim_time.numpy()[0] == pytest.approx(0.25 + dt, rel=1e-6)


def test_substep_record_overflow_warns(device, monkeypatch):
    from foam_warp.sim import solver as solver_module

    monkeypatch.setattr(solver_module, "STEP_RECORD", 2)
    dt = 0.02
    scene = make_scene((1, 1, 1), 8, [((0, 0, 0), (1, 0.5, 1))], dt)
    solver = solver_module.FlipSolver(scene, device)
    for _ in range(3):
        solver.step(dt)
    with pytest.warns(RuntimeWarning, match="3 steps"):
        stats = solver.frame_stats()
    assert len(stats["substeps"]) == 2 and len(stats["pressure_iterations"]) == 3


@pytest.mark.parametrize("profile", [False, True])
def test_stage_clock_totals(device, profile):
    clock = StageClock(device, profile=profile)
    a = wp.zeros(1 << 16, dtype=float, device=device)
    for _ in range(3):
        with clock("fill"):
            a.fill_(1.0)
        with clock("zero"):
            a.zero_()
    clock.flush()
    summary = clock.summary()
    assert list(summary) == ["fill", "zero"]
    assert all(s["calls"] == 3 and s["total_ms"] >= 0.0 for s in summary.values())
    assert clock.use_events == (wp.get_device(device).is_cuda and not profile)


def tiny_simulation(device, profile=False):
    from foam_warp.scene.loader import load_scene
    from foam_warp.simulation import Simulation

    path = "scenes/rotating_emitter.yaml"
    sets = ["domain.resolution=16", "screen.resolution=[48,36]", "denoiser.kind=adaptive", "foam.max_particles=5000",
            "time.cfl=0.1", "time.frames=2", "foam.rate=1.0e7", "foam.acceleration=[0, 0]",
            "foam.curvature=[0, 0]", "foam.weber=[0, 0]"]
    return Simulation(load_scene(path, sets), path, device=device, write_outputs=False, profile=profile)


def test_profile_gives_the_same_frames():
    """--profile only adds synchronisation: the same state, the same stages."""
    runs = []
    for profile in (False, True):
        sim = tiny_simulation("cpu", profile)
        for _ in range(2):
            sim.advance_frame()
        assert int(sim.foam.foam.foam_count.numpy()[0]) > 0
        runs.append((*live(sim.solver), sim.foam.foam.foam_x.numpy().copy(), sim.clock.summary()))
    for a, b in zip(runs[0][:3], runs[1][:3]):
        np.testing.assert_array_equal(a, b)
    assert list(runs[0][3]) == list(runs[1][3])
    steps = runs[0][3]["flip_step"]["calls"]
    assert steps == runs[1][3]["flip_step"]["calls"] == sim.steps_per_frame * 2
    # The foam advances once per frame interval (all of its steps in one stage call).
    assert runs[0][3]["foam_advect"]["calls"] == runs[1][3]["foam_advect"]["calls"] == 2


@pytest.mark.parametrize("device", CUDA)
def test_captured_step_equals_eager_step(device):
    """A step replayed as one CUDA graph (substep loop, emitters, moving solid) matches the same
    steps launched eagerly, and the graph captured without any host read (a read fails a capture)."""
    from foam_warp.sim.solver import FlipSolver

    dt = 1.0 / 60.0
    box = {"name": "paddle", "shape": "box", "center": [0.5, 0.2, 0.25], "size": [0.3, 0.3, 0.1],
           "motion": {"type": "rotate", "axis": [0, 1, 0], "angular_velocity": 4.0}}
    emitter = {"shape": "nozzle", "center": [0.5, 0.45, 0.25], "radius": 0.05, "velocity": [0.5, -1.0, 0.0],
               "rate": 0.01}
    scene = make_scene((1.0, 0.5, 0.5), 16, [((0, 0, 0), (1.0, 0.2, 0.5))], dt, solids=[box], emitters=[emitter],
                       time={"cfl": 0.3})
    results = []
    for graphs in (True, False):
        solver = FlipSolver(scene, device)
        if not solver.graphs.supported:
            pytest.skip("no conditional CUDA graph nodes (CUDA 12.4+ driver needed)")
        solver.graphs.enabled = graphs
        for _ in range(6):
            solver.step(dt)
        stats = solver.frame_stats()
        results.append((*live(solver), stats))
        if graphs:
            assert len(solver.graphs) == 1  # the first step warmed up, the second captured
    (xa, va, sa), (xb, vb, sb) = results
    assert sa["substeps"] == sb["substeps"] and max(sa["substeps"]) >= 2
    assert sa["particle_count"] == sb["particle_count"] > 0 and sa["emitted"] == sb["emitted"] > 0
    # P2G's float atomics sum in a different order from run to run: agreement to float noise.
    np.testing.assert_allclose(xa, xb, atol=1e-4)
    np.testing.assert_allclose(va, vb, atol=1e-3)


@pytest.mark.parametrize("device", CUDA)
def test_captured_frame_with_foam_equals_eager(device):
    """The whole frame loop on CUDA, the foam interval's field rebuild and advection as graphs,
    against eager launches."""
    runs = []
    for graphs in (True, False):
        sim = tiny_simulation(device)
        if not sim.solver.graphs.supported:
            pytest.skip("no conditional CUDA graph nodes (CUDA 12.4+ driver needed)")
        sim.solver.graphs.enabled = graphs
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            records = [sim.advance_frame() for _ in range(2)]
        # One graph for every step, one for the foam field rebuild, one for the frame's foam advection.
        assert len(sim.solver.graphs) == (3 if graphs else 0)
        runs.append((*live(sim.solver), records, int(sim.foam.foam.foam_count.numpy()[0])))
    (xa, _, ra, fa), (xb, _, rb, fb) = runs
    assert [r["substeps"] for r in ra] == [r["substeps"] for r in rb]
    np.testing.assert_allclose(xa, xb, atol=1e-4)
    assert fa > 0 and abs(fa - fb) <= 0.05 * fb


def test_a_failed_capture_falls_back_to_eager_launches(monkeypatch, capsys):
    """A capture the driver refuses warns once and runs the work eagerly from then on."""
    from foam_warp.sim import graph as graph_module

    class RefusedCapture:
        def __init__(self, *args, **kwargs):
            pass

        def __enter__(self):
            raise RuntimeError("conditional nodes not supported")

        def __exit__(self, *exc):
            return False

    monkeypatch.setattr(graph_module.wp, "ScopedCapture", RefusedCapture)
    cache = graph_module.GraphCache("cpu")
    cache.supported = cache.enabled = True  # pretend: the CPU never captures
    calls = []
    for _ in range(3):
        cache.run(("step", 0.01), lambda: calls.append(1))
    assert len(calls) == 3 and not cache.enabled and len(cache) == 0
    err = capsys.readouterr().err
    assert err.count("warning: CUDA graph capture of step failed") == 1 and "running without graphs" in err
