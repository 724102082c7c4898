"""Command line: ``python -m foam_warp.run SCENE [--device ...] [--frames N] [--out DIR] [--set K=V]... [--overwrite | --resume] [--profile]
[--water-from DIR]`` (``--water-from``: foam only, on a cached run's water, foam_warp/foam/rerun.py).

Loads and validates the scene, picks the device, refuses scenes that cannot fit in its
memory and output folders it may not write into (``foam_warp.io.outdir``), then runs the
simulation with a progress bar (warnings print above it, one line each; ``--profile`` prints the
per-stage table at the end). ``--resume`` and ``--water-from`` start from the earlier run's own
resolved scene (its ``run.json``), so its ``--set`` and ``--frames`` need not be repeated: a
resume takes all of it (``--frames N`` extends the run to N frames), a foam re-run the parts that
decide the water and its frames (``foam.rerun.WATER_SECTIONS``, ``time``), the rest from SCENE;
the options given apply on top. Warp's notice of a missing CUDA driver is shown only when
``--device`` asks for CUDA. Exit codes: 0 done; 1 writing an output failed (one line, the
frames written before stay valid); 2 a mistake in the input (``error:
<message>``, one line); 3 the simulation blew up (one line naming the frame and the quantity;
the cache ends at the frame before); 130 interrupted (Ctrl-C) and 143 terminated (SIGTERM),
both after writing every frame already simulated.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import warnings
from pathlib import Path

from .device import check_memory_fit, resolve_device
from .preflight import announce, preflight
from .scene.errors import SceneError, UserError
from .scene.loader import load_scene

EXIT_WRITE_FAILED = 1
EXIT_USER_ERROR = 2
EXIT_BLOW_UP = 3
EXIT_INTERRUPTED = 130
EXIT_TERMINATED = 143


class Terminated(KeyboardInterrupt):
    """SIGTERM, handled like Ctrl-C (the frames already simulated are written)."""


def _on_sigterm(signum, frame):
    raise Terminated()


def _show_warning(message, category, filename, lineno, file=None, line=None):
    from tqdm import tqdm

    tqdm.write(f"warning: {message}", file=sys.stderr)   # above the progress bar, if one is drawn


class _Parser(argparse.ArgumentParser):
    """Command-line mistakes in one line, like every other input mistake (exit code 2)."""

    def error(self, message):
        self.exit(EXIT_USER_ERROR, f"error: {self.prog}: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="python -m foam_warp.run",
                                     description="Simulate a foam_warp scene and write its USD cache.")
    parser.add_argument("scene", help="scene file (YAML), e.g. scenes/dam_break.yaml")
    parser.add_argument("--device", default="auto", help="auto (default: cuda:0 if present, else cpu) | cpu | cuda | cuda:N")
    parser.add_argument("--frames", type=int, help="number of frames to simulate (overrides time.frames)")
    parser.add_argument("--out", help="output folder (overrides output.dir)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a scene key, e.g. --set domain.resolution=64 --set solids[0].motion.angular_velocity=3")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace an earlier run in the output folder (only the files it wrote)")
    parser.add_argument("--resume", action="store_true",
                        help="continue the run in the output folder from its last checkpoint, with its scene "
                             "(run.json); with --frames N, up to frame N")
    parser.add_argument("--profile", action="store_true",
                        help="synchronise the device around every stage for exact per-stage times, printed at the "
                             "end and in run.json (slower)")
    parser.add_argument("--water-from", metavar="DIR",
                        help="re-run only the foam on the water of an earlier run's output folder (its USD cache; "
                             "its water settings and frames unless given)")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from .guard import BlowUp
    from .io.writer import WriterError

    previous = signal.signal(signal.SIGTERM, _on_sigterm)
    shown, warnings.showwarning = warnings.showwarning, _show_warning
    try:
        return _run(args)
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USER_ERROR
    except BlowUp as e:
        print(f"error: blow-up: {e}", file=sys.stderr)
        return EXIT_BLOW_UP
    except WriterError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_WRITE_FAILED
    except Terminated:
        print("terminated", file=sys.stderr)
        return EXIT_TERMINATED
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        signal.signal(signal.SIGTERM, previous)
        warnings.showwarning = shown


def _run(args) -> int:
    overrides = list(args.overrides)
    if args.frames is not None:
        overrides.append((f"time.frames={args.frames}", "--frames"))
    if args.out is not None:
        overrides.append((f"output.dir={json.dumps(args.out)}", "--out"))
    scene = load_scene(args.scene, overrides)
    cache = None
    if args.water_from is not None:
        if args.resume:
            raise UserError("--resume: a foam re-run from a water cache (--water-from) cannot be resumed; "
                            "run it again with --overwrite")
        if not scene.foam.enabled:
            raise SceneError(args.scene, "foam.enabled", "is false, but --water-from re-runs only the foam; "
                                                         "set foam.enabled: true (or run without --water-from)")
        from .foam.rerun import WaterCache

        cache = WaterCache(args.water_from)
        scene = load_scene(args.scene, _cache_overrides(cache) + overrides)
    elif args.resume:
        scene = _resumed_scene(args.scene, scene, overrides)

    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    if args.device.strip().lower() == "auto":
        _init_warp(args.device)   # resolve_device asks Warp for CUDA devices: Warp starts here
    device = resolve_device(args.device)
    check_memory_fit(scene, device, scene_file=args.scene)
    out_dir = Path(scene.output.dir)
    preflight(scene, args.scene)
    if cache is not None:
        cache.check(scene, out_dir)   # before prepare(): --overwrite must never reach the cache itself
    resume_frame = _prepare(scene, args)
    _init_warp(args.device)   # on the CPU, not before: a refused run leaves Warp's kernel cache alone
    announce(scene, device, frames=0 if cache is not None else scene.time.frames - (resume_frame or 0))

    if cache is not None:
        from .foam.rerun import rerun_simulation

        sim = rerun_simulation(scene, cache, scene_path=Path(args.scene), device=device, profile=args.profile)
    else:
        from .simulation import Simulation

        sim = Simulation(scene, scene_path=Path(args.scene), device=device, resume_frame=resume_frame,
                         profile=args.profile)
        if resume_frame is not None:   # said once the checkpoint has passed its checks and is restored
            from .checkpoint import checkpoint_path

            print(f"resuming from frame {resume_frame} ({checkpoint_path(out_dir, resume_frame).relative_to(out_dir)})",
                  file=sys.stderr)
    from tqdm import tqdm

    with tqdm(total=scene.time.frames, initial=sim.frame, desc=scene.name, unit="frame", dynamic_ncols=True) as bar:
        def progress(stats: dict) -> None:
            bar.set_postfix_str(
                f"frame {stats['frame']}, {stats['flip_ms_per_step']:.1f} ms/step, {stats['particles']:,} particles, "
                f"{stats['foam']:,} foam, {stats['pressure_iterations']} CG it", refresh=False)
            bar.update(1)

        sim.run(progress=progress)
    if args.profile:
        from .stage_clock import format_table

        print(format_table(sim.stage_timings()))
    print(f"wrote {out_dir}")
    return 0


def _as_overrides(sections: dict, option: str) -> list[tuple[str, str]]:
    """``sections`` (top-level keys of a resolved scene) as overrides made by ``option``."""
    return [(f"{key}={json.dumps(value)}", option) for key, value in sections.items()]


def _resumed_scene(scene_file, scene, overrides):
    """The scene of the run in ``scene.output.dir`` (its run.json) with ``overrides`` on top;
    ``scene`` itself when there is no readable run there (``prepare`` then says why)."""
    from .io.manifest import summary_value
    from .io.outdir import earlier_run

    out_dir = Path(scene.output.dir)
    earlier = summary_value(earlier_run(out_dir), "scene", dict)
    if earlier is None:
        return scene
    earlier = dict(earlier)
    if isinstance(earlier.get("output"), dict):
        earlier["output"] = {**earlier["output"], "dir": str(out_dir)}
    return load_scene(scene_file, _as_overrides(earlier, "--resume") + overrides)


def _cache_overrides(cache) -> list[tuple[str, str]]:
    """What a foam re-run takes from the water cache's scene: the sections that decide the water
    and ``time``, its frames cut to those the cache's root names (a run that stopped early names
    its last complete frame; a frame it names but lacks is refused by ``WaterCache.check``)."""
    from .foam.rerun import WATER_SECTIONS

    sections = {k: cache.resolved[k] for k in (*WATER_SECTIONS, "time") if k in cache.resolved}
    time = sections.get("time")
    if isinstance(time, dict) and isinstance(time.get("frames"), int):
        named = cache.frames.last(time["frames"])
        sections["time"] = {**time, "frames": named or time["frames"]}
    return _as_overrides(sections, "--water-from")


def _prepare(scene, args) -> int | None:
    """``io.outdir.prepare``, and for a resume the frame it restarts from. The run may have
    planned fewer frames than ``scene`` (``--frames N`` extends it)."""
    from .io.manifest import summary_value
    from .io.outdir import earlier_run, prepare

    if not args.resume:
        return prepare(scene, overwrite=args.overwrite, resume=False)
    out_dir = Path(scene.output.dir)
    planned = summary_value(earlier_run(out_dir), "scene.time.frames", int)
    compared = scene
    if planned is not None and planned != scene.time.frames:   # compared as the run was planned
        compared = scene.model_copy(update={"time": scene.time.model_copy(update={"frames": planned})})
    frame = prepare(compared, overwrite=args.overwrite, resume=True)
    if scene.time.frames <= frame:
        raise UserError(f"time.frames: --resume: the run in {out_dir} is checkpointed at frame {frame} and "
                        f"time.frames is {scene.time.frames}, so nothing is left to simulate; pass --frames N "
                        f"above {frame} to extend it")
    return frame


def _init_warp(device: str) -> None:
    """``wp.init()``; unless ``device`` asks for CUDA, without the line Warp's native library
    prints on stderr where no CUDA driver loads (a CPU run needs none)."""
    import warp as wp

    if device.strip().lower().startswith("cuda"):
        wp.init()
        return
    sys.stderr.flush()
    try:
        saved = os.dup(2)
    except OSError:   # no stderr to quieten
        wp.init()
        return
    try:
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, 2)
        os.close(null)
        wp.init()
    finally:
        os.dup2(saved, 2)
        os.close(saved)


if __name__ == "__main__":
    sys.exit(main())
