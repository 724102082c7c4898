"""Golden frames: the CPU state of `dam_break` and a small `two_boxes`, frame by frame, bit for bit.

Each frame is reduced to SHA-256 digests of the live water (positions, velocities, ids), the live
foam (positions, ids, kinds), the refined maps Z* and D*, and the frame record without its wall
times. The digests in ``tests/golden/frames.json`` were made by the code before the state was made
explicit (docs/design.md#determinism: the CPU gives the same bits run after run); a change of any
digest is a change of behaviour. ``FOAM_WARP_GOLDEN_WRITE=1`` rewrites the file.
"""
import hashlib
import json
import os
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = Path(__file__).parent / "golden" / "frames.json"
FRAMES = 6
SCENES = {
    "dam_break": (ROOT / "scenes" / "dam_break.yaml", [f"time.frames={FRAMES}"]),
    "two_boxes": (ROOT / "scenes" / "two_boxes.yaml",
                  [f"time.frames={FRAMES}", "domain.resolution=24", "screen.resolution=[100,75]",
                   "denoiser.kind=adaptive", "foam.max_particles=100000"]),
}
TIMINGS = ("wall_ms", "ms_per_step", "flip_ms_per_step")


def _digest(*arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def frame_digests(sim, record: dict) -> dict:
    """The digests of the state ``sim`` holds after the frame of ``record`` (module docstring)."""
    water = sim.solver.water
    n = int(water.particle_count.numpy()[0])
    out = {"water": _digest(water.particle_x.numpy()[:n], water.particle_v.numpy()[:n],
                            water.particle_id.numpy()[:n])}
    if sim.foam is not None:
        foam = sim.foam.foam
        m = int(foam.foam_count.numpy()[0])
        out["foam"] = _digest(foam.foam_x.numpy()[:m], foam.foam_id.numpy()[:m], foam.foam_kind.numpy()[:m])
    maps = sim.screen.maps
    out["maps"] = _digest(maps.depth_f.numpy(), maps.accel_f.numpy())
    kept = {k: v for k, v in record.items() if k not in TIMINGS}
    out["record"] = hashlib.sha256(json.dumps(kept, sort_keys=True).encode()).hexdigest()
    return out


def run_scene(name: str, tmp_path) -> list[dict]:
    from foam_warp.scene.loader import load_scene
    from foam_warp.simulation import Simulation

    path, sets = SCENES[name]
    scene = load_scene(path, sets + [f"output.dir={tmp_path / name}"])
    sim = Simulation(scene, scene_path=path, device="cpu", write_outputs=False)
    return [frame_digests(sim, record) for record in sim.frames()]


@pytest.mark.parametrize("name", sorted(SCENES))
def test_frames_equal_the_golden_state(name, tmp_path):
    got = run_scene(name, tmp_path)
    if os.environ.get("FOAM_WARP_GOLDEN_WRITE") == "1":
        golden = json.loads(GOLDEN.read_text()) if GOLDEN.exists() else {}
        golden[name] = got
        GOLDEN.write_text(json.dumps(golden, indent=1, sort_keys=True) + "\n")
    golden = json.loads(GOLDEN.read_text())[name]
    assert len(got) == len(golden) == FRAMES
    for frame, (a, b) in enumerate(zip(got, golden), start=1):
        assert a == b, f"frame {frame}: {[k for k in a if a[k] != b.get(k)]} changed"
    assert len({f["foam"] for f in got}) == FRAMES   # the foam is there, and moves
