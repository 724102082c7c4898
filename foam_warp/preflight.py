"""Checks and notices before anything is simulated (``python -m foam_warp.run`` calls
``preflight`` right after loading the scene and ``announce`` just before building the simulation).

- ``check_output_path``: ``output.dir`` can be created and written, and every path a run
  writes in it (temporary names included) fits the file system's name and path lengths, so
  a read-only or overlong output path is refused before frame 1, not after it;
- ``check_denoiser``: the network denoiser's ``denoiser.checkpoint`` loads (a missing,
  corrupt, foreign or blocked checkpoint is an error naming that key);
- ``kernel_cache_is_cold``: most of foam_warp's Warp modules have no compiled binary for the
  device in Warp's kernel cache, so the first steps will compile them (15-30 s); the run then
  says so once, on stderr;
- ``slow_run_warning``: the run would take longer than ``SLOW_RUN_S`` on its device (a
  paper-scale scene on the CPU), estimated from its particles and steps; one warning with the
  time a frame.
"""
from __future__ import annotations

import os
import sys
import tempfile
import warnings
from pathlib import Path

from .io.atomic import temp_path
from .scene.errors import SceneError

OUTPUT_KEY = "output.dir"
INSIDE_MARGIN = 48
"""Characters allowed beyond ``<name>.topology.usda``'s temporary name for the deepest path
a run writes inside ``output.dir`` (``frames/.0001.tmp-<hex>.usdc``, ``maps/``, checkpoints)."""


SECONDS_PER_PARTICLE_STEP = {"cpu": 2.5e-6, "cuda": 5e-9}
"""Wall time of a frame over its water particles and steps, maps and foam included: on 2 CPU cores
the dam break (64^3, 503k particles) and two_boxes (150^3, 1.6M particles) took 1.2-4 us, more on
a coarse grid; on an H100 two_boxes at paper scale took 4.7 ns."""
SLOW_RUN_S = 1800.0
"""Estimated run time (s) above which the run warns before frame 1: half an hour."""


def preflight(scene, scene_file) -> None:
    """The checks: the output path (before anything else looks at it), then the denoiser."""
    check_output_path(Path(scene.output.dir), scene.name, scene_file)
    check_denoiser(scene, scene_file)


def announce(scene, device: str, frames: int | None = None) -> None:
    """The notices, on stderr, just before the simulation is built (``frames``: those left to
    simulate, None: the scene's; 0: a re-run of the foam alone, not estimated)."""
    if scene.denoiser.kind == "network" and device == "cpu":
        print("note: denoiser.kind network takes seconds per frame on the CPU; --set denoiser.kind=adaptive "
              "is the fast CPU choice", file=sys.stderr)
    slow = slow_run_warning(scene, device, scene.time.frames if frames is None else frames)
    if slow:
        warnings.warn(slow, RuntimeWarning, stacklevel=2)
    if kernel_cache_is_cold(device):
        print("compiling kernels (first run only)...", file=sys.stderr, flush=True)


def slow_run_warning(scene, device: str, frames: int) -> str | None:
    """The warning for a run of ``frames`` frames estimated to take over ``SLOW_RUN_S`` on
    ``device`` (``SECONDS_PER_PARTICLE_STEP`` x the scene's most particles x steps per frame), else None."""
    from .device import estimate_particles
    from .simulation import steps_per_frame

    kind = "cuda" if device.startswith("cuda") else "cpu"
    per_frame = SECONDS_PER_PARTICLE_STEP[kind] * estimate_particles(scene) * steps_per_frame(scene.time)
    if per_frame * frames <= SLOW_RUN_S:
        return None
    advice = "use --device cuda or a smaller domain.resolution" if kind == "cpu" else \
        "use a smaller domain.resolution or fewer frames"
    return (f"about {_duration(per_frame)} a frame on {device}: {frames:,} frames would take about "
            f"{_duration(per_frame * frames)}; {advice}")


def _duration(seconds: float) -> str:
    """``0.5 s``, ``20 s``, ``50 minutes``, ``3.2 hours``, ``12 days``."""
    if seconds < 100:
        return f"{seconds:.2g} s"
    if seconds < 2 * 3600:
        return f"{seconds / 60:.0f} minutes"
    if seconds < 2 * 86400:
        return f"{seconds / 3600:.2g} hours"
    return f"{seconds / 86400:,.0f} days"


def check_output_path(out_dir: Path, scene_name: str, scene_file) -> None:
    """SceneError (key ``output.dir``) unless ``out_dir`` can be created and written and the
    paths a run writes in it fit the file system's limits. Writability is tested by making and
    removing a folder in ``out_dir`` or its nearest existing parent, except in a folder that
    already holds files, which is only asked (``os.access``). Leaves nothing behind."""
    shown = str(out_dir) if len(str(out_dir)) <= 80 else f"{str(out_dir)[:40]}...{str(out_dir)[-24:]}"
    absolute = Path(os.path.abspath(out_dir))
    existing = absolute
    while not os.path.exists(existing) and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise SceneError(scene_file, OUTPUT_KEY, f"{shown}: {existing} is a file, not a folder")
    name_max = _pathconf(existing, "PC_NAME_MAX", 255)
    path_max = _pathconf(existing, "PC_PATH_MAX", 4096)
    for part in absolute.parts[1:]:
        if len(os.fsencode(part)) > name_max:
            raise SceneError(scene_file, OUTPUT_KEY, f"{shown}: the name {part[:24]!r}... is {len(os.fsencode(part))} "
                                                     f"bytes long; this file system allows {name_max}")
    longest_name = temp_path(f"{scene_name}.topology.usda").name
    if len(os.fsencode(longest_name)) > name_max:
        raise SceneError(scene_file, OUTPUT_KEY, f"{shown}: the file names a run writes here ({longest_name}) exceed "
                                                 f"this file system's {name_max} bytes; shorten the scene name")
    longest_path = len(os.fsencode(str(absolute))) + 1 + len(os.fsencode(longest_name)) + INSIDE_MARGIN
    if longest_path >= path_max:
        raise SceneError(scene_file, OUTPUT_KEY, f"{shown}: too long: the paths a run writes in it reach "
                                                 f"{longest_path} bytes, beyond this file system's {path_max}")
    if existing == absolute and any(os.scandir(existing)):
        # A folder with files in it is left alone (only --overwrite may touch it): ask, do not probe.
        if not os.access(existing, os.W_OK | os.X_OK):
            raise SceneError(scene_file, OUTPUT_KEY, f"{shown}: cannot write in {existing} (permission denied "
                                                     "or a read-only file system)")
        return
    try:  # the real test: permissions, read-only file systems, quotas, whoever runs it
        os.rmdir(tempfile.mkdtemp(prefix=".foam_warp-probe-", dir=existing))
    except OSError as e:
        raise SceneError(scene_file, OUTPUT_KEY, f"{shown}: cannot write in {existing} ({e.strerror or e})") from None


def _pathconf(path: Path, name: str, default: int) -> int:
    try:
        return int(os.pathconf(path, name))
    except (OSError, ValueError, AttributeError):
        return default


def check_denoiser(scene, scene_file) -> None:
    """SceneError (key ``denoiser.checkpoint``) when the network denoiser's checkpoint cannot be used."""
    if scene.denoiser.kind != "network":
        return
    from .denoise.checkpoint import CheckpointError, build_model_from_checkpoint

    try:
        build_model_from_checkpoint(scene.denoiser.checkpoint)
    except CheckpointError as e:
        raise SceneError(scene_file, "denoiser.checkpoint", str(e)) from None


def kernel_cache_is_cold(device: str) -> bool:
    """True when at least half of foam_warp's Warp modules with kernels have no binary for
    ``device`` in Warp's kernel cache (``wp.config.kernel_cache_dir``), so the run will compile them.

    Uses Warp's module registry and cache naming; on any change there it answers False (no
    notice) rather than fail a run."""
    import warp as wp

    from . import simulation  # noqa: F401  (registers the solver's and the maps' kernel modules)
    from .foam import system  # noqa: F401

    try:
        dev = wp.get_device(device)
        modules = foam_warp_modules()
        missing = sum(not has_cached_binary(m, dev) for m in modules)
        return bool(modules) and 2 * missing >= len(modules)
    except Exception:  # an optimisation of the user's patience, never a reason to fail
        return False


def foam_warp_modules() -> list:
    """The registered Warp modules of foam_warp that hold kernels."""
    from warp._src.context import user_modules

    return [m for name, m in list(user_modules.items()) if name.startswith("foam_warp.") and m.kernels]


def has_cached_binary(module, device) -> bool:
    """Whether Warp's kernel cache holds ``module``'s binary for ``device``, under the name
    ``Module.load`` looks for (the block size of a launch without one: 1 on the CPU)."""
    import warp as wp
    from warp._src.context import _resolve_launch_block_dim

    block_dim = _resolve_launch_block_dim(device, module.options["block_dim"])
    folder = os.path.join(wp.config.kernel_cache_dir, module.get_module_identifier(block_dim))
    return os.path.exists(os.path.join(folder, module._get_compile_output_name(device, block_dim=block_dim)))
