"""The frame's statistics come back in one copy (issue 12 point 5): typed views of one device
buffer, and a frame of a simulation with foam reads the water's, the guard's and the foam's
counters with a single copy, giving what each part reads on its own."""
from pathlib import Path

import numpy as np
import pytest
import warp as wp

from foam_warp.scene.loader import load_scene
from foam_warp.sim.readback import Readback
from foam_warp.simulation import Simulation

SCENE = Path(__file__).resolve().parents[1] / "scenes" / "dam_break.yaml"


def test_views_of_one_buffer_round_trip(device):
    rb = Readback(device, capacity_bytes=256)
    a, b, c = rb.zeros(3, wp.float64), rb.zeros(5, float), rb.zeros(2, wp.int64)
    a.assign(np.array([1.5, -2.0, 3.25]))
    b.assign(np.arange(5, dtype=np.float32) / 4)
    c.assign(np.array([2**40, -7], dtype=np.int64))
    rb.fetch()
    assert rb.reads == 1
    assert rb.host(a).tolist() == [1.5, -2.0, 3.25] and rb.host(c).tolist() == [2**40, -7]
    assert rb.host(b).dtype == np.float32 and rb.host(b).tolist() == [0.0, 0.25, 0.5, 0.75, 1.0]
    rb.fetch()                      # nothing marked: no copy
    assert rb.reads == 1
    b.zero_()
    rb.mark()
    rb.fetch()
    assert rb.reads == 2 and not rb.host(b).any() and rb.host(a).tolist() == [1.5, -2.0, 3.25]
    with pytest.raises(ValueError, match="more than the readback"):
        rb.zeros(64, wp.float64)


def test_a_frame_reads_its_statistics_in_one_copy(device, tmp_path):
    scene = load_scene(SCENE, ["domain.resolution=16", "screen.resolution=[80, 60]", "time.frames=8",
                               "denoiser.kind=adaptive", f"output.dir={tmp_path}"])
    sim = Simulation(scene, SCENE, device=device, write_outputs=False)
    rb = sim.solver.readback
    assert sim.foam.readback is rb and sim.guard.readback is rb
    for _ in range(6):   # the first foam at frame 4
        before = rb.reads
        record = sim.advance_frame()
        assert rb.reads == before + 1
    assert record["foam"]["foam_count"] > 0 and record["max_water_speed"] > 0
    # each part read alone (fresh gathers, own copies) gives the frame's values
    assert sim.foam.frame_stats() == record["foam"]
    sim.guard.measure()
    alone = sim.guard.read()
    assert alone == {k: record[k] for k in alone}
    assert rb.reads == before + 3
