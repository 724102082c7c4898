"""No foam particle inside a solid at any written frame (issue 11 point 3): a static box in a
tiny dam break and two_boxes' rotating boxes, every frame, every foam particle."""
from pathlib import Path

import pytest

from foam_warp.scene.loader import load_scene
from foam_warp.simulation import Simulation

SCENES = Path(__file__).resolve().parents[1] / "scenes"
BOX = ("solids=[{name: block, shape: box, center: [0.62, 0.12, 0.5], size: [0.12, 0.24, 0.5],"
       " motion: {type: static}}]")
CASES = {
    "dam_break_static_box": (SCENES / "dam_break.yaml", [BOX, "domain.resolution=16", "screen.resolution=[100, 75]",
                                                         "time.frames=10"]),
    "two_boxes_rotating": (SCENES / "two_boxes.yaml", ["domain.resolution=24", "screen.resolution=[100, 75]",
                                                       "time.frames=6", "time.dt=0.0166667",
                                                       "denoiser.kind=adaptive"]),
}


@pytest.mark.parametrize("name", CASES)
def test_no_foam_inside_solids_at_any_frame(name, device, tmp_path):
    path, overrides = CASES[name]
    scene = load_scene(path, overrides + ["foam.max_particles=50000", "foam.rate=1.0e7",
                                          f"output.dir={tmp_path / 'out'}"])
    sim = Simulation(scene, path, device=device, write_outputs=False)
    solids = sim.solver.solids
    seen = 0
    for record in sim.frames():
        x = sim.foam.host_arrays()["positions"]
        seen += len(x)
        if len(x):
            phi, _, _ = solids.query(x, record["time"])
            assert phi.min() >= 0.0, f"frame {record['frame']}: {int((phi < 0).sum())} foam particles inside"
    assert seen > 0  # the check saw foam
