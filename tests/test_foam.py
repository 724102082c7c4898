"""Foam stage, emission and life: the Weber-weighted emission rate, positions, ids, lifetimes,
capacity and compaction, the preview render (Eq 13) and graph replay, against NumPy references
and invariants (the triangles: test_foam_triangles.py; the dynamics: test_foam_advect.py)."""
from types import SimpleNamespace

import numpy as np
import pytest
import warp as wp

from foam_warp.foam.system import FoamSystem
from foam_warp.io.preview import ALPHA, FOAM_COLOR, WATER_COLOR, PreviewRenderer, render_preview, write_preview
from foam_warp.kernels import foam_emit
from foam_warp.kernels.common import AIR, FLUID, SOLID
from foam_warp.screen.maps import MapState
from foam_warp.sim.grid import Grid
from test_foam_triangles import make_camera, np_ms_reference, np_project, np_unproject, smoothstep


def uniform_fields(grid, device, u=(0.0, 0.0, 0.0), fluid_below=None):
    """A hand-made GridState: constant face velocities; FLUID cells below y = fluid_below."""
    nx, ny, nz = grid.shape
    cell = np.zeros(grid.shape, np.int32)
    if fluid_below is not None:
        yc = grid.lower[1] + grid.dx * (np.arange(ny) + 0.5)
        cell[:, yc < fluid_below, :] = FLUID
    return SimpleNamespace(
        face_u=wp.array(np.full(grid.u_shape, u[0], np.float32), device=device),
        face_v=wp.array(np.full(grid.v_shape, u[1], np.float32), device=device),
        face_w=wp.array(np.full(grid.w_shape, u[2], np.float32), device=device),
        cell_type=wp.array(cell, dtype=wp.int32, device=device),
    )


def foam_config(**kw):
    base = dict(enabled=True, every_step=False, rate=1.0e6, acceleration=(2.0, 15.0), curvature=(3.0, 20.0),
                weber=(25.0, 400.0), max_particles=4096, lifetime=(0.2, 0.4))
    base.update(kw)
    return SimpleNamespace(**base)


GRID = Grid.from_domain((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), 16)


def set_triangles(system, tris, device):
    """Put world-space triangles (n, 3, 3) into the system, as the lifting stage would."""
    t = system.triangles
    n = tris.shape[0]
    world = np.zeros((t.tri_capacity, 3, 3), np.float32)
    world[:n] = tris
    t.tri_world.assign(wp.array(world, dtype=wp.vec3, device=device))
    t.tri_count.assign(wp.array([n], dtype=wp.int32, device=device))


def right_triangles(n, leg, z=0.5, x0=0.1, y0=0.6):
    tris = np.zeros((n, 3, 3), np.float32)
    for k in range(n):
        o = np.array([x0 + 0.7 * (k % 7) / 7.0, y0, z + 0.3 * (k // 7) / max(1, n // 7)], np.float32)
        tris[k] = [o, o + [leg, 0, 0], o + [0, leg, 0]]
    return tris


def expected_counts(cam, tris, speed, rate, elapsed, weight=1.0, weber=(25.0, 400.0)):
    """E_t of kernels/foam_emit.py in NumPy: rate * apparent area * C* * ramp(We) * elapsed."""
    e1, e2 = tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]
    centroid = tris.mean(axis=1)
    ray = centroid - cam.position
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    area = 0.5 * np.abs(np.einsum("ij,ij->i", np.cross(e1, e2), ray))
    we = foam_emit.WATER_DENSITY * speed**2 * foam_emit.WEBER_LENGTH / foam_emit.SURFACE_TENSION
    return rate * area * weight * smoothstep(we, *weber) * elapsed


def count(system, fields, candidate, rate, elapsed, frame, device):
    t = system.triangles
    foam_emit.emission_counts(t.tri_xy, t.tri_world, t.tri_count, candidate, system.camera.spacing,
                              system.camera.position, fields.face_u, fields.face_v, fields.face_w, fields.cell_type,
                              GRID.lower, GRID.dx, rate, elapsed, (25.0, 400.0), 3, frame, t.tri_expected, t.tri_emit)
    return t.tri_expected.numpy().copy(), t.tri_emit.numpy().copy()


def test_emission_counts_match_numpy(device):
    cam = make_camera()
    system = FoamSystem(foam_config(), GRID, cam, seed=3, device=device)
    speed = 1.2
    fields = uniform_fields(GRID, device, u=(speed, 0.0, 0.0))
    legs = np.array([0.001, 0.002, 0.004, 0.007, 0.01, 0.02, 0.05], np.float32)
    tris = np.concatenate([right_triangles(1, leg, x0=0.1 + 0.1 * k) for k, leg in enumerate(legs)])
    set_triangles(system, tris, device)
    nx, ny = cam.nodes
    weight = 0.37
    candidate = wp.array(np.full((ny, nx), weight, np.float32), device=device)  # C* sampled anywhere: 0.37
    rate, elapsed = 2.0e5, 1.0 / 30.0
    e, n = count(system, fields, candidate, rate, elapsed, 0, device)
    ref = expected_counts(cam, tris, speed, rate, elapsed, weight)
    np.testing.assert_allclose(e[: len(legs)], ref, rtol=1e-4)
    assert np.all(n[: len(legs)] >= np.floor(ref * (1 - 1e-4))) and np.all(n[: len(legs)] <= np.floor(ref) + 1)
    assert np.all(e[len(legs):] == 0.0) and np.all(n[len(legs):] == 0)
    # the rate is per second: doubling the frame rate halves each emission's expectation
    e2, _ = count(system, fields, candidate, rate, elapsed / 2.0, 0, device)
    np.testing.assert_allclose(2.0 * e2[: len(legs)], e[: len(legs)], rtol=1e-5)
    # slow water (We below the ramp) emits nothing
    slow = uniform_fields(GRID, device, u=(0.3, 0.0, 0.0))
    e3, n3 = count(system, slow, candidate, rate, elapsed, 0, device)
    assert np.all(e3 == 0.0) and np.all(n3 == 0)
    # stochastic rounding is unbiased: many equal triangles average to E
    many = right_triangles(700, 0.004)
    set_triangles(system, many, device)
    e4, n4 = count(system, fields, candidate, rate, elapsed, 1, device)
    s_many = e4[0]
    counts = n4[:700]
    assert set(np.unique(counts)) <= {int(np.floor(s_many)), int(np.floor(s_many)) + 1}
    frac = s_many - np.floor(s_many)
    assert abs(counts.mean() - s_many) < 4.0 * np.sqrt(frac * (1 - frac) / 700)


def test_no_emission_on_the_waters_contact_with_a_wall_or_a_solid(device):
    """The camera (z = 2.5, looking down -z) sees water pressed against the front wall z = 1,
    water seen through water against it, and water behind a solid: none is an air-water surface.
    Within two cells of such a triangle towards the camera the domain ends, or a solid comes
    before any air: it emits nothing. The others emit E_t as before, two and a half cells from the
    wall too, and a free surface that a solid hides (air, then the solid) as well."""
    cam = make_camera()
    system = FoamSystem(foam_config(), GRID, cam, seed=3, device=device)
    speed = 1.2
    fields = uniform_fields(GRID, device, u=(speed, 0.0, 0.0))   # AIR everywhere, then:
    dx = GRID.dx
    free = np.concatenate([right_triangles(2, 0.02, z=0.5, x0=0.1),
                           right_triangles(2, 0.02, z=1.0 - 2.5 * dx, x0=0.1, y0=0.8)])  # air in front
    wall = right_triangles(4, 0.02, z=1.0 - 0.5 * dx, x0=0.1, y0=0.3)    # pressed against the front wall
    through = right_triangles(4, 0.02, z=1.0 - 1.5 * dx, x0=0.1, y0=0.1)  # water in front, then the wall
    behind = right_triangles(4, 0.02, z=0.5, x0=0.6, y0=0.3)             # against a solid's far side
    hidden = right_triangles(2, 0.02, z=0.5, x0=0.6, y0=0.8)             # air, then a solid: emits
    cell = fields.cell_type.numpy()
    for tris, kinds in ((wall, [FLUID] * 4), (through, [FLUID] * 4), (behind, [SOLID] * 4),
                        (hidden, [AIR, AIR, SOLID, SOLID])):
        for c in tris.mean(axis=1):
            ray = (cam.position - c) / np.linalg.norm(cam.position - c)
            for s, kind in enumerate(kinds, start=1):
                q = np.floor((c + ray * 0.5 * dx * s) / dx).astype(int)
                if np.all(q < GRID.shape) and cell[tuple(q)] == AIR:
                    cell[tuple(q)] = kind
    fields.cell_type = wp.array(cell, dtype=wp.int32, device=device)
    emitting = np.concatenate([free, hidden])
    set_triangles(system, np.concatenate([emitting, wall, through, behind]), device)
    nx, ny = cam.nodes
    candidate = wp.array(np.ones((ny, nx), np.float32), device=device)
    e, n = count(system, fields, candidate, 2.0e5, 1.0 / 30.0, 0, device)
    np.testing.assert_allclose(e[:6], expected_counts(cam, emitting, speed, 2.0e5, 1.0 / 30.0), rtol=1e-4)
    assert np.all(e[:6] > 0) and np.all(e[6:18] == 0.0) and np.all(n[6:18] == 0)


@pytest.mark.parametrize("pattern", ["disc", "spots"])
def test_expected_total_does_not_change_with_screen_resolution(device, pattern):
    """C* on the plane z = 0.5 facing the camera, at 40x30 and 160x120 maps (5.5 and 1.4 cm a
    node): the expected count summed over the triangles is rate * (integral of C* over the plane
    as the camera sees it) * dt. ``disc``: a disc of radius 0.2 m whose C* falls from 1 to 0 over
    its last 5 cm (the smooth ramps of Eq 12); ``spots``: bumps of C* (0.8 at the centre, 0 from
    0.8 coarse nodes out), each a lone candidate node on the coarse map (all within the grid, which ends the
    emission at its walls), as the spotty C* of a
    splash is (weighting each triangle by C* at its centroid counted them at 35%)."""
    coarse = unproject_nodes(make_camera(nx=40, ny=30), 2.0)[..., :2]
    centres = coarse[4:27:4, 4:37:4].reshape(-1, 2)  # nodes 4 apart, inside the grid's [0, 1]^3
    centres = centres[np.all((centres > 0.1) & (centres < 0.9), axis=1)]
    radius = 0.8 * np.hypot(*(coarse[0, 1] - coarse[0, 0]))

    def weight(x):  # C* at world points x (..., 2) of the plane
        if pattern == "disc":
            return 1.0 - smoothstep(np.hypot(x[..., 0] - 0.5, x[..., 1] - 0.5), 0.15, 0.2)
        d2 = ((x[..., None, :] - centres) ** 2).sum(-1) / radius**2
        return (0.8 * np.maximum(1.0 - d2, 0.0)).sum(-1)

    # the integral of C* over the plane as the camera at (0.5, 0.5, 2.5) sees it (apparent area:
    # times the cosine between the plane's normal and the view ray), by a 1 mm quadrature
    g = np.stack(np.meshgrid(np.arange(-0.2, 1.2, 1e-3), np.arange(-0.1, 1.1, 1e-3)), -1) + 5e-4
    cosine = 2.0 / np.sqrt(((g - 0.5) ** 2).sum(-1) + 4.0)
    ideal_area = (weight(g) * cosine).sum() * 1e-6
    totals = []
    for nx, ny in ((40, 30), (160, 120)):
        cam = make_camera(nx=nx, ny=ny)
        maps = MapState.allocate(nx, ny, device)
        maps.mask.fill_(1.0)
        maps.depth_f.fill_(float(cam.depth_scale * 2.0 + cam.depth_offset))
        c = weight(unproject_nodes(cam, 2.0)[..., :2])
        maps.candidate.assign(wp.array(c.astype(np.float32), device=device))
        system = FoamSystem(foam_config(), GRID, cam, seed=1, device=device)
        system.triangulate(maps.candidate)
        system.lift(maps.depth_f, maps.mask)
        fields = uniform_fields(GRID, device, u=(3.0, 0.0, 0.0))
        e, _ = count(system, fields, maps.candidate, 1.0e5, 0.04, 0, device)
        totals.append(e.sum())
    ideal = 1.0e5 * ideal_area * 0.04
    np.testing.assert_allclose(totals, ideal, rtol=0.04)


def unproject_nodes(cam, w):
    """World points of every node at view depth ``w`` (Ny, Nx, 3)."""
    nx, ny = cam.nodes
    z = cam.depth_scale * w + cam.depth_offset
    out = np.zeros((ny, nx, 3))
    for j in range(ny):
        for i in range(nx):
            out[j, i] = np_unproject(cam.Q, cam.width, cam.height, i * cam.spacing, j * cam.spacing, z)
    return out


def full_candidate(cam, device):
    nx, ny = cam.nodes
    return wp.array(np.ones((ny, nx), np.float32), device=device)


def emit_once(device, seed=5, frame=0, max_particles=4096, n_tri=60, leg=0.01, speed=2.0):
    cam = make_camera()
    system = FoamSystem(foam_config(max_particles=max_particles), GRID, cam, seed=seed, device=device)
    fields = uniform_fields(GRID, device, u=(speed, 0.0, 0.0), fluid_below=0.5)
    tris = right_triangles(n_tri, leg)
    set_triangles(system, tris, device)
    system.emit_on_triangles(fields, full_candidate(cam, device), frame, 0.04)
    return system, fields, tris


def test_emit_from_maps_puts_foam_on_the_surface(device):
    """Steps 8-11 end to end: a disc of fast, curved water on a depth map of constant view depth
    2 m (the world plane z = 0.5 facing the camera) gives foam on that plane, inside the disc."""
    nx, ny = 40, 30
    cam = make_camera(nx=nx, ny=ny)
    j, i = np.mgrid[0:ny, 0:nx]
    disc = (i - 20.0) ** 2 + (j - 15.0) ** 2 <= 8.0**2
    mask = np.ones((ny, nx), np.float32)
    mask[:, :3] = 0.0
    z_clip = np.float32(cam.depth_scale * 2.0 + cam.depth_offset)
    maps = MapState.allocate(nx, ny, device)
    maps.mask.assign(wp.array(mask, device=device))
    maps.depth_f.assign(wp.array(np.where(mask > 0, z_clip, np.inf).astype(np.float32), device=device))
    maps.accel_f.assign(wp.array(np.where(disc, 0.5, 1e-5).astype(np.float32), device=device))
    maps.curvature.assign(wp.array(np.where(disc | (i < 10), 1.0, 0.0).astype(np.float32), device=device))
    fields = uniform_fields(GRID, device, u=(1.0, 0.0, 0.0), fluid_below=0.6)
    # step ramps: D*/dt above 1 m/s^2 passes (the disc), any curvature passes (the plane's is 0)
    system = FoamSystem(foam_config(acceleration=(1.0, 1.0), curvature=(-1.0, -1.0)), GRID, cam, seed=1, device=device)
    system.emit(maps, fields, frame=3, elapsed=0.04, accel_dt=0.1)
    np.testing.assert_array_equal(maps.candidate.numpy(), disc.astype(np.float32))
    stats = system.frame_stats()
    assert stats["foam_triangles"] == np_ms_reference(disc.astype(np.float32))[1].sum()
    x = system.host_arrays()["positions"]
    assert stats["foam_count"] == len(x) > 0
    np.testing.assert_allclose(x[:, 2], 0.5, atol=1e-4)
    xp, yp, zp, _ = cam.project_points(x)
    r = np.hypot(xp / cam.spacing - 20.0, yp / cam.spacing - 15.0)
    assert np.all(r <= 8.5 + 1e-3)


def test_emission_positions_ids_and_lifetimes(device):
    system, _, tris = emit_once(device)
    stats = system.frame_stats()
    out = system.host_arrays()
    n = out["positions"].shape[0]
    assert n == stats["foam_count"] == stats["foam_emitted"] > 0
    assert stats["foam_dropped_total"] == 0
    counts = system.triangles.tri_emit.numpy()[: tris.shape[0]]
    owner = np.repeat(np.arange(tris.shape[0]), counts)
    a, b, c = (tris[owner, k].astype(np.float64) for k in range(3))
    p = out["positions"].astype(np.float64)
    # barycentric coordinates of each particle in its own triangle
    m = np.stack([b - a, c - a], axis=2)
    lam, *_ = zip(*[np.linalg.lstsq(m[k], p[k] - a[k], rcond=None) for k in range(n)])
    lam = np.array(lam)
    assert np.all(lam >= -1e-4) and np.all(lam.sum(axis=1) <= 1 + 1e-4)
    np.testing.assert_allclose(np.linalg.norm((m @ lam[:, :, None])[..., 0] - (p - a), axis=1), 0, atol=1e-5)
    np.testing.assert_array_equal(out["ids"], np.arange(n))
    lifetime = system.foam.foam_lifetime.numpy()[:n]
    assert np.all(lifetime >= 0.2) and np.all(lifetime <= 0.4)
    np.testing.assert_allclose(out["velocities"], np.tile([2.0, 0.0, 0.0], (n, 1)), atol=1e-6)
    np.testing.assert_array_equal(out["kinds"], 0)  # y = 0.6 over fluid below 0.5: air, no fluid neighbour


def test_same_seed_same_foam_different_seed_different(device):
    a, _, _ = emit_once(device, seed=11, frame=4)
    b, _, _ = emit_once(device, seed=11, frame=4)
    c, _, _ = emit_once(device, seed=12, frame=4)
    d, _, _ = emit_once(device, seed=11, frame=5)
    ha, hb, hc, hd = (s.host_arrays() for s in (a, b, c, d))
    for key in ("positions", "velocities", "ids", "kinds", "scales"):
        np.testing.assert_array_equal(ha[key], hb[key])
    np.testing.assert_array_equal(a.foam.foam_lifetime.numpy(), b.foam.foam_lifetime.numpy())
    for other in (hc, hd):
        n = min(len(ha["positions"]), len(other["positions"]))
        assert not np.array_equal(ha["positions"][:n], other["positions"][:n])


def test_counts_never_exceed_capacity(device):
    system, fields, tris = emit_once(device, max_particles=50, n_tri=40, leg=0.02, speed=2.0)
    s1 = system.frame_stats()
    assert s1["foam_requested"] > 50
    assert s1["foam_count"] == 50 and s1["foam_emitted"] == 50
    assert s1["foam_dropped_total"] == s1["foam_requested"] - 50 > 0
    system.emit_on_triangles(fields, full_candidate(system.camera, device), 1, 0.04)
    s2 = system.frame_stats()
    assert s2["foam_count"] == 50 and s2["foam_emitted"] == 0
    assert s2["foam_dropped_total"] == s1["foam_dropped_total"] + s2["foam_requested"]
    np.testing.assert_array_equal(system.host_arrays()["ids"], np.arange(50))


def test_foam_dies_out_after_emission_stops(device):
    system, fields, _ = emit_once(device)
    emitted = system.frame_stats()["foam_count"]
    dt = 0.01
    steps_young = int(0.2 / dt) - 2
    for _ in range(steps_young):
        system.advance(dt, fields, None, None)
    assert system.frame_stats()["foam_count"] == emitted
    ages = system.foam.foam_age.numpy()[:emitted]
    np.testing.assert_allclose(ages, steps_young * dt, rtol=1e-4)
    for _ in range(int(0.4 / dt) + 2 - steps_young):
        system.advance(dt, fields, None, None)
    s = system.frame_stats()
    assert s["foam_count"] == 0 and s["foam_expired_total"] == emitted


def test_compaction_keeps_survivors_in_order(device):
    system, fields, _ = emit_once(device)
    n = system.frame_stats()["foam_count"]
    lifetime = system.foam.foam_lifetime.numpy().copy()
    ids = system.foam.foam_id.numpy()[:n].copy()
    dt = 0.3 - 1e-3
    system.advance(dt, fields, None, None)
    keep = lifetime[:n] > dt
    assert 0 < keep.sum() < n
    out = system.host_arrays()
    np.testing.assert_array_equal(out["ids"], ids[keep])
    np.testing.assert_allclose(out["scales"], 1.0 - dt / lifetime[:n][keep], rtol=1e-5)


def test_preview_one_particle_blends_three_by_three(device, tmp_path):
    cam = make_camera(nx=20, ny=15)
    target = np.array([0.53, 0.47, 0.5])
    xp, yp, _ = np_project(cam.P, cam.width, cam.height, target)
    assert 0.1 < xp % 1.0 < 0.9 and 0.1 < yp % 1.0 < 0.9
    col, row = int(np.floor(xp)), int(cam.height) - 1 - int(np.floor(yp))
    renderer = PreviewRenderer(cam, device, background=(0.1, 0.1, 0.1))
    one = wp.array(np.array([target], np.float32), dtype=wp.vec3, device=device)
    count = wp.array([1], dtype=wp.int32, device=device)
    img = renderer.render(one, count)
    assert img.shape == (int(cam.height), int(cam.width), 3)
    expect = np.round(255 * (ALPHA * np.array(WATER_COLOR) + (1 - ALPHA) * 0.1)).astype(np.uint8)
    block = np.zeros(img.shape[:2], bool)
    block[row - 1: row + 2, col - 1: col + 2] = True
    np.testing.assert_array_equal(img[block], np.tile(expect, (9, 1)))
    np.testing.assert_array_equal(img[~block], np.full(((~block).sum(), 3), round(255 * 0.1), np.uint8))
    # water once then foam twice on the same pixels, in any order
    foam = wp.array(np.array([target, target], np.float32), dtype=wp.vec3, device=device)
    img2 = renderer.render(one, count, foam, wp.array([2], dtype=wp.int32, device=device))
    c = ALPHA * np.array(WATER_COLOR) + (1 - ALPHA) * 0.1
    for _ in range(2):
        c = ALPHA * np.array(FOAM_COLOR) + (1 - ALPHA) * c
    np.testing.assert_array_equal(img2[row, col], np.round(255 * c).astype(np.uint8))
    water = SimpleNamespace(particle_x=one, particle_count=count)
    foam_state = SimpleNamespace(foam_x=foam, foam_count=wp.array([2], dtype=wp.int32, device=device))
    black = render_preview(cam, water, foam_state, device)
    c0 = ALPHA * np.array(WATER_COLOR)
    for _ in range(2):
        c0 = ALPHA * np.array(FOAM_COLOR) + (1 - ALPHA) * c0
    np.testing.assert_array_equal(black[row, col], np.round(255 * c0).astype(np.uint8))
    assert black[0, 0].tolist() == [0, 0, 0]
    path = tmp_path / "preview" / "0001.png"
    write_preview(path, img2)
    from PIL import Image

    np.testing.assert_array_equal(np.asarray(Image.open(path)), img2)
    assert sorted(p.name for p in path.parent.iterdir()) == ["0001.png"]


def test_emit_and_advance_replay_from_a_cuda_graph(device):
    """A frame's foam work (emission, then two steps) captured once and replayed equals the same
    calls made directly, bit for bit (on the CPU both run directly)."""
    cam = make_camera()
    fields = uniform_fields(GRID, device, u=(2.0, 0.0, 0.0), fluid_below=0.5)
    candidate = full_candidate(cam, device)
    tris = right_triangles(60, 0.01)
    systems = []
    for _ in range(2):
        s = FoamSystem(foam_config(), GRID, cam, seed=9, device=device)
        set_triangles(s, tris, device)
        systems.append(s)
    direct, captured = systems

    def frame(s):
        s.emit_on_triangles(fields, candidate, 7, 0.04)
        s.advance(0.05, fields, None, None)
        s.advance(0.05, fields, None, None)

    for _ in range(3):
        frame(direct)
    if wp.get_device(device).is_cuda:
        with wp.ScopedCapture(device=device) as capture:
            frame(captured)
        for _ in range(3):
            wp.capture_launch(capture.graph)
    else:
        for _ in range(3):
            frame(captured)
    a, b = direct.host_arrays(), captured.host_arrays()
    assert len(a["ids"]) > 0
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
    assert direct.frame_stats() == captured.frame_stats()


def test_live_count_launches_match_capacity_launches(device):
    """On the CPU the foam kernels launch over the live particles and triangles; launching over
    the whole capacities (what CUDA does, for graphs) gives the same foam, bit for bit."""
    cam = make_camera()
    fields = uniform_fields(GRID, device, u=(2.0, 0.0, 0.0), fluid_below=0.5)
    candidate = full_candidate(cam, device)
    tris = right_triangles(60, 0.01)
    systems = []
    for full in (False, True):
        s = FoamSystem(foam_config(max_particles=3000), GRID, cam, seed=4, device=device)
        if full:
            s._launch_size = lambda count, capacity: capacity
        set_triangles(s, tris, device)
        systems.append(s)
    for frame in range(6):
        for s in systems:
            if frame < 3:
                s.emit_on_triangles(fields, candidate, frame, 0.04)
            s.advance(0.1, fields, None, None)
        a, b = (s.host_arrays() for s in systems)
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])
        assert systems[0].frame_stats() == systems[1].frame_stats()
    assert systems[0].frame_stats()["foam_expired_total"] > 0  # compaction ran with particles dying
