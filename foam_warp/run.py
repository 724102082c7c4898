"""Command line: ``python -m foam_warp.run SCENE [--device ...] [--frames N] [--out DIR] [--set K=V]... [--overwrite]
[--water-from DIR]`` (``--water-from``: foam only, on a cached run's water, foam_warp/foam/rerun.py).

Loads and validates the scene, picks the device, refuses scenes that cannot fit in its
memory and output folders that would be overwritten, then runs the simulation with a
progress bar. Mistakes in the input print ``error: <message>`` and exit with code 2; an
interrupt (Ctrl-C) exits with code 130.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .device import check_memory_fit, resolve_device
from .scene.errors import UserError
from .scene.loader import load_scene

EXIT_USER_ERROR = 2
EXIT_INTERRUPTED = 130


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m foam_warp.run",
                                     description="Simulate a foam_warp scene and write its USD cache.")
    parser.add_argument("scene", help="scene file (YAML), e.g. scenes/dam_break.yaml")
    parser.add_argument("--device", default="auto", help="auto (default: cuda:0 if present, else cpu) | cpu | cuda | cuda:N")
    parser.add_argument("--frames", type=int, help="number of frames to simulate (overrides time.frames)")
    parser.add_argument("--out", help="output folder (overrides output.dir)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a scene key, e.g. --set domain.resolution=64 --set solids[0].motion.angular_velocity=3")
    parser.add_argument("--overwrite", action="store_true", help="replace the contents of an existing output folder")
    parser.add_argument("--water-from", metavar="DIR",
                        help="re-run only the foam on the water of an earlier run's output folder (its USD cache)")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return _run(args)
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def _run(args) -> int:
    overrides = list(args.overrides)
    if args.frames is not None:
        overrides.append(f"time.frames={args.frames}")
    if args.out is not None:
        overrides.append(f"output.dir={json.dumps(args.out)}")
    scene = load_scene(args.scene, overrides)

    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    device = resolve_device(args.device)
    check_memory_fit(scene, device)
    out_dir = Path(scene.output.dir)
    if args.water_from is not None:
        from .foam.rerun import WaterCache, WaterFromCache

        cache = WaterCache(args.water_from)
        cache.check(scene, out_dir)
        _check_output_dir(out_dir, args.overwrite)
        sim = WaterFromCache(scene, cache, scene_path=Path(args.scene), device=device, overwrite=args.overwrite)
    else:
        _check_output_dir(out_dir, args.overwrite)
        from .simulation import Simulation

        sim = Simulation(scene, scene_path=Path(args.scene), device=device, overwrite=args.overwrite)
    from tqdm import tqdm

    with tqdm(total=scene.time.frames, desc=scene.name, unit="frame", dynamic_ncols=True) as bar:
        def progress(stats: dict) -> None:
            bar.set_postfix_str(
                f"frame {stats['frame']}, {stats['ms_per_step']:.1f} ms/step, {stats['particles']:,} particles, "
                f"{stats['foam']:,} foam, {stats['pressure_iterations']} CG it", refresh=False)
            bar.update(1)

        sim.run(progress=progress)
    print(f"wrote {out_dir}")
    return 0


def _check_output_dir(out_dir: Path, overwrite: bool) -> None:
    """Refuses an output path that is a file, or a non-empty folder unless ``overwrite``."""
    if out_dir.exists() and not out_dir.is_dir():
        raise UserError(f"output.dir: {out_dir} exists and is not a folder")
    if out_dir.is_dir() and any(out_dir.iterdir()) and not overwrite:
        raise UserError(f"output.dir: {out_dir} exists and is not empty; pass --overwrite to replace its contents "
                        "or --out to write elsewhere")


if __name__ == "__main__":
    sys.exit(main())
