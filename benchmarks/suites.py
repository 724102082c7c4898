"""The benchmark suites: which cases run, at which sizes, on which device.

A suite is a list of :class:`Case`: a name (``stage[size=value,...]``), the stage it times, a
callable that runs the stage's benchmark function (``benchmarks/*_cases.py``) and returns its
record, where the case sits on the sweep plots (time against particle count or against grid
size), its peers, and the yardstick or target it is held against.

Suites (sizes in :data:`PLANS`):

- ``test``: tiny sizes, seconds on a CPU; what ``tests/test_benchmarks.py`` runs.
- ``quick``: every stage at small sizes; under 10 minutes on a 2-core CPU.
- ``full``: the sweeps: particles 1e4..1e7 and grids 32^3..256^3 on CUDA (1e4..1e6 particles,
  16^3..64^3 cells on the CPU), and whole frames of the dam break and the two-boxes tank.
- ``paper``: the paper's scale (Table 3: two_boxes, 1.7M water particles, 150^3, 400x300
  maps, network denoiser) with the targets of issues 6 and 13, and on CUDA the 128^3 dam break
  at CFL 5 (ms per frame against its target).

On CUDA the ``full`` and ``paper`` suites also run ``frame_newton_dam_break``: our FLIP against
Newton's implicit MPM on the same 2 x 1 x 1 m column (``benchmarks.newton_peer``; the peer is
skipped with a note where newton is not installed).

Whole frames time ``Simulation.advance_frame`` (``foam_warp.simulation``, outputs off): each
timed call advances the scene by one more frame, so the state moves on between repetitions.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import warp as wp

from .timing import measure

SCENES = Path(__file__).resolve().parents[1] / "scenes"


@dataclass
class Case:
    """One benchmark case. ``run()`` returns the benchmark function's record (with ``median_ms``,
    ``min_ms``, ``max_ms``); ``peers(record)`` returns peer records measured in the same run."""

    name: str
    stage: str
    run: Callable[[], dict]
    params: dict = field(default_factory=dict)
    axis: str | None = None  # "particles" | "grid": the sweep plot the case belongs to
    x: float | None = None  # its value on that axis (particle count; cells per axis)
    peers: Callable[[dict], list[dict]] | None = None
    yardstick: dict | None = None  # benchmarks/README.md#yardsticks, for this device kind and size
    target_ms: float | None = None  # the paper-scale target (TARGETS)
    target_of: str = "median_ms"  # the record field the target applies to


def case_name(stage: str, **params) -> str:
    return stage + "[" + ",".join(f"{k}={v}" for k, v in params.items()) + "]"


@dataclass
class Plan:
    """Sizes of one suite on one device kind."""

    particles: list[int]  # P2G, G2P + advection sweep
    particle_res: int  # their grid (unit cube, res^3; the column must hold max(particles) at 8/cell)
    shuffled: list[int]  # P2G in shuffled particle order
    grid: list[int]  # pressure sweep, res^3 cells
    step_grid: list[int]  # FlipSolver.step of the dam break column (0.4 x 0.6, 8 per cell)
    splat: list[int]
    map: tuple[int, int]  # (nx, ny) nodes of the screen cases
    map_particles: int  # particles splatted before the filter and curvature cases
    foam: list[int]  # foam advection sweep
    foam_res: int
    usd: list[tuple[int, int]]  # (water, foam) particles per USD frame
    denoise: list[str]  # network presets
    frames: list[tuple]  # (scene, overrides) or (scene, overrides, warm-up frames before the timed ones)
    warmup: int
    repeat: int
    slow_repeat: int  # pressure, steps, denoiser, USD
    frame_warmup: int
    frame_repeat: int
    tolerance: float = 1e-5
    targets: bool = False
    newton_dx: float | None = None  # the Newton peer's dam break (benchmarks.newton_peer) at this cell size


# Frames of the dam break compared with Blender FLIP Fluids are timed from frame 16 (t = 0.5 s), with
# the column collapsed and running up the far wall, rather than while it is still nearly at rest.
YARDSTICK_WARMUP_FRAMES = 15

PLANS: dict[tuple[str, bool], Plan] = {
    ("test", False): Plan(
        particles=[2000], particle_res=16, shuffled=[], grid=[8, 12], step_grid=[8], splat=[2000], map=(40, 30),
        map_particles=2000, foam=[1000], foam_res=16, usd=[(1000, 100)], denoise=["small"],
        frames=[("dam_break", ["domain.resolution=8", "screen.resolution=[40, 30]"])],
        warmup=1, repeat=2, slow_repeat=2, frame_warmup=1, frame_repeat=1),
    ("quick", False): Plan(
        particles=[10_000, 100_000, 300_000], particle_res=48, shuffled=[300_000], grid=[16, 24, 32, 48],
        step_grid=[16, 32], splat=[10_000, 100_000, 1_000_000], map=(400, 300), map_particles=300_000,
        foam=[10_000, 100_000], foam_res=32, usd=[(10_000, 1_000), (100_000, 10_000)], denoise=["small"],
        frames=[("dam_break", []),
                ("two_boxes", ["domain.resolution=32", "denoiser.kind=adaptive",
                               "screen.resolution=[200, 150]"])],
        warmup=1, repeat=5, slow_repeat=3, frame_warmup=1, frame_repeat=2),
    ("full", False): Plan(
        particles=[10_000, 100_000, 1_000_000], particle_res=80, shuffled=[1_000_000], grid=[16, 32, 48, 64],
        step_grid=[16, 32, 48], splat=[10_000, 100_000, 1_000_000], map=(400, 300), map_particles=1_000_000,
        foam=[10_000, 100_000, 1_000_000], foam_res=64,
        usd=[(10_000, 1_000), (100_000, 10_000), (1_000_000, 100_000)], denoise=["small"],
        frames=[("dam_break", ["domain.resolution=32", "time.cfl=5.0"]),
                ("dam_break", ["domain.resolution=64", "time.cfl=5.0"], YARDSTICK_WARMUP_FRAMES),
                ("two_boxes", ["domain.resolution=48", "denoiser.kind=adaptive"])],
        warmup=1, repeat=5, slow_repeat=3, frame_warmup=1, frame_repeat=3),
    ("paper", False): Plan(
        particles=[1_700_000], particle_res=150, shuffled=[1_700_000], grid=[150], step_grid=[150],
        splat=[1_700_000, 3_300_000], map=(400, 300), map_particles=1_700_000, foam=[1_000_000], foam_res=150,
        usd=[(1_700_000, 100_000)], denoise=["paper"],
        frames=[("two_boxes", []), ("two_boxes", ["denoiser.kind=adaptive"])],
        warmup=1, repeat=3, slow_repeat=2, frame_warmup=1, frame_repeat=2, targets=True),
    ("quick", True): Plan(
        particles=[10_000, 100_000, 1_000_000], particle_res=128, shuffled=[1_000_000], grid=[32, 64, 128],
        step_grid=[32, 64], splat=[10_000, 100_000, 1_000_000], map=(400, 300), map_particles=1_000_000,
        foam=[10_000, 100_000, 1_000_000], foam_res=128, usd=[(10_000, 1_000), (100_000, 10_000)],
        denoise=["small", "paper"],
        frames=[("dam_break", ["domain.resolution=32"]),
                ("two_boxes", ["domain.resolution=64", "denoiser.kind=adaptive"])],
        warmup=3, repeat=10, slow_repeat=5, frame_warmup=2, frame_repeat=5),
    ("full", True): Plan(
        particles=[10_000, 100_000, 1_000_000, 3_000_000, 10_000_000], particle_res=160,
        shuffled=[1_000_000, 10_000_000], grid=[32, 64, 96, 128, 150, 192, 256], step_grid=[32, 64, 128, 150],
        splat=[10_000, 100_000, 1_000_000, 3_300_000, 10_000_000], map=(400, 300), map_particles=1_700_000,
        foam=[10_000, 100_000, 1_000_000, 10_000_000], foam_res=150,
        usd=[(10_000, 1_000), (100_000, 10_000), (1_000_000, 100_000), (2_000_000, 1_000_000)],
        denoise=["small", "compact", "paper"],
        frames=[("dam_break", ["domain.resolution=64", "time.cfl=5.0"], YARDSTICK_WARMUP_FRAMES),
                ("dam_break", ["domain.resolution=128", "time.cfl=5.0"], YARDSTICK_WARMUP_FRAMES),
                ("two_boxes", [])],
        warmup=3, repeat=20, slow_repeat=10, frame_warmup=2, frame_repeat=5, newton_dx=0.0212),
    ("paper", True): Plan(
        particles=[1_700_000], particle_res=150, shuffled=[1_700_000], grid=[150], step_grid=[150],
        splat=[1_700_000, 3_300_000], map=(400, 300), map_particles=1_700_000, foam=[1_000_000], foam_res=150,
        usd=[(1_700_000, 100_000)], denoise=["compact", "paper"],
        frames=[("two_boxes", []), ("two_boxes", ["denoiser.kind=adaptive"]),
                ("dam_break", ["domain.resolution=128", "time.cfl=5.0"], YARDSTICK_WARMUP_FRAMES)],
        warmup=3, repeat=20, slow_repeat=10, frame_warmup=2, frame_repeat=10, targets=True, newton_dx=0.0212),
}
PLANS[("test", True)] = PLANS[("test", False)]

SUITES = ("test", "quick", "full", "paper")

# benchmarks/README.md#yardsticks. Blender FLIP Fluids (CPU only) is what a user compares both our CPU and our GPU
# frames with; the plain CUDA kernels were measured on an H100.
BLENDER_FLIP = {64: {"what": "Blender FLIP Fluids 1.8.5, 2 CPU cores (3.66 s on 1)", "median_ms": 2290.0},
                128: {"what": "Blender FLIP Fluids 1.8.5, 2 CPU cores", "median_ms": 16700.0}}
CUDA_YARDSTICKS = {
    "p2g": {"what": "plain CUDA naive atomic P2G, 1.7M particles, 150^3, H100", "median_ms": 1.0},
    "p2g_sorted": {"what": "plain CUDA atomic P2G sorted by cell, 1.7M particles, 150^3, H100", "median_ms": 0.7},
    "splat": {"what": "plain CUDA min-depth splat of 3.3M points into 400x300, H100", "median_ms": 0.05},
    "pcg_iteration": {"what": "one unfused Jacobi-PCG iteration, dense 150^3, plain CUDA, H100", "median_ms": 0.22},
    "unet": {"what": "4-level 64-channel U-Net 400x300, bf16, channels-last, CUDA graph, H100", "median_ms": 0.57},
    "copy": {"what": "device copy, H100", "GB_s": 3000.0},
}

# Issue 6, point 4: the paper-scale targets on the GPU; issue 13, point 4: the whole-frame ones (two_boxes
# ms per step, the 128^3 dam break at CFL 5 ms per frame: Blender FLIP Fluids' 16.7 s / 1000).
# Issue 14, point 2: the shipped denoiser network under 1 ms a 400x300 map ("denoise_shipped").
TARGETS = {"p2g": 0.35, "pressure_mg": 3.0, "frame_step": 5.0, "frame_dam_break_128": 16.7,
           "denoise_shipped": 1.0}


def shipped_denoiser() -> tuple[str, bool]:
    """(preset, temporal) of the shipped weights' network, read from their checkpoint: the suites'
    case of that preset times the network as it ships."""
    from foam_warp.denoise.checkpoint import DEFAULT_WEIGHTS, load_checkpoint

    config = load_checkpoint(DEFAULT_WEIGHTS)["config"]
    return config["preset"], bool(config.get("temporal"))


def bench_frame(device, scene: str, overrides: list[str], warmup_frames: int = 1, frames: int = 3) -> dict:
    """Whole frames of ``scenes/<scene>.yaml`` (with ``overrides``) through ``Simulation.advance_frame``.

    Builds the simulation (outputs off), advances ``warmup_frames`` (module loading, graph
    capture), then times ``frames`` further frames, each bracketed by device synchronisations.
    Returns ms per frame and per step, the stage breakdown of the timed frames (the simulation's
    stage clock, mean ms per call: device-event times, no per-stage synchronisation), particle,
    foam and pressure-iteration counts, and whether each step ran as one CUDA graph
    (``step_graphs``: the graphs captured, one per step length, and with foam two more: the foam
    interval's field rebuild and its advection).
    """
    from foam_warp.scene.loader import load_scene
    from foam_warp.simulation import Simulation

    device = wp.get_device(device)
    path = SCENES / f"{scene}.yaml"
    config = load_scene(path, overrides=list(overrides))
    t0 = time.perf_counter()
    sim = Simulation(config, scene_path=path, device=str(device), write_outputs=False)
    build_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(warmup_frames):
        sim.advance_frame()
    warmup_s = time.perf_counter() - t0
    sim.clock.total_ms.clear()
    sim.clock.calls.clear()
    records = []
    timing = measure(lambda: records.append(sim.advance_frame()), device, warmup=0, repeat=frames)
    last = records[-1]
    steps = sim.steps_per_frame
    out = {
        "case": "frame", "scene": scene, "overrides": list(overrides), "res": config.domain.resolution,
        "grid": list(sim.solver.grid.shape), "screen": list(config.screen.resolution),
        "denoiser": config.denoiser.kind, "foam_enabled": config.foam.enabled, "steps_per_frame": steps,
        "build_s": build_s, "warmup_frames": warmup_frames, "warmup_s": warmup_s,
        "timed_frames": [r.get("frame") for r in records], **timing,
        "ms_per_step": timing["median_ms"] / steps,
        "stages_ms": {k: v["mean_ms"] for k, v in sim.clock.summary().items()},
        "particles": last.get("particles"),
        "substeps": [r.get("substeps") for r in records],
        "pressure_iterations": [r.get("pressure_iterations") for r in records],
        "pressure_failures": sum(int(r.get("pressure_failures") or 0) for r in records),
        "frame_wall_ms": [r.get("wall_ms") for r in records],
        "graph_step": sim.solver.graphs.enabled, "step_graphs": len(sim.solver.graphs),
    }
    foam = last.get("foam")
    if isinstance(foam, dict):
        out["foam_count"] = foam.get("foam_count")
    return out


OVERRIDE_LABELS = {"domain.resolution": "res", "screen.resolution": "screen", "denoiser.kind": "denoiser",
                   "time.cfl": "cfl", "fluid.particles_per_cell": "ppc"}


def _override_label(overrides: list[str]) -> dict:
    """Short case-name parameters of scene overrides: ``domain.resolution=16`` -> ``res=16``."""
    out = {}
    for item in overrides:
        key, _, value = item.partition("=")
        out[OVERRIDE_LABELS.get(key, key)] = value.replace(" ", "").replace(",", "x").strip("[]")
    return out


def _dam_column_particles(res: int) -> int:
    """Particles of the yardstick dam break column (benchmarks/README.md#yardsticks: 0.4 x 0.6, full depth, 8 per cell)."""
    return int(8 * 0.4 * 0.6 * res**3)


def build_cases(suite: str, device) -> list[Case]:
    """Every case of ``suite`` on ``device`` (nothing runs until a case's ``run`` is called)."""
    from . import denoise_cases, flip_cases, foam_cases, io_cases, newton_peer, peers, pressure_cases, screen_cases

    device = wp.get_device(device)
    cuda = device.is_cuda
    if suite not in SUITES:
        raise ValueError(f"suite must be one of {SUITES}, got {suite!r}")
    p = PLANS[(suite, cuda)]
    w, r, rs = p.warmup, p.repeat, p.slow_repeat
    nx, ny = p.map
    cases: list[Case] = []

    def add(stage, fn, params, **kw):
        cases.append(Case(case_name(stage, **params), stage, fn, dict(params), **kw))

    for n in p.particles:
        prm = {"particles": n, "res": p.particle_res}
        yard = CUDA_YARDSTICKS["p2g_sorted"] if cuda and n == 1_700_000 and p.particle_res == 150 else None
        add("p2g", lambda n=n: flip_cases.bench_p2g(device, n_particles=n, res=p.particle_res, shuffle=False,
                                                    warmup=w, repeat=r),
            prm, axis="particles", x=n, yardstick=yard, target_ms=TARGETS["p2g"] if p.targets else None)
    for n in p.shuffled:
        yard = CUDA_YARDSTICKS["p2g"] if cuda and n == 1_700_000 and p.particle_res == 150 else None
        add("p2g_shuffled", lambda n=n: flip_cases.bench_p2g(device, n_particles=n, res=p.particle_res, shuffle=True,
                                                             warmup=w, repeat=r),
            {"particles": n, "res": p.particle_res}, axis="particles", x=n, yardstick=yard,
            target_ms=TARGETS["p2g"] if p.targets else None)
    for n in p.particles:
        add("g2p_advect", lambda n=n: flip_cases.bench_g2p_advect(device, n_particles=n, res=p.particle_res,
                                                                  warmup=w, repeat=r),
            {"particles": n, "res": p.particle_res}, axis="particles", x=n)

    for res in p.grid:
        for pc in ("jacobi", "mg"):
            yard = None
            if cuda and pc == "jacobi" and res == 150:
                yard = dict(CUDA_YARDSTICKS["pcg_iteration"], per="iteration")
            add(f"pressure_{pc}",
                lambda res=res, pc=pc: pressure_cases.bench_pressure(device, res, pc, tolerance=p.tolerance,
                                                                     warmup=1, repeat=rs),
                {"res": res}, axis="grid", x=res,
                peers=lambda rec: peers.pressure_peers(device, rec, p.tolerance, warmup=1, repeat=min(rs, 5)),
                yardstick=yard, target_ms=TARGETS["pressure_mg"] if p.targets and pc == "mg" else None)

    for res in p.step_grid:
        n = 1_700_000 if p.targets else _dam_column_particles(res)
        add("step", lambda res=res, n=n: flip_cases.bench_step(device, res=res, n_particles=n, preconditioner="mg",
                                                               warmup=1, repeat=rs, stage_steps=2),
            {"res": res, "particles": n}, axis="grid", x=res)

    for n in p.splat:
        yard = CUDA_YARDSTICKS["splat"] if cuda and n == 3_300_000 and p.map == (400, 300) else None
        add("splat", lambda n=n: screen_cases.bench_splat(device, n_particles=n, nx=nx, ny=ny, warmup=w, repeat=r),
            {"particles": n, "map": f"{nx}x{ny}"}, axis="particles", x=n,
            peers=lambda rec: peers.splat_peer(device, rec, warmup=1, repeat=min(r, 10)), yardstick=yard)
    for kind in ("binomial", "adaptive"):
        add(f"filter_{kind}", lambda kind=kind: screen_cases.bench_filter(device, kind, n_particles=p.map_particles,
                                                                          nx=nx, ny=ny, warmup=w, repeat=r),
            {"map": f"{nx}x{ny}"})
    add("curvature", lambda: screen_cases.bench_curvature(device, n_particles=p.map_particles, nx=nx, ny=ny,
                                                          warmup=w, repeat=r), {"map": f"{nx}x{ny}"})

    add("foam_candidates_marching", lambda: foam_cases.bench_candidates_marching(device, nx=nx, ny=ny, repeat=r),
        {"map": f"{nx}x{ny}"})
    add("foam_emit", lambda: foam_cases.bench_emit(device, nx=nx, ny=ny, resolution=p.foam_res, repeat=r),
        {"map": f"{nx}x{ny}", "res": p.foam_res})
    for n in p.foam:
        add("foam_advect", lambda n=n: foam_cases.bench_advect(device, n_foam=n, resolution=p.foam_res, repeat=r),
            {"foam": n, "res": p.foam_res}, axis="particles", x=n)

    shipped_preset, shipped_temporal = shipped_denoiser() if p.denoise else (None, False)
    for preset in dict.fromkeys([*p.denoise, *([shipped_preset] if p.denoise else [])]):  # + the shipped one
        yard = CUDA_YARDSTICKS["unet"] if cuda and preset == "paper" and p.map == (400, 300) else None
        shipped = preset == shipped_preset
        temporal = shipped and shipped_temporal
        stage = f"denoise_{preset}" + ("_temporal" if temporal else "")
        add(stage,
            lambda preset=preset, temporal=temporal: denoise_cases.bench_network(
                device, preset, H=ny, W=nx, warmup=min(w, 2), repeat=rs, temporal=temporal),
            {"map": f"{nx}x{ny}"}, yardstick=yard,
            target_ms=TARGETS["denoise_shipped"] if shipped and p.targets and p.map == (400, 300) else None,
            peers=lambda rec: peers.adaptive_filter_peer(device, rec, p.map_particles, warmup=1, repeat=r))

    for n_water, n_foam in p.usd:
        add("usd_frame", lambda a=n_water, b=n_foam: io_cases.bench_usd_frame(a, b, repeats=rs, warmup=1),
            {"water": n_water, "foam": n_foam}, axis="particles", x=n_water)

    for scene, overrides, *skip in p.frames:
        warm = skip[0] if skip else p.frame_warmup
        label = _override_label(overrides)
        res = int(label["res"]) if "res" in label else None
        yard = BLENDER_FLIP.get(res) if scene == "dam_break" and "cfl" in label else None
        target, target_of = None, "ms_per_step"
        if p.targets and scene == "two_boxes" and "denoiser" not in label:
            target = TARGETS["frame_step"]
        elif p.targets and scene == "dam_break" and res == 128 and label.get("cfl") == "5.0":
            target, target_of = TARGETS["frame_dam_break_128"], "median_ms"
        add(f"frame_{scene}",
            lambda scene=scene, overrides=overrides, warm=warm: bench_frame(device, scene, overrides,
                                                                            warmup_frames=warm,
                                                                            frames=p.frame_repeat),
            {"scene": scene, **label}, yardstick=yard, target_ms=target, target_of=target_of)

    if p.newton_dx is not None:
        frames = 60  # t = 0 to 1 s
        add("frame_newton_dam_break",
            lambda: newton_peer.run_ours(device, p.newton_dx, frames=frames, warmup=p.frame_warmup),
            {"dx": p.newton_dx, "ppc": 8},
            peers=lambda rec: newton_peer.newton_peer(device, rec, frames=frames, warmup=p.frame_warmup))
    return cases

