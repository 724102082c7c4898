"""Choosing the Warp device and refusing scenes that cannot fit in its memory.

``check_memory_fit`` runs before anything is allocated, so an oversized grid or particle
count is a clear error naming the scene key to change, never an out-of-memory crash.
"""
from __future__ import annotations

import os
import re
from dataclasses import dataclass

from .scene.errors import DeviceError
from .scene.schema import Scene

__all__ = ["DeviceError", "MemoryEstimate", "resolve_device", "estimate_particles", "estimate_memory",
           "available_memory", "check_memory_fit"]

GRID_BYTES_PER_CELL = 4 * (12 + 12 + 1)
"""Face arrays (velocity, transfer weights, previous velocity, extrapolation scratch: 4 per
axis, ~12 floats per cell), pressure / CG / multigrid buffers (~12 floats per cell) and the
int32 cell type."""
WATER_BYTES_PER_PARTICLE = 80
"""particle_x, _v (12 bytes each), _affine (36), _dv (4), _id (8), plus sorting scratch."""
FOAM_BYTES_PER_PARTICLE = 64
"""foam_x, _v (12 each), _age, _lifetime (4 each), _kind (4), _id (8), plus compaction scratch."""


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
    dx = scene.grid().dx
    volume = sum(b.volume() for b in scene.fluid.blocks)
    volume += sum(e.emitted_volume(scene.duration()) for e in scene.emitters)
    return int(round(volume / dx**3 * scene.fluid.particles_per_cell))


@dataclass(frozen=True)
class MemoryEstimate:
    """Bytes a scene needs on its device, by part."""

    grid: int
    water: int
    foam: int

    @property
    def total(self) -> int:
        return self.grid + self.water + self.foam


def estimate_memory(scene: Scene) -> MemoryEstimate:
    """Estimated device bytes of the grid, the water particles and the foam capacity."""
    foam = scene.foam.max_particles * FOAM_BYTES_PER_PARTICLE if scene.foam.enabled else 0
    return MemoryEstimate(grid=scene.grid().cell_count * GRID_BYTES_PER_CELL,
                          water=estimate_particles(scene) * WATER_BYTES_PER_PARTICLE,
                          foam=foam)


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


def check_memory_fit(scene: Scene, device: str, free: int | None = None) -> MemoryEstimate:
    """Raises :class:`DeviceError` when the scene's estimated memory exceeds what ``device``
    has free (``free`` bytes, default :func:`available_memory`); returns the estimate.

    The error names the key of the largest part: ``domain.resolution`` for the grid,
    ``fluid.particles_per_cell`` for the water, ``foam.max_particles`` for the foam."""
    need = estimate_memory(scene)
    free = available_memory(device) if free is None else free
    if free is None or need.total <= free:
        return need
    part, key = max([(need.grid, "domain.resolution"), (need.water, "fluid.particles_per_cell"),
                     (need.foam, "foam.max_particles")])
    nx, ny, nz = scene.grid().shape
    raise DeviceError(
        f"the scene needs about {_gib(need.total)} on {device} but only {_gib(free)} is free "
        f"(grid {nx}x{ny}x{nz} cells: {_gib(need.grid)}; {estimate_particles(scene):,} water particles: "
        f"{_gib(need.water)}; foam capacity {scene.foam.max_particles:,}: {_gib(need.foam)}); "
        f"lower {key} ({_gib(part)} of it)", key_path=key)


def _gib(n: int) -> str:
    return f"{n / 2**30:.2f} GiB"
