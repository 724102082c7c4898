"""The memory check counts what a Simulation really allocates: grid, water, foam, maps."""
import numpy as np
import pytest
import warp as wp

from foam_warp.device import DeviceError, check_memory_fit, estimate_memory
from foam_warp.scene.loader import validate_scene


def _array_bytes(*roots) -> int:
    """Bytes of every distinct ``wp.array`` reachable from ``roots`` through attributes,
    lists, tuples and dicts (CG's preallocated buffers included)."""
    seen, found = set(), {}
    stack = list(roots)
    device_type = type(wp.get_device("cpu"))
    while stack:
        obj = stack.pop()
        if id(obj) in seen or isinstance(obj, (str, bytes, int, float, bool, type(None), np.ndarray, type, device_type)):
            continue
        seen.add(id(obj))
        if isinstance(obj, wp.array):
            found[obj.ptr or id(obj)] = obj.capacity or 0
        elif isinstance(obj, dict):
            stack.extend(obj.values())
        elif isinstance(obj, (list, tuple, set)):
            stack.extend(obj)
        elif hasattr(obj, "__dict__"):
            stack.extend(vars(obj).values())
    return sum(found.values())


def _scene(resolution=32, screen=(200, 150), foam=100_000, denoiser="adaptive"):
    return validate_scene({
        "name": "m", "time": {"frames": 2},
        "domain": {"upper": [1, 0.5, 0.5], "resolution": resolution},
        "fluid": {"blocks": [{"lower": [0, 0, 0], "upper": [0.5, 0.3, 0.5]}]},
        "screen": {"resolution": list(screen)}, "foam": {"max_particles": foam},
        "denoiser": {"kind": denoiser}, "output": {"usd": False}})


def test_estimate_matches_the_real_allocations():
    from foam_warp.simulation import Simulation

    scene = _scene()
    sim = Simulation(scene, device="cpu", write_outputs=False)
    est = estimate_memory(scene)
    screen = _array_bytes(sim.screen, sim.foam.triangles)
    foam = _array_bytes(sim.foam) - _array_bytes(sim.foam.triangles)
    water_and_grid = _array_bytes(sim.solver, sim.foam_water)  # FoamWater borrows the solver's scratch
    assert screen == pytest.approx(est.screen, rel=0.05)
    assert foam == pytest.approx(est.foam, rel=0.02)
    assert water_and_grid == pytest.approx(est.water + est.grid, rel=0.10)



def test_estimate_without_foam_leaves_out_the_foam_fields():
    from foam_warp.simulation import Simulation

    scene = _scene()
    scene.foam.enabled = False
    sim = Simulation(scene, device="cpu", write_outputs=False)
    est = estimate_memory(scene)
    assert sim.foam is None and sim.foam_water.fields is None and est.foam == 0
    assert _array_bytes(sim.solver, sim.foam_water) == pytest.approx(est.water + est.grid, rel=0.10)


def test_screen_maps_and_network_are_counted():
    small, big = estimate_memory(_scene(screen=(400, 300))), estimate_memory(_scene(screen=(8000, 8000)))
    assert big.screen > 8000 * 8000 * 300  # maps, filters and foam triangles: > 300 bytes a node
    network = estimate_memory(_scene(screen=(400, 300), denoiser="network"))
    assert network.screen - small.screen >= 400 * 300 * 1024
    with pytest.raises(DeviceError) as info:
        check_memory_fit(_scene(screen=(8000, 8000)), "cpu", free=8 * 2**30)
    assert info.value.key_path == "screen.resolution" and "8000x8000 maps" in str(info.value)


def test_foam_capacity_counted_at_its_real_size():
    est = estimate_memory(_scene(foam=10_000_000))
    assert est.foam == 10_000_000 * 96  # two FoamStates (44 bytes each) and the alive flag and slot
    with pytest.raises(DeviceError) as info:
        check_memory_fit(_scene(foam=10_000_000), "cpu", free=2**29)
    assert info.value.key_path == "foam.max_particles"


def test_emitter_rate_named_when_it_brings_the_water():
    scene = validate_scene({
        "name": "e", "time": {"frames": 100, "fps": 1, "dt": 0.5},
        "domain": {"upper": [1, 1, 1], "resolution": 64},
        "emitters": [{"shape": "sphere", "center": [0.5, 0.5, 0.5], "radius": 0.1, "rate": 0.009}],
        "foam": {"enabled": False}, "denoiser": {"kind": "none"}})   # 0.9 m^3: ~1.9M particles, ~0.33 GB
    with pytest.raises(DeviceError) as info:
        check_memory_fit(scene, "cpu", free=2**27)
    assert info.value.key_path == "emitters[0].rate"


def test_particle_count_fits_32_bit_indices():
    scene = _scene(resolution=1024)
    scene.fluid.particles_per_cell = 64
    scene.fluid.blocks[0].upper = (1.0, 0.5, 0.5)
    with pytest.raises(DeviceError) as info:
        check_memory_fit(scene, "cpu", free=2**80)
    assert info.value.key_path == "fluid.particles_per_cell" and "32-bit" in str(info.value)


def _snapshot_bytes(snapshots, prefixes) -> int:
    """Bytes of the host buffers in every slot of a ``HostSnapshots`` whose names start with ``prefixes``."""
    return sum(b.capacity for slot in list(snapshots._free.queue) for name, b in slot.buffers.items()
               if name.startswith(prefixes))


@pytest.mark.parametrize("foam_on", [True, False])
def test_host_buffers_of_the_outputs_match_the_real_allocations(tmp_path, foam_on):
    """The writer's two frame snapshots (USD particles, maps, preview) and the checkpoint's host
    copy of the state, as a run with every output on allocates them on the CPU."""
    from foam_warp.io.frame_output import FrameOutputs
    from foam_warp.simulation import Simulation

    scene = _scene()
    scene.foam.enabled = foam_on
    scene.output.dir = str(tmp_path / "run")
    scene.output.usd = scene.output.maps = scene.output.preview = True
    scene.output.checkpoint_every = 1
    sim = Simulation(scene, device="cpu")
    outputs = FrameOutputs(sim)
    try:
        outputs.submit_checkpoint({"frame": 0, "particles": int(sim.solver.water.particle_count.numpy()[0]),
                                   "foam": {"foam_count": 0}})
    finally:
        outputs.close()
    est = estimate_memory(scene, "cpu").host
    assert set(est) == {"output.usd", "output.maps", "output.preview", "output.checkpoint_every"}
    assert _snapshot_bytes(outputs.snapshots, ("water.", "foam.")) == pytest.approx(est["output.usd"], rel=0.02)
    assert _snapshot_bytes(outputs.snapshots, ("map_",)) == est["output.maps"]
    assert _snapshot_bytes(outputs.snapshots, ("preview",)) == est["output.preview"]
    assert _snapshot_bytes(outputs._ckpt_snapshots, ("",)) == pytest.approx(est["output.checkpoint_every"], rel=0.03)


def test_host_buffers_follow_the_output_settings():
    scene = _scene()
    assert estimate_memory(scene, "cpu", write_outputs=False).host == {}
    scene.output.checkpoint_every = 0
    assert estimate_memory(scene, "cpu").host == {}                     # output.usd off, no maps, no preview
    scene.output.checkpoint_every = scene.time.frames + 1              # never reached
    assert estimate_memory(scene, "cpu").host == {}
    scene.output.usd = True
    cpu, cuda = estimate_memory(scene, "cpu").host["output.usd"], estimate_memory(scene, "cuda:0").host["output.usd"]
    from foam_warp.io.frame_output import layer_workers

    workers = layer_workers("cuda:0")
    assert 2 * cuda == (2 + workers) * cpu     # two pinned snapshots + one shared-memory block per layer worker


def test_host_buffers_count_on_the_cpu_and_against_host_memory_on_cuda():
    scene = _scene(foam=2_000_000)
    scene.output.usd, scene.output.checkpoint_every = True, 1
    est = estimate_memory(scene, "cpu")
    with pytest.raises(DeviceError) as info:     # the device part fits, the outputs' host buffers do not
        check_memory_fit(scene, "cpu", free=est.device_total + est.host_total // 2)
    assert "host buffers of the outputs (output.usd: " in str(info.value)
    scene.output.checkpoint_every, scene.output.preview, scene.screen.spacing = 0, True, 40.0   # a huge preview image
    with pytest.raises(DeviceError) as info:
        check_memory_fit(scene, "cpu", free=estimate_memory(scene, "cpu").device_total + 2**20)
    assert info.value.key_path == "output.preview"
    scene.output.preview, scene.screen.spacing, scene.output.checkpoint_every = False, 1.0, 1
    cuda = estimate_memory(scene, "cuda:0")
    check_memory_fit(scene, "cuda:0", free=cuda.device_total, host_free=cuda.host_total)
    with pytest.raises(DeviceError) as info:
        check_memory_fit(scene, "cuda:0", free=2**40, host_free=cuda.host_total - 1)
    assert info.value.key_path == "output.usd" and "pinned host memory" in str(info.value)
    scene.output.usd = False
    with pytest.raises(DeviceError) as info:
        check_memory_fit(scene, "cuda:0", free=2**40, host_free=1000)
    assert info.value.key_path == "output.checkpoint_every"
