"""Every shipped scene runs for 2 frames at tiny size (issue 2 point 8, issue 4 point 8)."""
from pathlib import Path

import numpy as np
import pytest

from foam_warp.scene.loader import load_scene
from foam_warp.simulation import Simulation

SCENES = sorted((Path(__file__).resolve().parents[1] / "scenes").glob("*.yaml"))
TINY = [
    "domain.resolution=12", "time.frames=2", "screen.resolution=[40, 30]",
    "foam.max_particles=20000", "denoiser.kind=adaptive",
]


@pytest.mark.parametrize("path", SCENES, ids=[p.stem for p in SCENES])
def test_scene_runs_tiny(path, tmp_path, device):
    scene = load_scene(path, TINY + [f"output.dir={tmp_path / 'out'}", "output.maps=true", "output.preview=true"])
    sim = Simulation(scene, scene_path=path, device=device)
    records = sim.run()
    assert [r["frame"] for r in records] == [1, 2]
    water = sim.solver.water
    n = records[-1]["particles"]
    x = water.particle_x.numpy()[:n]
    assert np.isfinite(x).all()
    lo, hi = np.array(sim.solver.grid.lower), np.array(sim.solver.grid.upper)
    assert (x >= lo).all() and (x <= hi).all()
    out = tmp_path / "out"
    assert (out / f"{scene.name}.usda").exists()
    assert (out / "frames" / "0002.usdc").exists()
    assert (out / "maps" / "0002.exr").exists()
    assert (out / "preview" / "0002.png").exists()
    assert (out / "run.json").exists()


def test_shipped_network_denoiser_in_the_loop(tmp_path, device):
    """`denoiser: {kind: network, checkpoint: default}` loads the shipped weights and cleans the maps."""
    path = SCENES[0].parent / "two_boxes.yaml"
    overrides = [o for o in TINY if not o.startswith("denoiser")] + [
        "denoiser.kind=network", "denoiser.checkpoint=default", f"output.dir={tmp_path}", "output.usd=false"]
    sim = Simulation(load_scene(path, overrides), scene_path=path, device=device)
    sim.run()
    ch = sim.screen.channels()
    covered = ch["M"] > 0
    assert covered.any()
    assert np.isfinite(ch["Zstar"][covered]).all() and np.isfinite(ch["Dstar"][covered]).all()
    assert (ch["Dstar"][~covered] == 0).all() and np.isinf(ch["Zstar"][~covered]).all()
