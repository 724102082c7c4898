"""No foam in free fall (docs/foam.md): the maps' D is the acceleration other than free flight,
min(|a|, |a - b|) with b the body forces, so a falling block emits nothing until it strikes the
pool or the sphere below it, and foams after."""
import math

import numpy as np
import pytest
import warp as wp

from benchmarks.foam_defaults import ROOT
from foam_warp.kernels import foam_water
from foam_warp.scene.loader import load_scene
from foam_warp.simulation import Simulation

SCENES = ROOT / "benchmarks" / "scenes"
SMALL = ["domain.resolution=20", "fluid.particles_per_cell=4", "screen.resolution=[100, 75]"]


def _foam_per_frame(name: str, device: str, frames: int) -> tuple[list[int], float]:
    path = SCENES / f"{name}.yaml"
    scene = load_scene(path, SMALL + [f"time.frames={frames}"])
    sim = Simulation(scene, path, device=device, write_outputs=False)
    counts = [int(r["foam"]["foam_emitted_total"]) for r in sim.frames()]
    return counts, 1.0 / scene.time.fps


def _contact_time(drop: float) -> float:
    """When a block released at rest has fallen ``drop`` metres."""
    return math.sqrt(2.0 * drop / 9.81)


@pytest.mark.parametrize("name, drop, frames, after", [
    ("drop_pool", 0.48 - 0.04, 14, 50),      # the block's bottom to the pool's surface
    ("drop_sphere", 0.48 - 0.24, 12, 1),     # the block's bottom to the sphere's top
])
def test_dropped_block_foams_only_after_contact(name, drop, frames, after, device):
    counts, dt = _foam_per_frame(name, device, frames)
    contact = _contact_time(drop)
    before = [c for f, c in enumerate(counts, 1) if f * dt < contact - 0.02]
    assert len(before) >= 5 and max(before) == 0, counts
    assert counts[-1] >= after, counts


def test_speed_change_matches_numpy(device):
    """d = min(|a|, |a - b(x)|) dt against NumPy, with gravity and one vortex field."""
    from foam_warp.scene.objects import ForceConfig
    from foam_warp.sim.forces import BodyForces
    from foam_warp.sim.grid import Grid

    rng = np.random.default_rng(3)
    n, dt = 257, 0.01
    g = (0.0, -9.81, 0.0)
    force = ForceConfig(type="vortex", center=(0.5, 0.0, 0.5), axis=(0.0, 1.0, 0.0), strength=0.02, softening=0.01)
    forces = BodyForces(g, [force], Grid.from_domain((0, 0, 0), (1, 1, 1), 8), device)
    x = rng.uniform(0, 1, (n, 3)).astype(np.float32)
    a = rng.normal(0, 8, (n, 3)).astype(np.float32)
    a[:20] = 0.0                                              # at rest
    a[20:40] = g                                              # free fall, where the vortex is weak
    dv = wp.zeros(n, dtype=float, device=device)
    foam_water.speed_change(wp.array(a, dtype=wp.vec3, device=device), wp.array(x, dtype=wp.vec3, device=device),
                            wp.array([n], dtype=wp.int32, device=device), dt, forces, dv)
    r = x.astype(np.float64) - force.center
    r[:, 1] = 0.0
    q = (r ** 2).sum(1) + force.softening
    b = np.asarray(g) + force.strength * np.cross([0.0, 1.0, 0.0], r) / (q * q)[:, None]
    want = np.minimum(np.linalg.norm(a, axis=1), np.linalg.norm(a - b, axis=1)) * dt
    np.testing.assert_allclose(dv.numpy(), want, rtol=1e-5, atol=1e-6)
    assert np.all(dv.numpy()[:20] == 0.0)
