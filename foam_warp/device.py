"""Choosing the Warp device and refusing scenes that cannot fit in its memory.

``check_memory_fit`` runs before anything is allocated, so an oversized grid, particle
count, foam capacity, map, denoiser network or output buffer is a clear error naming the scene
key to change, never an out-of-memory crash. The bytes per cell, particle and map node below are
what the solver, ``FoamWater`` (the foam's view of the water), ``ScreenMaps``, ``FoamSystem``
(``FoamState`` twice, ``TriangleState``) and the network denoiser (sized from its checkpoint's
architecture, :func:`network_memory`) really allocate, and what the frame loop's outputs allocate
on the host (``io.frame_output``: the writer's snapshots, the
layer workers' shared memory; ``checkpoint``: the host copy of the state, sized from the state's
declared fields, foam_warp/sim_state.py);
``tests/test_memory.py`` measures the allocations of a built ``Simulation`` and its
``FrameOutputs`` against them.
"""
from __future__ import annotations

import os
import re
from dataclasses import dataclass

from .scene.errors import DeviceError, SceneError
from .scene.fields import MAX_PARTICLES
from .scene.schema import Scene

__all__ = ["DeviceError", "MemoryEstimate", "resolve_device", "estimate_particles", "estimate_memory",
           "network_memory", "available_memory", "check_memory_fit"]

GRID_BYTES_PER_CELL = 128
"""Measured 125-135 bytes a cell (32x16x16 to 96x48x48, the most on the smallest grid): face
velocities and their transfer weights, previous velocities and extrapolation scratch
(GridState, TransferState), P2G's per-cell sort counts and starts (8), the pressure system,
CG's buffers and the multigrid levels, the int32 cell type, and with foam FoamWater's rebuilt
fields (a second GridState, ``FOAM_FIELD_BYTES_PER_CELL``)."""
FOAM_FIELD_BYTES_PER_CELL = 16
"""FoamWater's rebuilt face velocities and cell types, allocated only with foam."""
WATER_BYTES_PER_PARTICLE = 172
"""particle_x, _v (12 bytes each), _affine (36), _id (8), the step's dv sum (12), P2G's cell sort
(keys and indices 16, the sorted x, v and affine 60) and FoamWater's accelerations (12) and speed
change (4): measured 172."""
FOAM_BYTES_PER_PARTICLE = 96
"""foam_x, _v (12 each), _age, _lifetime, _kind (4 each), _id (8), twice (the compaction
scratch is a second FoamState), plus the alive flag and slot (4 each)."""
MAP_BYTES_PER_NODE = 64
"""The seven maps (Z, D, M, Z*, D*, F*, C*: 4 bytes each), the 64-bit depth key, the filter's
two scratch maps, two view-depth maps and the vec3 normal."""
TRIANGLE_BYTES_PER_NODE = 296
"""With foam: four triangles per lattice cell of the maps (2D and 3D vertices, expected and
emitted count, offset: 288 bytes) and the per-cell count and offset (8)."""
NETWORK_WORKING_MARGIN = 1.25
"""The network's peak working memory over :func:`network_memory`'s count of live float32
activations: the CPU's measured peak of a forward pass at 400x304 nodes was 0.66 to 1.2 times
the count over the presets (compact3, compact, compact_half, small, fast, dncnn small);
bfloat16 on CUDA needs less."""
NETWORK_WEIGHT_COPIES = 2
"""float32 copies of the weights: the network loaded from its checkpoint and its inference copy."""
SNAPSHOT_WATER_BYTES_PER_PARTICLE = 44
"""With ``output.usd``: the writer's host snapshot of a frame's water (positions, velocities and
accelerations, 12 bytes each, ids 8) at capacity; ``writer.QUEUE_DEPTH`` (2) snapshots."""
SNAPSHOT_FOAM_BYTES_PER_PARTICLE = 44
"""With ``output.usd`` and foam: the snapshot's foam (positions, velocities 12 each, ids 8, kinds,
ages, lifetimes 4 each) at ``foam.max_particles``; also the bytes of both in a layer worker's
shared-memory block (CUDA, ``frame_output.layer_workers`` blocks)."""
SNAPSHOT_MAP_BYTES_PER_NODE = 28
"""With ``output.maps``: the snapshot's seven float32 map channels."""
PREVIEW_BYTES_PER_PIXEL = 3
"""With ``output.preview``: the snapshot's RGB image, (nx * spacing) x (ny * spacing) pixels."""
MAX_ESTIMATE = 2**70
"""Estimates are capped here (far beyond any device) so that no scene overflows them."""


def resolve_device(spec: str) -> str:
    """``auto`` | ``cpu`` | ``cuda`` | ``cuda:N`` -> a Warp device name (``cpu`` or ``cuda:N``).

    ``auto`` takes ``cuda:0`` when CUDA is available, else ``cpu``. Asking for CUDA without a
    usable GPU, or for an ordinal that does not exist, raises :class:`DeviceError`."""
    import warp as wp

    spec = spec.strip().lower()
    if spec == "cpu":
        return "cpu"
    if spec == "auto":
        return "cuda:0" if wp.is_cuda_available() else "cpu"
    match = re.fullmatch(r"cuda(?::(\d+))?", spec)
    if not match:
        raise DeviceError(f"unknown device {spec!r} (use auto, cpu, cuda or cuda:N)")
    if not wp.is_cuda_available():
        raise DeviceError(f"--device {spec}: no CUDA device is available (Warp found no NVIDIA driver or GPU); "
                          "use --device cpu or --device auto")
    ordinal = int(match.group(1) or 0)
    count = wp.get_cuda_device_count()
    if ordinal >= count:
        raise DeviceError(f"--device {spec}: this machine has {count} CUDA device(s), cuda:0 .. cuda:{count - 1}")
    return f"cuda:{ordinal}"


def estimate_particles(scene: Scene) -> int:
    """Water particles the scene will hold at most: its fluid blocks' volume plus what its
    emitters add over the whole run, at ``particles_per_cell`` per cell of volume dx^3."""
    return sum(_particles_by_source(scene).values())


def _particles_by_source(scene: Scene) -> dict[str, int]:
    """Water particles by the key that brings them: ``fluid.blocks`` and each ``emitters[i].rate``."""
    dx = scene.grid().dx
    per_volume = scene.fluid.particles_per_cell / dx**3
    volumes = {"fluid.blocks": sum(b.volume() for b in scene.fluid.blocks)}
    for i, e in enumerate(scene.emitters):
        volumes[f"emitters[{i}].rate"] = e.emitted_volume(scene.duration())
    return {key: _count(v * per_volume) for key, v in volumes.items()}


def _count(x: float) -> int:
    return int(round(x)) if x < MAX_ESTIMATE else MAX_ESTIMATE


@dataclass(frozen=True)
class MemoryEstimate:
    """Bytes a scene needs, by part: ``grid``, ``water``, ``foam`` and ``screen`` (the maps,
    their filters, the foam triangles and the network denoiser's weights and working memory, all
    but the weights sized by ``screen.resolution``) on its device; ``host`` the frame loop's host
    buffers, by the output key that allocates them (the writer's two frame snapshots, the checkpoint's copy of the
    state and on CUDA the layer workers' shared memory). On the CPU both come out of the same
    memory; on CUDA the host buffers are pinned host memory."""

    grid: int
    water: int
    foam: int
    screen: int
    host: dict[str, int]

    @property
    def device_total(self) -> int:
        return self.grid + self.water + self.foam + self.screen

    @property
    def host_total(self) -> int:
        return sum(self.host.values())

    @property
    def total(self) -> int:
        return self.device_total + self.host_total


def estimate_memory(scene: Scene, device: str = "cpu", write_outputs: bool = True) -> MemoryEstimate:
    """Estimated bytes of the grid, the water particles, the foam capacity and the maps on
    ``device``, and of the host buffers of the outputs the scene writes (none without
    ``write_outputs``)."""
    foam_on = scene.foam.enabled
    nx, ny = scene.screen.resolution
    triangles = (nx - 1) * (ny - 1) * (TRIANGLE_BYTES_PER_NODE if foam_on else 0)
    screen = nx * ny * MAP_BYTES_PER_NODE + triangles + _network_bytes(scene, nx, ny)
    grid_bytes = GRID_BYTES_PER_CELL - (0 if foam_on else FOAM_FIELD_BYTES_PER_CELL)
    particles = estimate_particles(scene)
    foam_slots = scene.foam.max_particles if foam_on else 0
    return MemoryEstimate(grid=scene.grid().cell_count * grid_bytes,
                          water=particles * WATER_BYTES_PER_PARTICLE,
                          foam=foam_slots * FOAM_BYTES_PER_PARTICLE,
                          screen=screen,
                          host=_host_buffers(scene, device, particles, foam_slots) if write_outputs else {})


def network_memory(config, nx: int, ny: int) -> tuple[int, int]:
    """(weights, working memory) in bytes of a denoiser network of ``config`` (a NetworkConfig)
    on ``nx`` x ``ny`` maps.

    The weights are :data:`NETWORK_WEIGHT_COPIES` float32 copies of its state dict. The working
    memory counts the float32 activations alive at the peak of a forward pass, times
    :data:`NETWORK_WORKING_MARGIN`: the input and its padded copy, the residual and its crop, and
    at level l of a U-Net (the map padded to a multiple of unshuffle * 2^levels, then
    pixel-unshuffled and halved l times) the encoder's skip features kept for the decoder plus the
    largest convolution's input, output and concatenation; a DnCNN holds three feature maps."""
    from .denoise.checkpoint import weight_count

    s = config.unshuffle
    multiple = s * 2**config.levels
    full = -(-ny // multiple) * multiple * (-(-nx // multiple) * multiple)
    floats = (2 * config.in_channels + 2 * 2) * full
    if config.arch == "dncnn":
        floats += 3 * config.channels[0] * full
    else:
        peak = 0
        for level, (ch, dc) in enumerate(zip(config.channels, reversed(config.decoder_channels))):
            nodes = full // (s * s * 4**level)
            floats += ch * nodes
            peak = max(peak, 3 * max(ch, dc) * nodes, 3 * dc * nodes + ch * nodes)
        floats += peak
    return NETWORK_WEIGHT_COPIES * 4 * weight_count(config), int(NETWORK_WORKING_MARGIN * 4 * floats)


def _network_bytes(scene: Scene, nx: int, ny: int) -> int:
    if scene.denoiser.kind != "network":
        return 0
    return sum(network_memory(_network(scene)[1], nx, ny))


def _network(scene: Scene):
    """(path, NetworkConfig) of the scene's denoiser checkpoint; CheckpointError when unusable."""
    from .denoise.checkpoint import network_of

    return network_of(scene.denoiser.checkpoint)


def _host_buffers(scene: Scene, device: str, particles: int, foam_slots: int) -> dict[str, int]:
    """Host bytes of the frame loop's outputs, by the key that turns each on (see MemoryEstimate)."""
    from .io.frame_output import layer_workers
    from .io.writer import QUEUE_DEPTH

    out, nx, ny = scene.output, *scene.screen.resolution
    particle_arrays = particles * SNAPSHOT_WATER_BYTES_PER_PARTICLE + foam_slots * SNAPSHOT_FOAM_BYTES_PER_PARTICLE
    host = {}
    if out.usd:   # the snapshots, and on CUDA one shared-memory block per layer worker
        host["output.usd"] = (QUEUE_DEPTH + layer_workers(device)) * particle_arrays
    if out.maps:
        host["output.maps"] = QUEUE_DEPTH * nx * ny * SNAPSHOT_MAP_BYTES_PER_NODE
    if out.preview:
        spacing = scene.screen.spacing
        host["output.preview"] = QUEUE_DEPTH * round(nx * spacing) * round(ny * spacing) * PREVIEW_BYTES_PER_PIXEL
    if 0 < out.checkpoint_every <= scene.time.frames:   # allocated at the first checkpoint
        host["output.checkpoint_every"] = _state_bytes(scene, particles)
    return host


def _state_bytes(scene: Scene, particles: int) -> int:
    """The checkpoint's host copy: the declared state (foam_warp/sim_state.py) at capacity."""
    from .sim_state import scene_sizes, state_bytes

    temporal = scene.denoiser.kind == "network" and bool(_network(scene)[1].temporal)
    return state_bytes(scene_sizes(scene, particles), scene.foam.enabled, temporal)


def available_memory(device: str) -> int | None:
    """Free bytes on ``device``: the GPU's free memory, or MemAvailable of /proc/meminfo on
    the CPU (None where the operating system does not tell)."""
    if device.startswith("cuda"):
        import warp as wp

        return int(wp.get_device(device).free_memory)
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def check_memory_fit(scene: Scene, device: str, free: int | None = None, scene_file=None, host_free: int | None = None,
                     write_outputs: bool = True) -> MemoryEstimate:
    """Raises :class:`DeviceError` when the scene's estimated memory exceeds what ``device``
    has free (``free`` bytes, default :func:`available_memory`); returns the estimate.
    ``scene_file`` (optional) goes into the message.

    On the CPU the host buffers of the outputs (``write_outputs``) count against the same free
    memory; on CUDA they are checked against the host's (``host_free``, default
    ``available_memory("cpu")``). The error names the key of the largest part:
    ``domain.resolution`` for the grid, ``fluid.particles_per_cell`` for the water (or
    ``emitters[i].rate`` when one emitter brings most of it), ``foam.max_particles`` for the
    foam, ``screen.resolution`` for the maps and the output key of a host buffer
    (``output.usd``, ``output.maps``, ``output.preview``, ``output.checkpoint_every``).
    A denoiser network that would not fit even on the smallest maps (2x2 nodes) names
    ``denoiser.checkpoint``; a checkpoint that cannot be read is a SceneError there."""
    from .denoise.checkpoint import CheckpointError

    free = available_memory(device) if free is None else free
    try:
        _check_network_fit(scene, device, free, scene_file)
        need = estimate_memory(scene, device, write_outputs)
    except CheckpointError as e:
        raise SceneError(scene_file or "<scene>", "denoiser.checkpoint", str(e)) from None
    sources = _particles_by_source(scene)
    water_key = max(sources, key=sources.get)
    if water_key == "fluid.blocks" or sources[water_key] * 2 < sum(sources.values()):
        water_key = "fluid.particles_per_cell"
    water = estimate_particles(scene)
    on_cuda = device.startswith("cuda")
    if on_cuda and need.host:
        host_free = available_memory("cpu") if host_free is None else host_free
        if host_free is not None and need.host_total > host_free:
            part, key = max((b, k) for k, b in need.host.items())
            raise DeviceError(
                f"the scene's outputs need about {_gib(need.host_total)} of pinned host memory but only "
                f"{_gib(host_free)} is free ({_host_parts(need)}); lower or turn off {key} ({_gib(part)} of it)",
                key_path=key, file=scene_file)
    counted = need.device_total if on_cuda else need.total
    if free is None or counted <= free:
        if water > MAX_PARTICLES:
            raise DeviceError(f"the scene would hold {_num(water)} water particles, more than the {MAX_PARTICLES:,} "
                              "a run can index (32-bit counts)", key_path=water_key, file=scene_file)
        return need
    parts = [(need.grid, "domain.resolution"), (need.water, water_key),
             (need.foam, "foam.max_particles"), (need.screen, "screen.resolution")]
    if not on_cuda:
        parts += [(b, k) for k, b in need.host.items()]
    part, key = max(parts)
    nx, ny, nz = scene.grid().shape
    sx, sy = scene.screen.resolution
    host = f"; host buffers of the outputs ({_host_parts(need)})" if need.host and not on_cuda else ""
    raise DeviceError(
        f"the scene needs about {_gib(counted)} on {device} but only {_gib(free)} is free "
        f"(grid {nx}x{ny}x{nz} cells: {_gib(need.grid)}; {_num(water)} water particles: "
        f"{_gib(need.water)}; foam capacity {scene.foam.max_particles:,}: {_gib(need.foam)}; "
        f"{sx}x{sy} maps: {_gib(need.screen)}{host}); lower {key} ({_gib(part)} of it)", key_path=key, file=scene_file)


def _check_network_fit(scene: Scene, device: str, free: int | None, scene_file) -> None:
    """DeviceError (``denoiser.checkpoint``) for a network whose weights and working memory on the
    smallest maps exceed ``free``: an architecture no screen.resolution makes fit."""
    if scene.denoiser.kind != "network" or free is None:
        return
    path, config = _network(scene)
    weights, working = network_memory(config, 2, 2)
    if weights + working > free:
        raise DeviceError(
            f"{path}: the denoiser network ({config.arch} {config.preset}, kernel {config.kernel}, channels "
            f"{list(config.channels)}) needs about {_gib(weights + working)} on {device} even on 2x2 maps "
            f"(weights {_gib(weights)}) but only {_gib(free)} is free; use another checkpoint or denoiser.kind "
            "adaptive", key_path="denoiser.checkpoint", file=scene_file)


def _host_parts(need: MemoryEstimate) -> str:
    return ", ".join(f"{k}: {_gib(b)}" for k, b in need.host.items())


def _gib(n: int) -> str:
    return f"{n / 2**30:.2f} GiB" if n < 2**60 else f"{n / 2**30:.3g} GiB"


def _num(n: int) -> str:
    return f"{n:,}" if n < 10**15 else f"{n:.3g}"
