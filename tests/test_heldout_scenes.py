"""The held-out evaluation scenes (training/heldout/, never training data) load and run."""
from pathlib import Path

import numpy as np
import pytest

from foam_warp.scene.loader import load_scene
from foam_warp.simulation import Simulation

HELDOUT = Path(__file__).resolve().parents[1] / "training" / "heldout"
SCENES = sorted(HELDOUT.glob("*.yaml"))
SHIPPED = {p.stem for p in (HELDOUT.parents[1] / "scenes").glob("*.yaml")}


def test_three_heldout_scenes_not_among_the_training_scenes():
    assert len(SCENES) == 3
    for path in SCENES:
        scene = load_scene(path)
        assert path.stem not in SHIPPED and scene.name not in SHIPPED
        assert "held-out" in path.read_text().splitlines()[0].lower()
        assert scene.denoiser.kind == "network" and scene.denoiser.checkpoint == "default"
        assert tuple(scene.screen.resolution) == (400, 300) and scene.foam.enabled


@pytest.mark.parametrize("path", SCENES, ids=lambda p: p.stem)
def test_heldout_scene_runs(path):
    scene = load_scene(path, ["domain.resolution=16", "time.frames=2", "denoiser.kind=adaptive"])
    sim = Simulation(scene, scene_path=str(path), device="cpu", write_outputs=False)
    records = list(sim.frames())
    assert len(records) == 2
    maps = sim.screen.maps
    M = maps.mask.numpy()
    assert M.any()
    assert np.all(np.isfinite(maps.accel_f.numpy()[M > 0.5])) and np.all(np.isfinite(maps.depth_f.numpy()[M > 0.5]))
    assert all(r["foam"]["foam_count"] >= 0 for r in records)
    water = sim.solver.water
    n = int(water.particle_count.numpy()[0])
    assert n > 0
    assert np.all(np.isfinite(water.particle_x.numpy()[:n])) and np.all(np.isfinite(water.particle_v.numpy()[:n]))
