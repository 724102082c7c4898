"""Foam stage: candidates (Eq 12), marching squares, 3D triangles (Eq 9-10), Weber emission,
foam dynamics and the preview render (Eq 13), against NumPy references and invariants."""
import json
from types import SimpleNamespace

import numpy as np
import pytest
import warp as wp

from foam_warp.foam.state import TriangleState
from foam_warp.foam.system import BUBBLE_DRAG, BUBBLE_RISE, AIR_DRAG, FoamSystem
from foam_warp.io.preview import ALPHA, FOAM_COLOR, WATER_COLOR, PreviewRenderer, render_preview, write_preview
from foam_warp.kernels import foam_emit, marching_squares
from foam_warp.kernels.common import FLUID
from foam_warp.scene.objects import SolidConfig
from foam_warp.screen.camera import Camera
from foam_warp.screen.maps import MapState
from foam_warp.sim.solids import SolidSet
from foam_warp.sim.grid import Grid

H_SPACING = 2.0
# Area (in cells) that marching squares with midpoint vertices fills, per number of inside
# corners; two inside corners count 1/2 when adjacent and 3/4 when diagonal (saddle, connected).
CASE_AREA = {0: 0.0, 1: 0.125, 3: 0.875, 4: 1.0}
CASE_TRIS = {0: 0, 1: 1, 3: 3, 4: 2}


def make_camera(nx=40, ny=30, h=H_SPACING, eye=(0.5, 0.5, 2.5), target=(0.5, 0.5, 0.5)):
    return Camera(
        SimpleNamespace(position=eye, look_at=target, up=(0.0, 1.0, 0.0), fov_deg=45.0, near=0.05, far=20.0),
        SimpleNamespace(resolution=(nx, ny), spacing=h),
    )


def np_project(P, W, H, x):
    p = P @ np.append(x, 1.0)
    return np.array([W * (0.5 + 0.5 * p[0] / p[3]), H * (0.5 + 0.5 * p[1] / p[3]), p[2]])


def np_unproject(Q, W, H, xp, yp, zp):
    X, Y = 2.0 * xp / W - 1.0, 2.0 * yp / H - 1.0
    w = (1.0 - Q[3, 2] * zp) / (Q[3, 0] * X + Q[3, 1] * Y + Q[3, 3])
    return (Q @ np.array([X * w, Y * w, zp, w]))[:3]


def np_ms_reference(c):
    """Area (cells) and triangle count marching squares must give for binary lattice ``c``."""
    a, b = c[:-1, :-1] > 0.5, c[:-1, 1:] > 0.5
    d, e = c[1:, :-1] > 0.5, c[1:, 1:] > 0.5
    k = a.astype(int) + b + d + e
    diagonal = (k == 2) & (a == e)
    area = np.zeros(k.shape)
    tris = np.zeros(k.shape, int)
    for n in (0, 1, 3, 4):
        area[k == n] = CASE_AREA[n]
        tris[k == n] = CASE_TRIS[n]
    area[(k == 2) & ~diagonal] = 0.5
    tris[(k == 2) & ~diagonal] = 2
    area[diagonal] = 0.75
    tris[diagonal] = 4
    return area, tris


def run_marching(c, device, h=H_SPACING):
    ny, nx = c.shape
    t = TriangleState.allocate(nx, ny, device)
    cand = wp.array(c.astype(np.float32), dtype=float, device=device)
    marching_squares.marching_squares(cand, h, t.cell_tris, t.cell_offset, t.tri_xy, t.tri_count)
    n = int(t.tri_count.numpy()[0])
    return t, t.tri_xy.numpy()[:n].reshape(n, 3, 2)


def signed_areas(tri):
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    return 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def smoothstep(x, lo, hi):
    t = np.clip((np.asarray(x, np.float64) - lo) / (hi - lo), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def paraboloid_maps(cam, device, rho, accel):
    """Z* of the view-space surface w = 2 + s^2 / (2 rho) (s: lateral distance from the view axis,
    m), D* = ``accel`` (Ny, Nx) and M = 1, as clip depths on ``cam``'s node lattice."""
    nx, ny = cam.nodes
    i, j = np.meshgrid(np.arange(nx), np.arange(ny))
    fx, fy = cam.projection[0, 0], cam.projection[1, 1]
    X, Y = (2.0 * i / nx - 1.0) / fx, (2.0 * j / ny - 1.0) / fy  # lateral offset per metre of depth
    w = 2.0 + ((2.0 * X) ** 2 + (2.0 * Y) ** 2) / (2.0 * rho)  # s ~ 2 X near the axis
    maps = MapState.allocate(nx, ny, device)
    maps.mask.fill_(1.0)
    maps.depth_f.assign(wp.array((cam.depth_scale * w + cam.depth_offset).astype(np.float32), device=device))
    maps.accel_f.assign(wp.array(accel.astype(np.float32), device=device))
    return maps


def test_candidates_are_physical_ramps(device):
    """C* = M ramp(D*/dt) ramp(k): the acceleration ramp exact, the curvature of a paraboloid of
    radius rho read as 1/rho at two screen resolutions, uncovered nodes never candidates."""
    dt, rho = 0.02, 0.25
    for nx, ny in ((60, 45), (120, 90)):
        cam = make_camera(nx=nx, ny=ny)
        i = np.arange(nx)[None, :].repeat(ny, 0)
        accel = (i / (nx - 1)) * 20.0 * dt  # 0 .. 20 m/s^2 across the map
        maps = paraboloid_maps(cam, device, rho, accel)
        mask = np.ones((ny, nx), np.float32)
        mask[:4] = 0.0
        maps.mask.assign(wp.array(mask, device=device))
        marching_squares.compute_candidates(maps.mask, maps.accel_f, maps.depth_f, cam, dt, (2.0, 15.0),
                                            (0.0, 8.0), maps.candidate)
        c = maps.candidate.numpy()
        ramp_a = smoothstep(accel / dt, 2.0, 15.0)
        assert np.all(c[:4] == 0.0) and np.all(c[:, accel[0] / dt <= 2.0] == 0.0)
        centre = (ny // 2, slice(nx // 2 - 3, nx // 2 + 3))
        np.testing.assert_allclose(c[centre] / ramp_a[centre], smoothstep(1.0 / rho, 0.0, 8.0), atol=0.04)
        assert np.all((c >= 0.0) & (c <= 1.0))


def test_disc_area_within_two_percent(device):
    n, r = 130, 60.0
    j, i = np.mgrid[0:n, 0:n]
    c = ((i - 64.3) ** 2 + (j - 64.7) ** 2 <= r * r).astype(np.float32)
    _, tri = run_marching(c, device)
    area = signed_areas(tri)
    assert np.all(area > 0.0)
    total = area.sum() / H_SPACING**2
    assert abs(total - np.pi * r * r) <= 0.02 * np.pi * r * r
    ref_area, ref_tris = np_ms_reference(c)
    assert tri.shape[0] == ref_tris.sum()
    assert total == pytest.approx(ref_area.sum(), rel=1e-5)


def test_empty_map_gives_no_triangles(device):
    _, tri = run_marching(np.zeros((17, 21), np.float32), device)
    assert tri.shape[0] == 0


def test_every_case_per_cell_area_order_and_orientation(device):
    rng = np.random.default_rng(7)
    c = (rng.random((19, 24)) > 0.5).astype(np.float32)
    t, tri = run_marching(c, device)
    ref_area, ref_tris = np_ms_reference(c)
    assert tri.shape[0] == ref_tris.sum()
    # triangles come cell by cell in row-major order, each inside its own cell
    cells = np.repeat(np.arange(ref_tris.size), ref_tris.ravel())
    cj, ci = np.divmod(cells, c.shape[1] - 1)
    g = tri / H_SPACING
    assert np.all(g[..., 0] >= ci[:, None] - 1e-6) and np.all(g[..., 0] <= ci[:, None] + 1 + 1e-6)
    assert np.all(g[..., 1] >= cj[:, None] - 1e-6) and np.all(g[..., 1] <= cj[:, None] + 1 + 1e-6)
    area = signed_areas(tri)
    assert np.all(area > 0.0)
    per_cell = np.bincount(cells, weights=area, minlength=ref_tris.size) / H_SPACING**2
    np.testing.assert_allclose(per_cell, ref_area.ravel(), atol=1e-5)
    _, again = run_marching(c, device)
    np.testing.assert_array_equal(tri, again)


def test_lift_triangles_match_numpy_inverse(device):
    cam = make_camera(nx=24, ny=20)
    ny, nx = 20, 24
    j, i = np.mgrid[0:ny, 0:nx]
    depth = (2.0 + 0.01 * i + 0.02 * j).astype(np.float32)
    mask = np.ones((ny, nx), np.float32)
    mask[:, 15:] = 0.0
    depth[:, 15:] = 1.0e6  # uncovered nodes carry garbage: vertices next to them use the covered depth
    c = np.zeros((ny, nx), np.float32)
    c[4:12, 3:15] = 1.0
    t, tri = run_marching(c, device)
    foam_emit.lift_triangles(
        t.tri_xy, t.tri_count, wp.array(depth, device=device), wp.array(mask, device=device),
        cam.spacing, cam.Q_wp, cam.width, cam.height, t.tri_world,
    )
    world = t.tri_world.numpy()[: tri.shape[0]]
    for k in range(tri.shape[0]):
        for v in range(3):
            xp, yp = tri[k, v]
            gx, gy = xp / cam.spacing, yp / cam.spacing
            zp = 2.0 + 0.01 * min(gx, 14.0) + 0.02 * gy
            ref = np_unproject(cam.Q, cam.width, cam.height, xp, yp, zp)
            np.testing.assert_allclose(world[k, v], ref, rtol=1e-4, atol=1e-5)
            np.testing.assert_allclose(np_project(cam.P, cam.width, cam.height, world[k, v]), [xp, yp, zp],
                                       rtol=1e-4, atol=1e-3)
    assert np.any(tri[..., 0] == 14.5 * cam.spacing)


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
                              system.camera.position, fields.face_u, fields.face_v, fields.face_w, GRID.lower,
                              GRID.dx, rate, elapsed, (25.0, 400.0), 3, frame, t.tri_expected, t.tri_emit)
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


def test_expected_total_does_not_change_with_screen_resolution(device):
    """A candidate disc of world radius 0.2 m on the plane z = 0.5 facing the camera: the
    expected count summed over the triangles is rate * pi r^2 * dt at 40x30 and 160x120 maps."""
    totals = []
    for nx, ny in ((40, 30), (160, 120)):
        cam = make_camera(nx=nx, ny=ny)
        maps = MapState.allocate(nx, ny, device)
        maps.mask.fill_(1.0)
        maps.depth_f.fill_(float(cam.depth_scale * 2.0 + cam.depth_offset))
        x = unproject_nodes(cam, 2.0)
        disc = np.hypot(x[..., 0] - 0.5, x[..., 1] - 0.5) <= 0.2
        maps.candidate.assign(wp.array(disc.astype(np.float32), device=device))
        system = FoamSystem(foam_config(), GRID, cam, seed=1, device=device)
        system.triangulate(maps.candidate)
        system.lift(maps.depth_f, maps.mask)
        fields = uniform_fields(GRID, device, u=(3.0, 0.0, 0.0))
        e, _ = count(system, fields, maps.candidate, 1.0e5, 0.04, 0, device)
        totals.append(e.sum())
    ideal = 1.0e5 * np.pi * 0.2**2 * 0.04
    np.testing.assert_allclose(totals, ideal, rtol=0.08)
    assert abs(totals[0] - totals[1]) <= 0.08 * ideal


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


def put_particles(system, x, v, device, lifetime=10.0):
    f = system.foam
    n = len(x)
    x_all = np.zeros((f.capacity, 3), np.float32)
    v_all = np.zeros((f.capacity, 3), np.float32)
    x_all[:n], v_all[:n] = x, v
    f.foam_x.assign(wp.array(x_all, dtype=wp.vec3, device=device))
    f.foam_v.assign(wp.array(v_all, dtype=wp.vec3, device=device))
    f.foam_lifetime.fill_(lifetime)
    f.foam_age.zero_()
    f.foam_id.assign(wp.array(np.arange(f.capacity), dtype=wp.int64, device=device))
    f.foam_count.assign(wp.array([n], dtype=wp.int32, device=device))


def test_spray_falls_bubbles_rise_surface_follows(device):
    system = FoamSystem(foam_config(max_particles=64), GRID, make_camera(), seed=0, device=device)
    fields = uniform_fields(GRID, device, fluid_below=0.5)
    x0 = np.array([[0.5, 0.9, 0.5], [0.5, 0.2, 0.5], [0.3, 0.53, 0.4]], np.float32)
    put_particles(system, x0, np.zeros_like(x0), device)
    dt, steps = 0.01, 10
    for _ in range(steps):
        system.advance(dt, fields, None, None)
    out = system.host_arrays()
    np.testing.assert_array_equal(out["kinds"], [0, 2, 1])
    # NumPy references of the three update rules
    vs, ys, vb, yb = 0.0, 0.9, 0.0, 0.2
    for _ in range(steps):
        vs = (vs - 9.81 * dt) / (1.0 + AIR_DRAG * dt)
        ys += vs * dt
        vb = BUBBLE_RISE + (vb - BUBBLE_RISE) * np.exp(-BUBBLE_DRAG * dt)
        yb += vb * dt
    x, v = out["positions"], out["velocities"]
    assert v[0, 1] < 0 and x[0, 1] < 0.9
    assert v[1, 1] > 0 and x[1, 1] > 0.2
    np.testing.assert_allclose([v[0, 1], x[0, 1], v[1, 1], x[1, 1]], [vs, ys, vb, yb], rtol=1e-4)
    np.testing.assert_allclose(x[2], x0[2], atol=1e-6)
    np.testing.assert_allclose(x[:, [0, 2]], x0[:, [0, 2]], atol=1e-6)


def test_surface_foam_follows_grid_velocity(device):
    system = FoamSystem(foam_config(max_particles=8), GRID, make_camera(), seed=0, device=device)
    fields = uniform_fields(GRID, device, u=(0.3, 0.0, -0.2), fluid_below=0.5)
    x0 = np.array([[0.3, 0.47, 0.4]], np.float32)
    put_particles(system, x0, np.zeros_like(x0), device)
    for _ in range(5):
        system.advance(0.02, fields, None, None)
    out = system.host_arrays()
    assert out["kinds"][0] == 1
    np.testing.assert_allclose(out["positions"][0], x0[0] + 0.1 * np.array([0.3, 0.0, -0.2]), atol=1e-5)
    np.testing.assert_allclose(out["velocities"][0], [0.3, 0.0, -0.2], atol=1e-6)


def test_foam_stays_in_domain(device):
    system = FoamSystem(foam_config(max_particles=8), GRID, make_camera(), seed=0, device=device)
    fields = uniform_fields(GRID, device)
    x0 = np.array([[0.02, 0.05, 0.98]], np.float32)
    put_particles(system, x0, np.array([[-5.0, -5.0, 5.0]], np.float32), device)
    for _ in range(5):
        system.advance(0.02, fields, None, None)
    x = system.host_arrays()["positions"]
    assert np.all(x >= 0.0) and np.all(x <= 1.0)


def test_no_foam_inside_solids(device, tmp_path):
    center, radius = np.array([0.5, 0.5, 0.5]), 0.2
    solid = SolidConfig.model_validate_json(json.dumps(
        {"name": "ball", "shape": "sphere", "center": center.tolist(), "radius": radius, "motion": {"type": "static"}}
    ))
    solids = SolidSet([solid], GRID, device, tmp_path)
    system = FoamSystem(foam_config(max_particles=512), GRID, make_camera(), seed=0, device=device)
    fields = uniform_fields(GRID, device, fluid_below=0.5)
    rng = np.random.default_rng(2)
    d = rng.normal(size=(300, 3))
    x0 = center + d / np.linalg.norm(d, axis=1, keepdims=True) * radius * rng.random((300, 1)) ** (1 / 3) * 0.95
    put_particles(system, x0.astype(np.float32), np.zeros((300, 3), np.float32), device)
    sim_time = wp.zeros(1, dtype=float, device=device)
    system.advance(0.01, fields, solids, sim_time)
    x = system.host_arrays()["positions"]
    assert len(x) == 300
    assert np.all(np.linalg.norm(x - center, axis=1) >= radius - 1e-4)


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

