"""The benchmark harness: a tiny suite end to end, failure recording, the peers' inputs and answers."""
import json
from types import SimpleNamespace

import numpy as np
import pytest
import warp as wp

from benchmarks import floor, peers, run, suites
from benchmarks.pressure_cases import assemble_scipy, dam_break_case
from foam_warp.kernels import pressure as pk
from foam_warp.sim.grid import Grid
from foam_warp.sim.pressure import PressureSolver

SOLID = 2


def _strict_json(path):
    def reject(constant):
        raise ValueError(f"non-standard JSON constant {constant}")

    return json.loads(path.read_text(), parse_constant=reject)


def test_tiny_suite_writes_json_markdown_and_plots(device, tmp_path):
    out = tmp_path / "results.json"
    run.main(["--device", device, "--suite", "test", "--out", str(out)])
    r = _strict_json(out)
    names = [c.name for c in suites.build_cases("test", device)]
    assert [c["name"] for c in r["cases"]] == names
    assert r["device"]["name"] == wp.get_device(device).name
    assert r["versions"]["warp"] == wp.__version__ and r["versions"]["numpy"] == np.__version__
    assert r["bandwidth"]["GB_s"] > 0
    for c in r["cases"]:
        assert c["status"] == "ok", (c["name"], c.get("error"))
        assert 0 < c["min_ms"] <= c["median_ms"] <= c["max_ms"], c["name"]
        if "floor_ms" in c["floor"]:
            assert c["floor"]["ratio"] == pytest.approx(c["median_ms"] / c["floor"]["floor_ms"])
    by_stage = {c["stage"]: c for c in r["cases"]}
    assert {p["peer"].split(" ")[0] for p in by_stage["pressure_jacobi"]["peers"]} >= {"scipy.sparse.linalg.cg"}
    check = by_stage["splat"]["peers"][0]["check"]
    assert check["coverage_mismatch"] <= 0.002 * check["nodes"]
    md = out.with_suffix(".md").read_text()
    for c in r["cases"]:
        assert f"| {c['stage']} | " in md
    assert (tmp_path / "results_particles.png").stat().st_size > 0
    assert (tmp_path / "results_grid.png").stat().st_size > 0


def test_failing_case_is_recorded_and_the_suite_goes_on(tmp_path, monkeypatch):
    def broken():
        raise RuntimeError("deliberate failure")

    cases = [suites.Case("broken[n=1]", "p2g", broken, {"n": 1}, target_ms=0.5),
             suites.Case("fine[n=1]", "usd_frame", lambda: {"median_ms": 2.0, "min_ms": 1.0, "max_ms": 3.0}, {"n": 1},
                         target_ms=1.5, yardstick={"what": "a yardstick", "median_ms": 4.0})]
    monkeypatch.setattr(suites, "build_cases", lambda suite, device: cases)
    out = tmp_path / "r.json"
    run.main(["--device", "cpu", "--suite", "test", "--out", str(out), "--no-plots"])
    r = _strict_json(out)
    status = {c["name"]: c["status"] for c in r["cases"]}
    assert status == {"broken[n=1]": "error", "fine[n=1]": "ok"}
    assert "deliberate failure" in r["cases"][0]["error"]
    fine = r["cases"][1]
    assert fine["target"]["met"] is False and fine["target"]["missed_by_ms"] == pytest.approx(0.5)
    assert fine["yardstick"]["ours_over_yardstick"] == pytest.approx(0.5)
    md = out.with_suffix(".md").read_text()
    assert "## Failures (1 cases" in md and "`broken[n=1]`: RuntimeError: deliberate failure" in md
    assert "| broken[n=1] | median_ms | 0.5 |  | not measured (the case failed) |" in md
    assert "| fine[n=1] | median_ms | 1.5 | 2 | missed by 0.5 ms (1.33x the target) |" in md
    assert "| fine[n=1] | a yardstick | 4 | 2 | 0.5 |" in md


def test_cases_filter_selects_by_name_or_stage():
    cases = suites.build_cases("quick", "cpu")
    picked = run.select(cases, "pressure_mg,splat[particles=10000,*],frame_*[scene=dam_break*")
    assert [c.name for c in picked] == [c.name for c in cases if c.stage == "pressure_mg"] + [
        "splat[particles=10000,map=400x300]", "frame_dam_break[scene=dam_break]"]


def _brute_force_splat(x, P, W, H, h, radius_scale, radius_z, near, nx, ny):
    """Eq 1-5 node by node, particle by particle, in float64."""
    depth = np.full((ny, nx), np.inf)
    for p in x.astype(np.float64):
        c = P @ np.append(p, 1.0)
        if not c[3] > near:
            continue
        xp, yp, zp = W * (0.5 + 0.5 * c[0] / c[3]), H * (0.5 + 0.5 * c[1] / c[3]), c[2]
        rp = radius_scale / c[3]
        for j in range(ny):
            for i in range(nx):
                d2 = (i * h - xp) ** 2 + (j * h - yp) ** 2
                if d2 <= rp * rp:
                    depth[j, i] = min(depth[j, i], zp - radius_z * np.sqrt(max(1.0 - d2 / (rp * rp), 0.0)))
    return depth


def test_torch_splat_peer_matches_a_brute_force_reference():
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(3)
    P = np.array([[3.0, 0.0, 0.1, -0.5], [0.0, 3.0, 0.2, -0.3], [0.05, 0.1, -1.0, 2.5], [0.05, 0.1, -1.0, 2.7]])
    x = rng.uniform([-0.4, -0.3, -0.5], [0.6, 0.5, 0.3], size=(60, 3)).astype(np.float32)
    x[:3, 2] = 5.0  # behind the camera (w <= near): skipped
    args = (40.0, 30.0, 2.0, 8.0, 0.05, 0.05, 20, 15)
    got = peers.torch_splat_depth(torch.from_numpy(x), P, *args, max_candidates=50).numpy()
    want = _brute_force_splat(x, P, *args)
    assert np.isfinite(want).sum() > 40
    np.testing.assert_array_equal(np.isfinite(got), np.isfinite(want))
    np.testing.assert_allclose(got[np.isfinite(want)], want[np.isfinite(want)], rtol=0, atol=1e-5)


def test_torch_splat_peer_agrees_with_our_splat(device):
    torch = pytest.importorskip("torch")
    from benchmarks.screen_cases import ScreenScene

    scene = ScreenScene(device, 5000, 64, 48)
    scene.project()
    cam, m = scene.camera, scene.maps
    ours = m.maps.depth.numpy()
    got = peers.torch_splat_depth(wp.to_torch(scene.particle_x), cam.P, cam.width, cam.height, cam.spacing,
                                  m.radius_scale, m.radius_z, cam.near, m.nx, m.ny)
    check = peers.compare_depth(ours, got.cpu().numpy())
    assert check["covered_ours"] > 0.1 * check["nodes"]
    assert check["coverage_mismatch"] <= 0.002 * check["nodes"]
    assert check["max_abs_difference"] < 1e-5
    assert torch.isfinite(got).sum().item() == check["covered_peer"]


def test_assembled_matrix_is_the_warp_operator(device):
    cell_type, fu, fv, fw = dam_break_case(10, seed=1)
    cell_type[1:3, 1:4, 4:6] = SOLID
    cell_type[:, 0, 8:] = SOLID
    A, b, cells = assemble_scipy(cell_type, fu, fv, fw)
    solver = PressureSolver(Grid((0.0, 0.0, 0.0), 0.1, cell_type.shape),
                            SimpleNamespace(preconditioner="jacobi", tolerance=1e-6, max_iterations=500), device)
    faces = [wp.array(f, dtype=float, device=device) for f in (fu, fv, fw)]
    solver.assemble(wp.array(cell_type, dtype=wp.int32, device=device), *faces)
    x = np.random.default_rng(0).standard_normal(cell_type.size).astype(np.float32)
    x_wp = wp.array(x, dtype=float, device=device)
    z = wp.zeros_like(x_wp)
    pk.laplacian(cell_type.shape, solver.level_diag, x_wp, z, 1.0, 0.0, z)
    np.testing.assert_allclose(z.numpy()[cells], A @ x[cells].astype(np.float64), rtol=1e-5, atol=1e-5)
    inactive = np.setdiff1d(np.arange(cell_type.size), cells)
    assert np.all(z.numpy()[inactive] == 0.0)


def test_warp_solution_solves_the_peers_system(device):
    p, stats = peers.warp_pressure_solution(device, 12, "mg", 1e-5)
    _, _, A, b, _ = peers.pressure_system(12)
    assert stats["converged"]
    assert peers.relative_residual(A, b, p) < 3e-5
    import scipy.sparse.linalg as sla

    exact = sla.spsolve(A.tocsc(), b)
    assert peers.relative_difference(p, exact) < 1e-3


def test_floor_byte_model_and_ratio():
    assert floor.faces_of(8) == 3 * 8 * 8 * 9
    f = floor.floor("p2g", {"particles": 1000, "res": 8, "median_ms": 1.0}, bandwidth_GB_s=10.0)
    assert f["bytes"] == 24 * 1000 + 12 * 1728
    assert f["floor_ms"] == pytest.approx(f["bytes"] / 1e10 * 1e3)
    assert f["ratio"] == pytest.approx(1.0 / f["floor_ms"])
    assert "note" in floor.floor("denoise_small", {"median_ms": 1.0}, 10.0)
    bw = floor.measure_bandwidth("cpu", nbytes=1 << 20, repeat=3)
    assert bw["GB_s"] > 0 and bw["bytes_moved"] == 2 * (1 << 20)


def test_depth_comparison_allows_rim_rounding_only():
    rng = np.random.default_rng(0)
    ours = rng.uniform(2.0, 3.0, size=(30, 40))
    ours[:5] = np.inf
    peer = ours.copy()
    peer[10, :8] += 5e-5  # a few rim nodes: within 1e-5 + 1% of radius_z = 1.1e-4
    check = peers.compare_depth(ours, peer, radius_z=0.01)
    assert check["same_answer"] and check["coverage_mismatch"] == 0 and check["max_abs_difference"] > 1e-5
    assert not peers.compare_depth(ours, peer, radius_z=0.0)["same_answer"]  # no rim allowance
    peer[10:20] += 5e-5  # a tenth of the nodes off: not rounding
    assert not peers.compare_depth(ours, peer, radius_z=0.01)["same_answer"]
    peer = ours.copy()
    peer[10, 3] = np.inf  # one node covered by one map only
    assert peers.compare_depth(ours, peer, radius_z=0.01)["coverage_mismatch"] == 1


def test_mg_sweep_rows(tmp_path):
    from benchmarks import mg_sweep

    rows = mg_sweep.sweep("cpu", [12], configs=[(2, 2, 4), (1, 4, 8)], repeat=1, log=lambda *_: None)
    assert [(r["smooth"], r["coarsest"]) for r in rows] == [(2, 4), (1, 8)]
    assert all(r["converged"] and r["iterations"] > 0 and r["median_ms"] > 0 for r in rows)
    assert len(rows[0]["levels"]) > len(rows[1]["levels"])  # a larger coarsest size stops coarsening sooner
    b = mg_sweep.kernel_breakdown(wp.get_device("cpu"), 8)  # the eager, host-checked solve (timings on CUDA only)
    assert b["solve"]["converged"] and b["solve"]["iterations"] > 0


def test_newton_peer_ours_side_and_missing_newton(monkeypatch):
    """Our side of the Newton dam break: the same column (2 x 1.01 x 1 m at 8 per cell) in the
    4 x 4 x 1 m tank, timed per 1/60 s frame with counts and the front; Newton itself is an
    optional peer, skipped with a note where it does not import."""
    import builtins

    from benchmarks import newton_peer

    ours = newton_peer.run_ours("cpu", dx=0.25, frames=4, warmup=1)
    assert ours["grid"] == [16, 16, 4] and ours["repeat"] == 3 and len(ours["substeps"]) == 4
    # 8 per cell over 8 x 4 x 4 full cells, plus the candidates below y = 1.01 of the fifth layer.
    assert 8 * 8 * 4 * 4 <= ours["particles"] < 8 * 8 * 4 * 4 + 0.1 * 8 * 8 * 4
    assert 2.0 - 0.25 < ours["front_x_m"] < 4.0 and ours["failed_solves"] == 0
    real_import = builtins.__import__

    def no_newton(name, *args, **kwargs):
        if name == "newton" or name.startswith("newton."):
            raise ImportError("No module named 'newton'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_newton)
    (peer,) = newton_peer.newton_peer("cpu", ours, frames=2, warmup=1)
    assert "newton not installed" in peer["skipped"]


def test_writer_layer_parts_and_pool_pace(tmp_path):
    """benchmarks.writer_layer at toy size: every part is timed and each pool size wrote its layers."""
    from benchmarks import writer_layer

    r = writer_layer.bench(3000, repeat=1, frames=2, worker_counts=[1, 2], out_dir=str(tmp_path))
    assert all(r[k] > 0 for k in ("shm_put_ms", "convert_ms", "export_ms", "layer_ms", "layer_mb", "disk_mb_s"))
    assert [p["workers"] for p in r["pool"]] == [1, 2] and all(p["ms_per_layer"] > 0 for p in r["pool"])


def test_kernel_breakdown_of_a_tiny_scene(device):
    """benchmarks.kernel_breakdown: on CUDA it sees the step's kernels (transfers among them); on the
    CPU Warp's activity timing sees none, and the eager frame time is still reported."""
    from benchmarks import kernel_breakdown

    r = kernel_breakdown.breakdown("dam_break", ["domain.resolution=12", "screen.resolution=[40, 30]",
                                                 "denoiser.kind=adaptive"], frames=1, warmup=1, device=device)
    assert r["eager_wall_ms_per_frame"] > 0 and r["particles"] > 0
    if device.startswith("cuda"):
        names = " ".join(k["name"] for k in r["kernels"])
        assert r["kernel_ms_per_frame"] > 0 and any(s in names for s in ("p2g", "g2p", "gather", "advect"))
    assert "| kernel |" in kernel_breakdown.markdown(r)
