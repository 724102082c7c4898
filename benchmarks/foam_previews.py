"""Preview images of the shipped scenes on the foam defaults (README's figure, scenes/previews/).

``python -m benchmarks.foam_previews [--device cpu] [--resolution 48] [--frame 30]`` runs the
paper's four scenes (two_boxes, rotating_emitter, tornado, u_corridor) at ``--resolution`` cells
along the longest axis with their 400x300 maps and the dam break as shipped, every foam key at
its default, to frame ``--frame`` (t = 1 s at 30 fps), and writes scenes/previews/<scene>.png
(the Eq 13 preview of that frame), dam_break_Dstar.png (its false-colour D*/dt map with the
colour bar) and paper_scenes.png (the four paper scenes, 2 x 2). The foam count of each frame is
printed. Runs go to a temporary folder; only the PNGs are kept.
"""
from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PREVIEWS = ROOT / "scenes" / "previews"
PAPER = ("two_boxes", "rotating_emitter", "tornado", "u_corridor")


def run_scene(name: str, overrides: list[str], frame: int, device: str, work: Path) -> dict:
    from foam_warp.scene.loader import load_scene
    from foam_warp.simulation import Simulation

    path = ROOT / "scenes" / f"{name}.yaml"
    out = work / name
    scene = load_scene(path, overrides + [f"time.frames={frame}", f"output.dir={out}", "output.usd=false",
                                          "output.preview=true", "output.maps=true"])
    records = Simulation(scene, path, device=device).run()
    shutil.copyfile(out / "preview" / f"{frame:04d}.png", PREVIEWS / f"{name}.png")
    return {"scene": name, "water": records[-1]["particles"], "foam": records[-1]["foam"]["foam_count"], "out": out}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cpu")
    p.add_argument("--resolution", type=int, default=48, help="cells along the longest axis of the paper scenes")
    p.add_argument("--frame", type=int, default=30)
    args = p.parse_args(argv)
    from PIL import Image

    from foam_warp.io.atomic import atomic_write

    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        dam = run_scene("dam_break", [], args.frame, args.device, work)
        shutil.copyfile(dam["out"] / "maps" / f"{args.frame:04d}_D.png", PREVIEWS / "dam_break_Dstar.png")
        print(dam)
        for name in PAPER:
            print(run_scene(name, [f"domain.resolution={args.resolution}"], args.frame, args.device, work))
    tiles = [np.asarray(Image.open(PREVIEWS / f"{n}.png").convert("RGB")) for n in PAPER]
    grid = np.concatenate([np.concatenate(tiles[:2], axis=1), np.concatenate(tiles[2:], axis=1)], axis=0)
    with atomic_write(PREVIEWS / "paper_scenes.png", "wb") as f:
        Image.fromarray(grid).save(f, format="PNG")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
