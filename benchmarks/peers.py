"""Peers measured in the same run as our stages: what a user would reach for instead.

- Pressure: the identical matrix and right-hand side (``pressure_cases.assemble_scipy`` of the
  same dam break) solved by ``scipy.sparse.linalg.cg`` with a Jacobi preconditioner and by pyamg's
  smoothed aggregation as a CG preconditioner on the CPU, and by ``cupyx.scipy.sparse.linalg.cg``
  (Jacobi) on CUDA, at the same relative tolerance ``|b - A p| / |b|``. The answers are checked:
  the relative difference of each peer's solution from ours, and each solution's true relative
  residual in float64 on the assembled matrix.
- Splat: the same min-depth splat (Eq 1-5) written in torch: every particle's candidate depth at
  every node of its disc, reduced by ``scatter_reduce("amin")`` into a flat map; checked node by
  node against our depth map.
- Denoiser: the network against the adaptive filter (Eq 6) at the same map size, time per map.

Every peer is imported lazily and skipped with a note when it is missing. Each peer's
``speedup`` is peer time / our time (above 1: ours is faster).
"""
from __future__ import annotations

import functools
import inspect
import statistics
import time
from types import SimpleNamespace

import numpy as np
import warp as wp



def _host_measure(fn, warmup: int, repeat: int, sync=None) -> dict:
    """Median/min/max ms of ``fn`` on the host clock (``sync`` after each call if given)."""
    for _ in range(warmup):
        fn()
    if sync:
        sync()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        if sync:
            sync()
        times.append((time.perf_counter() - t0) * 1e3)
    return {"median_ms": statistics.median(times), "min_ms": min(times), "max_ms": max(times), "repeat": repeat}


def _speedup(peer: dict, ours: dict) -> dict:
    if peer.get("median_ms") and ours.get("median_ms"):
        peer["speedup"] = peer["median_ms"] / ours["median_ms"]
    return peer


def relative_residual(A, b: np.ndarray, x: np.ndarray) -> float:
    """``|b - A x| / |b|`` in float64."""
    b = np.asarray(b, np.float64)
    r = b - A @ np.asarray(x, np.float64)
    nb = np.linalg.norm(b)
    return float(np.linalg.norm(r) / nb) if nb > 0 else float(np.linalg.norm(r))


def relative_difference(x: np.ndarray, reference: np.ndarray) -> float:
    """``|x - reference| / |reference|`` in float64."""
    ref = np.asarray(reference, np.float64)
    n = np.linalg.norm(ref)
    d = np.linalg.norm(np.asarray(x, np.float64) - ref)
    return float(d / n) if n > 0 else float(d)


@functools.lru_cache(maxsize=4)
def pressure_system(res: int, seed: int = 0):
    """The dam break of ``pressure_cases.bench_pressure`` and its assembled system:
    ``(cell_type, (face_u, face_v, face_w), A, b, cells)``."""
    from .pressure_cases import assemble_scipy, dam_break_case

    cell_type, fu, fv, fw = dam_break_case(res, seed=seed)
    A, b, cells = assemble_scipy(cell_type, fu, fv, fw)
    return cell_type, (fu, fv, fw), A, b, cells


def warp_pressure_solution(device, res: int, preconditioner: str, tolerance: float, max_iterations: int = 1000,
                           seed: int = 0) -> tuple[np.ndarray, dict]:
    """Our projection of the same dam break: the pressure on the active cells (float32 solve) and
    the solve's statistics."""
    from foam_warp.sim.grid import Grid
    from foam_warp.sim.pressure import PressureSolver

    cell_type, faces, _, _, cells = pressure_system(res, seed)
    grid = Grid((0.0, 0.0, 0.0), 1.0 / res, cell_type.shape)
    config = SimpleNamespace(preconditioner=preconditioner, tolerance=tolerance, max_iterations=max_iterations)
    solver = PressureSolver(grid, config, device)
    ct = wp.array(cell_type, dtype=wp.int32, device=device)
    fs = [wp.array(f, dtype=float, device=device) for f in faces]
    solver.project(ct, *fs)
    stats = solver.read_stats()[-1]
    return solver.pressure.numpy().ravel()[cells], stats


def _jacobi_inverse(A) -> np.ndarray:
    return 1.0 / A.diagonal()


def scipy_cg(A, b, tolerance: float, max_iterations: int, warmup: int = 1, repeat: int = 3) -> tuple[dict, np.ndarray]:
    """``scipy.sparse.linalg.cg`` with the Jacobi preconditioner on the CPU, float64."""
    import scipy
    import scipy.sparse.linalg as sla

    inv_diag = _jacobi_inverse(A)
    M = sla.LinearOperator(A.shape, matvec=lambda r: inv_diag * r, dtype=np.float64)
    box = {}

    def solve():
        count = [0]
        x, info = sla.cg(A, b, rtol=tolerance, atol=0.0, maxiter=max_iterations, M=M,
                         callback=lambda _: count.__setitem__(0, count[0] + 1))
        box.update(x=x, info=info, iterations=count[0])

    timing = _host_measure(solve, warmup, repeat)
    return {"peer": f"scipy.sparse.linalg.cg (Jacobi, float64, cpu, scipy {scipy.__version__})", "device": "cpu",
            **timing, "iterations": box["iterations"], "converged": box["info"] == 0}, box["x"]


def pyamg_sa(A, b, tolerance: float, max_iterations: int, warmup: int = 1, repeat: int = 3) -> tuple[dict, np.ndarray]:
    """pyamg smoothed aggregation, V-cycles accelerated by CG, on the CPU, float64. Setup (the
    hierarchy) is timed apart from the solve; ``median_ms`` is the solve alone."""
    import pyamg

    t0 = time.perf_counter()
    ml = pyamg.smoothed_aggregation_solver(A, symmetry="symmetric")
    setup_ms = (time.perf_counter() - t0) * 1e3
    box = {}

    def solve():
        residuals = []
        x = ml.solve(b, tol=tolerance, maxiter=max_iterations, accel="cg", residuals=residuals)
        box.update(x=x, iterations=max(len(residuals) - 1, 0))

    timing = _host_measure(solve, warmup, repeat)
    return {"peer": f"pyamg smoothed aggregation + CG (float64, cpu, pyamg {pyamg.__version__})", "device": "cpu",
            **timing, "setup_ms": setup_ms, "levels": len(ml.levels), "iterations": box["iterations"]}, box["x"]


def cupy_cg(A, b, tolerance: float, max_iterations: int, warmup: int = 2, repeat: int = 10) -> tuple[dict, np.ndarray]:
    """``cupyx.scipy.sparse.linalg.cg`` with the Jacobi preconditioner on the current CUDA device,
    float32 (our precision)."""
    import cupy as cp
    import cupyx.scipy.sparse as csp
    import cupyx.scipy.sparse.linalg as csla

    A_d = csp.csr_matrix(A.astype(np.float32))
    b_d = cp.asarray(b, dtype=cp.float32)
    M = csp.diags(cp.asarray(_jacobi_inverse(A), dtype=cp.float32)).tocsr()
    tol_key = "rtol" if "rtol" in inspect.signature(csla.cg).parameters else "tol"
    box = {}

    def solve():
        count = [0]
        x, info = csla.cg(A_d, b_d, maxiter=max_iterations, M=M, callback=lambda _: count.__setitem__(0, count[0] + 1),
                          **{tol_key: tolerance})
        box.update(x=x, info=info, iterations=count[0])

    timing = _host_measure(solve, warmup, repeat, sync=cp.cuda.runtime.deviceSynchronize)
    return {"peer": f"cupyx.scipy.sparse.linalg.cg (Jacobi, float32, cuda, cupy {cp.__version__})", "device": "cuda",
            **timing, "iterations": box["iterations"], "converged": int(box["info"]) == 0}, cp.asnumpy(box["x"])


PRESSURE_PEER_MAX_CPU_CELLS = 64**3
# The same answer: the two pressures differ by at most this, relative (|p - p_peer| / |p_peer|).
# Whether each solver met the tolerance is reported beside it, on the assembled float64 system
# within TOLERANCE_SLACK: a float32 CG (ours, and cupyx in float32) stops on its recurrence
# residual, and from about 150^3 cells the true residual of a float32 Jacobi-PCG lies 2-4x above
# 1e-5 for ours and cupyx alike (they take the same iteration counts and agree to ~1e-7).
SAME_ANSWER_RELATIVE_DIFFERENCE = 1e-3
TOLERANCE_SLACK = 2.0


@functools.lru_cache(maxsize=8)
def _pressure_peer_runs(is_cuda: bool, res: int, tolerance: float, max_iterations: int, warmup: int, repeat: int):
    """Runs every peer once per (device kind, size, tolerance); shared by the jacobi and mg cases."""
    _, _, A, b, _ = pressure_system(res)
    runs = []
    cpu_ok = res**3 <= PRESSURE_PEER_MAX_CPU_CELLS or not is_cuda
    candidates = []
    if cpu_ok:
        candidates += [("scipy.sparse.linalg.cg", "scipy", scipy_cg), ("pyamg smoothed aggregation", "pyamg", pyamg_sa)]
    else:
        runs.append(({"peer": "scipy.sparse.linalg.cg / pyamg (cpu)",
                      "skipped": f"{res}^3 cells above the CPU peers' limit of 64^3 in a CUDA run"}, None))
    if is_cuda:
        candidates.append(("cupyx.scipy.sparse.linalg.cg", "cupy", cupy_cg))
    for name, module, fn in candidates:
        try:
            __import__(module)
        except ImportError as e:
            runs.append(({"peer": name, "skipped": f"{module} not installed ({e})"}, None))
            continue
        try:
            record, x = fn(A, b, tolerance, max_iterations, warmup=warmup, repeat=repeat)
            record["relative_residual"] = relative_residual(A, b, x)
            runs.append((record, x))
        except Exception as e:  # a peer that breaks is reported, not fatal
            runs.append(({"peer": name, "error": f"{type(e).__name__}: {e}"}, None))
    return runs


def pressure_peers(device, ours: dict, tolerance: float, max_iterations: int = 1000, warmup: int = 1,
                   repeat: int = 3) -> list[dict]:
    """Peers of one pressure case (``ours`` is its ``bench_pressure`` record): each peer's time,
    iterations, true relative residual, relative difference from our solution, and speedup."""
    device = wp.get_device(device)
    res = int(ours["res"])
    _, _, A, b, _ = pressure_system(res)
    p_ours, _ = warp_pressure_solution(device, res, ours["preconditioner"], tolerance, max_iterations)
    ours_residual = relative_residual(A, b, p_ours)
    out = []
    for record, x in _pressure_peer_runs(device.is_cuda, res, float(tolerance), int(max_iterations), warmup, repeat):
        record = dict(record)
        if x is not None:
            peer_residual = record.pop("relative_residual")
            record["check"] = {"relative_difference": relative_difference(p_ours, x),
                               "ours_relative_residual": ours_residual, "peer_relative_residual": peer_residual,
                               "tolerance": tolerance, "rows": int(A.shape[0]), "nnz": int(A.nnz),
                               "ours_meets_tolerance": ours_residual <= TOLERANCE_SLACK * tolerance,
                               "peer_meets_tolerance": peer_residual <= TOLERANCE_SLACK * tolerance,
                               "same_answer": relative_difference(p_ours, x) <= SAME_ANSWER_RELATIVE_DIFFERENCE}
        out.append(_speedup(record, ours))
    return out


def torch_splat_depth(x, P, W: float, H: float, h: float, radius_scale: float, radius_z: float, near: float,
                      nx: int, ny: int, out=None, max_candidates: int = 1 << 24):
    """Min-depth splat of Eq 1-5 in torch: returns the (ny, nx) depth map, +inf where empty.

    ``x``: (N, 3) float32 tensor; ``P``: 4x4 projection.view (column vectors). Every particle's
    disc of radius ``r_p = radius_scale / w`` pixels covers the nodes (i, j) at pixels (i h, j h)
    with ``dist^2 <= r_p^2``, each with candidate depth ``z_p - radius_z sqrt(1 - dist^2 / r_p^2)``;
    ``scatter_reduce(..., "amin")`` keeps the minimum per node. Particles are processed in chunks
    of at most ``max_candidates`` candidates.
    """
    import torch

    dev = x.device
    P = torch.as_tensor(np.asarray(P, np.float32), device=dev)
    if out is None:
        out = torch.empty(ny * nx, dtype=torch.float32, device=dev)
    out.fill_(float("inf"))
    c = torch.addmm(P[:, 3], x, P[:, :3].T)
    w = c[:, 3]
    visible = w > near
    inv_w = 1.0 / w
    xp = W * (0.5 + 0.5 * c[:, 0] * inv_w)
    yp = H * (0.5 + 0.5 * c[:, 1] * inv_w)
    zp = c[:, 2]
    rp = radius_scale * inv_w
    inv_h = 1.0 / h
    i0 = torch.clamp(torch.ceil((xp - rp) * inv_h), min=0.0)
    i1 = torch.clamp(torch.floor((xp + rp) * inv_h), max=float(nx - 1))
    j0 = torch.clamp(torch.ceil((yp - rp) * inv_h), min=0.0)
    j1 = torch.clamp(torch.floor((yp + rp) * inv_h), max=float(ny - 1))
    extent = torch.stack([torch.where(visible, i1 - i0 + 1, 0), torch.where(visible, j1 - j0 + 1, 0)])
    kx, ky = (int(v) for v in extent.amax(dim=1).clamp(min=0).tolist())  # one host readback per splat
    if kx == 0 or ky == 0:
        return out.view(ny, nx)
    ox = torch.arange(kx, device=dev, dtype=torch.float32)
    oy = torch.arange(ky, device=dev, dtype=torch.float32)
    chunk = max(1, max_candidates // (kx * ky))
    for s in range(0, x.shape[0], chunk):
        sl = slice(s, s + chunk)
        i = i0[sl, None, None] + ox[None, None, :]
        j = j0[sl, None, None] + oy[None, :, None]
        ddx = i * h - xp[sl, None, None]
        ddy = j * h - yp[sl, None, None]
        d2 = ddx * ddx + ddy * ddy
        rp2 = (rp[sl] * rp[sl])[:, None, None]
        valid = (i <= i1[sl, None, None]) & (j <= j1[sl, None, None]) & (d2 <= rp2) & visible[sl, None, None]
        depth = zp[sl, None, None] - radius_z * torch.sqrt(torch.clamp(1.0 - d2 * (1.0 / rp2), min=0.0))
        depth = torch.where(valid, depth, float("inf"))
        flat = torch.where(valid, j * nx + i, 0.0).to(torch.int64)
        out.scatter_reduce_(0, flat.reshape(-1), depth.reshape(-1), "amin", include_self=True)
    return out.view(ny, nx)


# float32 rounding differs between Warp and torch (fused multiply-adds, the order of the matrix
# product), so a node exactly on a disc's rim may fall either side and depths differ by a few ulp.
# Near a rim the depth z_p - radius_z sqrt(1 - d^2 / r_p^2) is steep in d: a few-ulp change of
# the projected position (pixels up to ~800, ulp 6e-5) moves a rim node's depth by up to ~0.5%
# of radius_z. So: at most this fraction of nodes covered by one map only, every common node
# within 1e-5 m + 1% of radius_z, and at least 99% of them within 1e-5 m.
SPLAT_MISMATCH_FRACTION = 1e-3
SPLAT_DEPTH_TOLERANCE = 1e-5
SPLAT_RIM_FRACTION_OF_RADIUS = 0.01
SPLAT_WITHIN_TOLERANCE_FRACTION = 0.99


def compare_depth(ours: np.ndarray, peer: np.ndarray, radius_z: float = 0.0) -> dict:
    """Node-by-node agreement of two depth maps (+inf = empty); ``radius_z`` the particles' depth
    radius (m), which bounds the rim differences."""
    ours = np.asarray(ours, np.float64)
    peer = np.asarray(peer, np.float64)
    cov_o, cov_p = np.isfinite(ours), np.isfinite(peer)
    both = cov_o & cov_p
    diff = np.abs(ours[both] - peer[both])
    mismatch = int((cov_o != cov_p).sum())
    max_diff = float(diff.max()) if diff.size else 0.0
    within = float((diff <= SPLAT_DEPTH_TOLERANCE).mean()) if diff.size else 1.0
    bound = SPLAT_DEPTH_TOLERANCE + SPLAT_RIM_FRACTION_OF_RADIUS * float(radius_z)
    return {"nodes": int(ours.size), "covered_ours": int(cov_o.sum()), "covered_peer": int(cov_p.sum()),
            "coverage_mismatch": mismatch,
            "exactly_equal_fraction": float((ours[both] == peer[both]).mean()) if both.any() else 1.0,
            "max_abs_difference": max_diff, "within_1e-5_fraction": within, "max_allowed": bound,
            "same_answer": (mismatch <= SPLAT_MISMATCH_FRACTION * ours.size and max_diff <= bound
                            and within >= SPLAT_WITHIN_TOLERANCE_FRACTION)}


def splat_peer(device, ours: dict, warmup: int = 1, repeat: int = 3) -> list[dict]:
    """The torch ``scatter_reduce(amin)`` splat of the same particles as ``bench_splat`` (``ours``)."""
    try:
        import torch
    except ImportError as e:
        return [{"peer": "torch scatter_reduce(amin) splat", "skipped": f"torch not installed ({e})"}]
    from .screen_cases import ScreenScene

    device = wp.get_device(device)
    scene = ScreenScene(device, int(ours["particles"]), int(ours["nx"]), int(ours["ny"]),
                        shuffle=bool(ours.get("shuffled", True)))
    scene.project()
    depth_ours = scene.maps.maps.depth.numpy()
    cam, m = scene.camera, scene.maps
    x = wp.to_torch(scene.particle_x)
    out = torch.empty(m.ny * m.nx, dtype=torch.float32, device=x.device)

    def run():
        return torch_splat_depth(x, cam.P, cam.width, cam.height, cam.spacing, m.radius_scale, m.radius_z, cam.near,
                                 m.nx, m.ny, out=out)

    sync = torch.cuda.synchronize if device.is_cuda else None
    check = compare_depth(depth_ours, run().cpu().numpy(), m.radius_z)
    timing = _host_measure(run, warmup, repeat, sync=sync)
    record = {"peer": f"torch scatter_reduce(amin) splat (float32, torch {torch.__version__})",
              "device": "cuda" if device.is_cuda else "cpu", **timing, "check": check}
    return [_speedup(record, ours)]


def adaptive_filter_peer(device, ours: dict, n_particles: int, warmup: int = 1, repeat: int = 3) -> list[dict]:
    """The adaptive filter (Eq 6, both passes of D and Z) on a map of the denoiser case's size."""
    from .screen_cases import bench_filter

    rec = bench_filter(device, "adaptive", n_particles=n_particles, nx=int(ours["W"]), ny=int(ours["H"]),
                       warmup=warmup, repeat=repeat)
    peer = {"peer": "adaptive filter (Eq 6)", "device": "cuda" if wp.get_device(device).is_cuda else "cpu",
            "median_ms": rec["median_ms"], "min_ms": rec["min_ms"], "max_ms": rec["max_ms"],
            "repeat": rec.get("repeat"),
            "note": "time per map; the network's maps are synthetic, the filter's splatted"}
    return [_speedup(peer, ours)]
