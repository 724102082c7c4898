"""The writer thread and host snapshots (foam_warp.io.writer), the frame records and the blow-up
guard's checks (foam_warp.guard)."""
import collections
import threading
import time
import warnings

import numpy as np
import pytest
import warp as wp

from foam_warp.io import manifest
from foam_warp.io.writer import BackgroundWriter, HostSnapshots, WriterError
from tiny_scenes import TANK


def test_jobs_run_in_order_on_one_thread_and_close_joins():
    seen, threads = [], set()
    w = BackgroundWriter(depth=2)

    def job(k):
        time.sleep(0.002 * (k % 3))
        seen.append(k)
        threads.add(threading.current_thread().name)

    for k in range(20):
        w.submit(job, k)
    w.close()
    assert seen == list(range(20))
    assert threads == {"foam_warp-writer"}
    w.close()                        # idempotent
    with pytest.raises(RuntimeError):
        w.submit(job, 99)


def test_queue_is_bounded():
    release = threading.Event()
    w = BackgroundWriter(depth=2)
    w.submit(release.wait)           # the thread holds this one
    w.submit(lambda: None)
    w.submit(lambda: None)           # the queue is now full
    t = threading.Thread(target=w.submit, args=(lambda: None,))
    t.start()
    t.join(timeout=0.3)
    assert t.is_alive()              # a fourth submit waits for the writer
    release.set()
    t.join(timeout=5)
    assert not t.is_alive()
    w.close()


def test_error_is_raised_on_the_submitting_thread_and_later_jobs_are_dropped():
    done, released = [], []
    w = BackgroundWriter(depth=2)

    def fail():
        raise OSError(28, "No space left on device")

    w.submit(fail, on_done=lambda: released.append("a"))
    w.submit(done.append, 1, on_done=lambda: released.append("b"))
    with pytest.raises(WriterError, match="No space left") as info:
        for _ in range(100):
            w.submit(done.append, 2)
            time.sleep(0.01)
    assert isinstance(info.value.__cause__, OSError)
    with pytest.raises(WriterError):
        w.close()
    assert done == [] and released == ["a", "b"]   # snapshots go back even when a job is dropped


def test_idle_work_runs_on_the_writer_thread_between_jobs_and_its_error_is_the_writers():
    calls = []
    w = BackgroundWriter(idle=lambda: calls.append(threading.current_thread().name))
    deadline = time.monotonic() + 10
    while len(calls) < 2 and time.monotonic() < deadline:   # no job: the idle callback runs every poll
        time.sleep(0.02)
    w.submit(lambda: None)
    w.close()
    assert len(calls) >= 2 and set(calls) == {"foam_warp-writer"}

    def fail():
        raise OSError(5, "Input/output error")
    w = BackgroundWriter(idle=fail)
    deadline = time.monotonic() + 10
    while not w.failed and time.monotonic() < deadline:
        time.sleep(0.02)
    assert w.stopped                 # the error stopped it (its thread waits only for close)
    with pytest.raises(WriterError, match="Input/output error"):
        w.close()


def test_snapshots_copy_the_device_state(device):
    src = wp.array(np.arange(30, dtype=np.float32).reshape(10, 3), dtype=wp.vec3, device=device)
    image = wp.array(np.arange(24, dtype=np.uint8).reshape(2, 4, 3), dtype=wp.uint8, device=device)
    snaps = HostSnapshots({"x": src, "rgb": image}, device, slots=2)
    w = BackgroundWriter()
    a = snaps.acquire(w)
    a.fill({"x": (src, 4), "rgb": (image, None)}, device)
    src.fill_(wp.vec3(-1.0, -1.0, -1.0))         # the next frame overwrites the device arrays
    image.zero_()
    np.testing.assert_array_equal(a.view("x"), np.arange(12, dtype=np.float32).reshape(4, 3))
    np.testing.assert_array_equal(a.view("rgb"), np.arange(24, dtype=np.uint8).reshape(2, 4, 3))
    b = snaps.acquire(w)
    assert b is not a and b.buffers["x"].device == wp.get_device("cpu")
    assert b.buffers["x"].pinned == wp.get_device(device).is_cuda
    snaps.release(a)
    assert snaps.acquire(w) is a
    w.close()


def test_records_append_and_skip_a_torn_line(tmp_path):
    path = tmp_path / manifest.RECORDS
    for f in (1, 2, 3):
        manifest.append_record(path, {"frame": f, "residual": np.float32(1.5), "bad": float("nan")})
    assert [r["frame"] for r in manifest.read_records(path)] == [1, 2, 3]
    assert manifest.read_records(path)[0] == {"frame": 1, "residual": 1.5, "bad": "NaN"}
    with open(path, "a") as f:
        f.write('{"frame": 4, "resi')           # a killed append
    assert [r["frame"] for r in manifest.read_records(path)] == [1, 2, 3]
    assert [r["frame"] for r in manifest.keep_records(path, 2)] == [1, 2]
    assert path.read_text().count("\n") == 2 and manifest.read_records(tmp_path / "absent") == []


def test_guard_stops_on_non_finite_or_fast_water_and_reports_the_cap_once(tmp_path, device):
    from foam_warp.guard import SPEED_FACTOR, BlowUp, BlowUpGuard
    from foam_warp.scene.loader import load_scene
    from foam_warp.sim.solver import MAX_SUBSTEPS, FlipSolver

    (tmp_path / "tank.yaml").write_text(TANK)
    scene = load_scene(tmp_path / "tank.yaml", [])
    solver = FlipSolver(scene, device)
    solver.step(0.02)
    guard = BlowUpGuard(scene, solver, None, 1 / 25, 1 / 50)
    assert guard.bound == pytest.approx(SPEED_FACTOR * max(guard.terms.values()))
    assert guard.terms["substep_cap"] == pytest.approx(MAX_SUBSTEPS * scene.time.cfl * solver.grid.dx * 50)
    guard.measure()
    health = guard.read()
    n = int(solver.water.particle_count.numpy()[0])
    v = np.linalg.norm(solver.water.particle_v.numpy()[:n], axis=1)
    assert v.max() > 0 and health["max_water_speed"] == pytest.approx(v.max(), rel=1e-6)
    assert not health["water_nonfinite"]

    ok = {"frame": 5, **health, "substeps": [1, 2]}
    guard.check(ok)
    with pytest.raises(BlowUp, match="frame 5: water speed") as info:
        guard.check(dict(ok, max_water_speed=2 * guard.bound))
    assert info.value.quantity == "water speed" and info.value.frame == 5
    x = solver.water.particle_x.numpy()
    x[3, 1] = np.nan
    solver.water.particle_x.assign(x)
    guard.measure()
    with pytest.raises(BlowUp, match="not finite"):
        guard.check({"frame": 6, **guard.read(), "substeps": [1]})
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        guard.check(dict(ok, substeps=[MAX_SUBSTEPS] * 2))
        guard.check(dict(ok, frame=6, substeps=[MAX_SUBSTEPS] * 2))
        guard.check(dict(ok, frame=7, substeps=[MAX_SUBSTEPS, 3]))
    assert len(caught) == 1 and "substep cap" in str(caught[0].message)



def test_layer_workers_are_half_the_cpus_from_2_to_8_on_a_gpu(monkeypatch):
    from foam_warp.io import frame_output

    monkeypatch.delenv("FOAM_WARP_LAYER_WORKERS", raising=False)
    for cpus, workers in ((2, 2), (5, 2), (12, 6), (16, 8), (128, 8)):
        monkeypatch.setattr(frame_output.os, "sched_getaffinity", lambda pid, n=cpus: set(range(n)), raising=False)
        assert frame_output.layer_workers("cuda:0") == workers
        assert frame_output.layer_workers("cpu") == 0


def test_layer_worker_processes_write_the_same_frames(tmp_path, monkeypatch):
    """The CUDA path (frame layers in worker processes, published in order), run on the CPU."""
    from pxr import Sdf

    from foam_warp.io import frame_output
    from foam_warp.scene.errors import UserError
    from foam_warp.scene.loader import load_scene
    from foam_warp.simulation import Simulation

    scene_path = tmp_path / "tank.yaml"
    scene_path.write_text(TANK)
    layers = {}
    for workers in (0, 2):
        monkeypatch.setenv("FOAM_WARP_LAYER_WORKERS", str(workers))
        out = tmp_path / f"w{workers}"
        # a checkpoint every frame: each waits for its frame's layer without holding up the next frames
        sim = Simulation(load_scene(scene_path, [f"output.dir={out}", "output.checkpoint_every=1"]),
                         scene_path=scene_path, device="cpu")
        sim.run()
        recs = manifest.read_records(out / manifest.RECORDS)
        assert [r["frame"] for r in recs] == list(range(1, 7))
        assert [p.name for p in (out / "checkpoints").iterdir()] == ["0006.npz"]
        assert Sdf.Layer.OpenAsAnonymous(str(out / "tank.usda")).endTimeCode == 6
        layers[workers] = [Sdf.Layer.OpenAsAnonymous(str(out / "frames" / f"{f:04d}.usdc")) for f in range(1, 7)]
    from foam_warp.io import shm

    monkeypatch.setattr(shm, "shared_memory_room", lambda: 0)     # a full /dev/shm: written here instead
    sim = Simulation(load_scene(scene_path, [f"output.dir={tmp_path / 'full'}"]), scene_path=scene_path, device="cpu")
    with pytest.warns(RuntimeWarning, match="no shared memory"):
        sim.run()
    assert [r["frame"] for r in manifest.read_records(tmp_path / "full" / manifest.RECORDS)] == list(range(1, 7))
    monkeypatch.setenv("FOAM_WARP_LAYER_WORKERS", "many")
    with pytest.raises(UserError, match="FOAM_WARP_LAYER_WORKERS"):
        frame_output.layer_workers(wp.get_device("cpu"))
    path = Sdf.Path("/World/Water.positions")
    for a, b in zip(layers[0], layers[2]):
        t = a.ListTimeSamplesForPath(path)
        assert t == b.ListTimeSamplesForPath(path) and len(t) == 1
        assert np.array_equal(np.asarray(a.QueryTimeSample(path, t[0])), np.asarray(b.QueryTimeSample(path, t[0])))


def test_loop_benchmark_cases_run(tmp_path):
    """benchmarks.loop_cases at toy size: the figures exist and are positive."""
    from benchmarks import loop_cases

    flat = loop_cases.bench_flat(frames=40, window=10, out_dir=str(tmp_path))
    assert flat["early"]["frames"] == [11, 20] and flat["late"]["frames"] == [31, 40]
    assert flat["frame_ratio_late_early"] > 0 and flat["parts"]["root"]["late_ms"] > 0
    out = loop_cases.bench_outputs("cpu", "dam_break", 5, ["domain.resolution=12", "screen.resolution=[40, 30]",
                                                           "denoiser.kind=none", "foam.max_particles=2000"],
                                   out_dir=str(tmp_path))
    assert out["on"]["writer_ms_median"] > 0 and out["off"]["writer_ms_median"] == 0
    assert out["ratio_on_off"] > 0 and out["on"]["particles"] == out["off"]["particles"]


@pytest.mark.skipif(not wp.is_cuda_available(), reason="needs CUDA")
def test_cuda_writer_reads_a_snapshot_while_the_simulation_thread_captures_a_graph():
    """The writer thread waits for a snapshot's copies while the simulation's thread captures
    its step graph (found on an H200: ``wp.synchronize_event`` refuses during any capture)."""
    device = "cuda:0"
    src = wp.array(np.arange(4096, dtype=np.float32), device=device)
    other = wp.zeros(4096, dtype=float, device=device)
    snapshots = HostSnapshots({"a": src}, device, slots=1)
    writer = BackgroundWriter()
    snap = snapshots.acquire(writer)
    snap.fill({"a": (src, None)}, device)
    got, errors = {}, []

    def read():
        try:
            got["a"] = snap.view("a").copy()
        except BaseException as e:  # noqa: BLE001
            errors.append(e)

    with wp.ScopedCapture(device):
        other.zero_()
        reader = threading.Thread(target=read)
        reader.start()
        reader.join(timeout=30)
    writer.close()
    assert not errors, errors
    assert np.array_equal(got["a"], np.arange(4096, dtype=np.float32))


def test_layer_writers_shrink_to_what_dev_shm_holds(monkeypatch):
    """With room in /dev/shm for one block of two, one writer process starts (with a warning)."""
    from foam_warp.io import frame_output, shm

    templates = {"water.positions": wp.empty(1000, dtype=wp.vec3, device="cpu")}
    size = 12000 + 64
    monkeypatch.setattr(shm, "shared_memory_room", lambda: int(1.5 * size))
    outputs = object.__new__(frame_output.FrameOutputs)
    outputs._pool, outputs._all_blocks, outputs._blocks = None, [], collections.deque()
    with pytest.warns(RuntimeWarning, match="room for 1 of 2"):
        started = outputs._start_workers(2, templates)
    try:
        assert started == 1 and len(outputs._all_blocks) == 1 and outputs._all_blocks[0].shm.size >= size
    finally:
        outputs._pool.shutdown(wait=True)
        for b in outputs._all_blocks:
            b.close()
