"""Command line: ``python -m foam_warp.run SCENE [--device ...] [--frames N] [--out DIR] [--set K=V]... [--overwrite | --resume] [--profile]
[--water-from DIR]`` (``--water-from``: foam only, on a cached run's water, foam_warp/foam/rerun.py).

Loads and validates the scene, picks the device, refuses scenes that cannot fit in its
memory and output folders it may not write into (``foam_warp.io.outdir``), then runs the
simulation with a progress bar. Exit codes: 0 done; 1 writing an output failed (one line, the
frames written before stay valid); 2 a mistake in the input (``error:
<message>``, one line); 3 the simulation blew up (one line naming the frame and the quantity;
the cache ends at the frame before); 130 interrupted (Ctrl-C) and 143 terminated (SIGTERM),
both after writing every frame already simulated.
"""
from __future__ import annotations

import argparse
import json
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
    print(f"warning: {message}", file=sys.stderr)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m foam_warp.run",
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
                        help="continue the run in the output folder from its last checkpoint (same scene)")
    parser.add_argument("--profile", action="store_true",
                        help="synchronise the device around every stage for exact per-stage times in run.json (slower)")
    parser.add_argument("--water-from", metavar="DIR",
                        help="re-run only the foam on the water of an earlier run's output folder (its USD cache)")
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
    if args.water_from is not None and not scene.foam.enabled:
        raise SceneError(args.scene, "foam.enabled", "is false, but --water-from re-runs only the foam; "
                                                     "set foam.enabled: true (or run without --water-from)")

    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    device = resolve_device(args.device)
    check_memory_fit(scene, device, scene_file=args.scene)
    out_dir = Path(scene.output.dir)
    preflight(scene, args.scene)
    cache = None
    if args.water_from is not None:
        if args.resume:
            raise UserError("--resume: a foam re-run from a water cache (--water-from) cannot be resumed; "
                            "run it again with --overwrite")
        from .foam.rerun import WaterCache

        cache = WaterCache(args.water_from)
        cache.check(scene, out_dir)   # before prepare(): --overwrite must never reach the cache itself
    from .io.outdir import prepare

    resume_frame = prepare(scene, overwrite=args.overwrite, resume=args.resume)
    announce(scene, device)

    if cache is not None:
        from .foam.rerun import WaterFromCache

        sim = WaterFromCache(scene, cache, scene_path=Path(args.scene), device=device, profile=args.profile)
    else:
        from .simulation import Simulation

        sim = Simulation(scene, scene_path=Path(args.scene), device=device, resume_frame=resume_frame,
                         profile=args.profile)
    from tqdm import tqdm

    with tqdm(total=scene.time.frames, initial=sim.frame, desc=scene.name, unit="frame", dynamic_ncols=True) as bar:
        def progress(stats: dict) -> None:
            bar.set_postfix_str(
                f"frame {stats['frame']}, {stats['flip_ms_per_step']:.1f} ms/step, {stats['particles']:,} particles, "
                f"{stats['foam']:,} foam, {stats['pressure_iterations']} CG it", refresh=False)
            bar.update(1)

        sim.run(progress=progress)
    print(f"wrote {out_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
