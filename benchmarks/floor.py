"""Physical floor of each stage: the bytes it must move divided by the device's copy bandwidth.

``measure_bandwidth(device)`` times a large device-to-device copy (``wp.copy`` on CUDA, a NumPy
copy on the CPU, where Warp's kernels run on one thread as NumPy's copy does) and counts the bytes
read plus the bytes written, as STREAM does. ``stage_bytes(stage, record)`` is the byte model of a
stage from the sizes its benchmark record holds; ``floor(stage, record, bandwidth)`` turns it into
a floor time and the ratio measured / floor (1 would be a stage running at copy speed).

Every model is a lower bound: each array the stage must read is read once and each array it must
write is written once, with no re-reads of neighbours (stencils and trilinear gathers are assumed
to hit in cache) and no intermediate arrays that a fused implementation could keep on chip. Grid
stages count the dense grid as laid out (docs/design.md#conventions: MAC grid over the whole domain), except the
pressure iterations, which count the active cells plus one diagonal byte per cell and scan (the
solver writes nothing else). Stages bound
by compute (the denoiser network), by atomics rather than bytes, or by the host (USD writing,
whole frames) get no floor, and say why.

Notation: N particles, C cells, F faces (u + v + w: for an n^3 grid F = 3 n^2 (n + 1)), K map
nodes (Nx * Ny), float32 = 4 B, vec3 = 12 B.
"""
from __future__ import annotations

import statistics
import time

import numpy as np
import warp as wp

from .timing import measure


def measure_bandwidth(device, nbytes: int | None = None, repeat: int = 10) -> dict:
    """Copy bandwidth of ``device`` in GB/s (bytes read + bytes written per second, 1 GB = 1e9 B).

    CUDA: ``wp.copy`` between two device arrays of ``nbytes`` (default 512 MiB). CPU: ``np.copyto``
    between two arrays of ``nbytes`` (default 64 MiB), one thread like Warp's CPU kernels.
    """
    device = wp.get_device(device)
    if device.is_cuda:
        nbytes = nbytes or 512 * 2**20
        n = nbytes // 4
        src = wp.ones(n, dtype=float, device=device)
        dst = wp.empty(n, dtype=float, device=device)
        timing = measure(lambda: wp.copy(dst, src), device, warmup=3, repeat=repeat)
        method = "wp.copy device to device"
        del src, dst
    else:
        nbytes = nbytes or 64 * 2**20
        n = nbytes // 4
        src = np.ones(n, np.float32)
        dst = np.empty_like(src)
        times = []
        np.copyto(dst, src)
        for _ in range(repeat):
            t0 = time.perf_counter()
            np.copyto(dst, src)
            times.append((time.perf_counter() - t0) * 1e3)
        timing = {"median_ms": statistics.median(times), "min_ms": min(times), "max_ms": max(times),
                  "repeat": repeat}
        method = "numpy copyto, one thread"
    moved = 2 * n * 4
    return {"GB_s": moved / (timing["median_ms"] * 1e-3) / 1e9,
            "GB_s_best": moved / (timing["min_ms"] * 1e-3) / 1e9,
            "bytes_moved": moved, "method": method, **timing}


def faces_of(res: int | tuple) -> int:
    """Face count of a MAC grid of ``res`` cells per axis (int) or of shape ``res`` (3-tuple)."""
    nx, ny, nz = (res, res, res) if isinstance(res, int) else tuple(res)
    return (nx + 1) * ny * nz + nx * (ny + 1) * nz + nx * ny * (nz + 1)


def _cells_of(res: int | tuple) -> int:
    nx, ny, nz = (res, res, res) if isinstance(res, int) else tuple(res)
    return nx * ny * nz


def p2g_bytes(r: dict) -> tuple[int, str]:
    """P2G reads x and v (24 B a particle) and writes, per face, the velocity, its weight and the
    copy FLIP keeps of the pre-pressure velocity (12 B a face)."""
    return 24 * r["particles"] + 12 * faces_of(r["res"]), "24 B/particle (x, v) + 12 B/face (velocity, weight, old)"


def g2p_advect_bytes(r: dict) -> tuple[int, str]:
    """G2P reads x, v and writes v, d (40 B a particle), reads the new and the old faces (8 B a face);
    RK2 advection reads and writes x (24 B a particle) and reads the faces (4 B a face)."""
    return 64 * r["particles"] + 12 * faces_of(r["res"]), "64 B/particle (x, v, d, x) + 12 B/face (new, old, new)"


# Pressure: a preconditioned CG iteration, float32 vectors, uint8 diagonal. What an iteration must
# move is counted on the active (FLUID) cells, which is all the solver writes: Jacobi: A p (read p,
# diag; write q: 9 B), p.q (8), x += a p (12), r -= a q (12), z = D^-1 r (9), r.z (8), p = z + b p
# (12): 70 B an active cell. Multigrid: the same CG without the Jacobi step (61 B) plus one V-cycle:
# per level 2 + 2 red-black Gauss-Seidel sweeps (read x, rhs, diag, write x: 13 B each), the
# residual (13), restriction (4.5) and prolongation with correction (8.5): 78 B a cell of that
# level, and the levels sum to 8/7 of the finest: 89 B. The kernels that sweep the grid read the
# diagonal byte of every cell in a row that holds an active cell, to skip the inactive ones: at
# least 1 B an active cell for each of them on the finest level (Jacobi: 4 a CG iteration;
# multigrid: 3 CG kernels and 8 V-cycle kernels).
# Every projection also pays the face copies of the benchmark (8 B a face), the divergence (reads
# the faces, writes rhs and p = 0: 4 B a face + 8 B a cell, plus 6 B a cell of cell types and
# diagonal) and the gradient subtraction (reads and writes the faces, reads p and the cell types:
# 8 B a face + 8 B a cell).
CG_JACOBI_BYTES_PER_CELL = 70
CG_MG_BYTES_PER_CELL = 61 + 89
DIAG_SCANS = {"jacobi": 4, "mg": 11}


def pressure_bytes(r: dict) -> tuple[int, str]:
    """Iterations x bytes of one PCG iteration on the active cells (diagonal scans included), plus
    assembly and gradient over the whole grid."""
    cells = int(r.get("cells") or _cells_of(r["res"]))
    active = int(r.get("fluid_cells") or cells)
    mg = r.get("preconditioner") == "mg"
    per_cell = (CG_MG_BYTES_PER_CELL if mg else CG_JACOBI_BYTES_PER_CELL) + DIAG_SCANS["mg" if mg else "jacobi"]
    faces = faces_of(r["res"])
    iters = int(r["iterations"])
    setup = 20 * faces + 22 * cells
    return (iters * per_cell * active + setup,
            f"{iters} it x {per_cell} B/active cell + 20 B/face + 22 B/cell")


def splat_bytes(r: dict) -> tuple[int, str]:
    """Splat reads x (12 B a particle); per node one 8 B key written by the atomic minimum, read
    and reset by the resolve (16 B), which writes Z, D, M (12 B) and reads the winner's d (4 B)."""
    nodes = int(r["nx"]) * int(r["ny"])
    return 12 * r["particles"] + 40 * nodes, "12 B/particle (x) + 40 B/node (key, reset, Z, D, M, d)"


def filter_bytes(r: dict) -> tuple[int, str]:
    """Two separable passes: the first reads D, Z, M (12 B) and writes D', Z' (8 B); the second
    reads D', Z', M and the raw D that sets the adaptive size (16 B) and writes D*, Z* (8 B)."""
    nodes = int(r["nx"]) * int(r["ny"])
    return 44 * nodes, "44 B/node (2 passes)"


def curvature_bytes(r: dict) -> tuple[int, str]:
    """View depth (reads Z*, M, writes w: 12 B), normals (reads w, M, writes a vec3: 20 B) and mean
    curvature (reads w, M, normal, writes F*: 24 B); each curvature-flow iteration adds normals,
    curvature and the flow update (reads w, M, F, writes w': 16 B)."""
    nodes = int(r["nx"]) * int(r["ny"])
    flow = int(r.get("flow_iterations") or 0)
    return (56 + 60 * flow) * nodes, f"{56 + 60 * flow} B/node ({flow} flow iterations)"


def marching_bytes(r: dict) -> tuple[int, str]:
    """Candidates (read M, D*, F*, write C*: 16 B a node), marching squares count (read C*, write
    counts: 8 B), scan (8 B), write (read C*, offsets: 8 B) and 24 B a triangle (3 vec2 vertices)."""
    nx, ny = r["nodes"]
    return 40 * nx * ny + 24 * int(r["triangles"]), "40 B/node + 24 B/triangle"


def emit_bytes(r: dict) -> tuple[int, str]:
    """Per triangle: read its pixels (24 B), write its world vertices (36 B), counts and offsets
    (8 B), sample depth and grid velocity (24 B); per foam particle written: x, v, age, lifetime,
    kind, id (44 B)."""
    return 92 * int(r["triangles"]) + 44 * int(r["emitted"]), "92 B/triangle + 44 B/foam particle"


def foam_advect_bytes(r: dict) -> tuple[int, str]:
    """Each foam particle's x, v, age, lifetime, kind, id read and written once (88 B); the grid
    velocity (4 B a face) and cell types (4 B a cell) read once."""
    grid = tuple(r["grid"])
    return 88 * int(r["foam"]) + 4 * faces_of(grid) + 4 * _cells_of(grid), "88 B/foam particle + 4 B/face + 4 B/cell"


BYTE_MODELS = {
    "p2g": p2g_bytes,
    "p2g_shuffled": p2g_bytes,
    "g2p_advect": g2p_advect_bytes,
    "pressure_jacobi": pressure_bytes,
    "pressure_mg": pressure_bytes,
    "splat": splat_bytes,
    "filter_binomial": filter_bytes,
    "filter_adaptive": filter_bytes,
    "curvature": curvature_bytes,
    "foam_candidates_marching": marching_bytes,
    "foam_emit": emit_bytes,
    "foam_advect": foam_advect_bytes,
}

NO_FLOOR = {
    "denoise": "compute-bound convolutions: no byte floor modelled",
    "usd_frame": "host file writing: no device floor",
    "step": "sum of stages: see the per-stage floors",
    "frame": "sum of stages: see the per-stage floors",
}


def floor(stage: str, record: dict, bandwidth_GB_s: float | None) -> dict:
    """``{"bytes", "floor_ms", "ratio", "model"}`` for ``stage`` given its benchmark record, or
    ``{"note"}`` where no byte model applies."""
    model = BYTE_MODELS.get(stage)
    if model is None:
        for prefix, note in NO_FLOOR.items():
            if stage.startswith(prefix):
                return {"note": note}
        return {"note": "no byte model"}
    nbytes, text = model(record)
    out = {"bytes": int(nbytes), "model": text}
    if bandwidth_GB_s:
        out["floor_ms"] = nbytes / (bandwidth_GB_s * 1e9) * 1e3
        if record.get("median_ms"):
            out["ratio"] = record["median_ms"] / out["floor_ms"]
    return out
